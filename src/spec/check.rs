//! Cross-field and range rules on a parsed spec; each problem names the key it is about.

use super::data::{DataSpec, GeneratorSpec};
use super::experiment::ExperimentSpec;
use super::plant::PlantSpec;
use super::problems::Problems;
use super::train::{LrSchedule, TrainSpec};

pub use super::problems::Problem;

/// Every problem of `spec`, in document order; empty when the spec can run.
pub fn check(spec: &ExperimentSpec) -> Vec<Problem> {
    let mut c = Problems::default();
    let non_finite = super::finite::check_finite(&mut c, spec);
    if spec.name.is_empty() || !spec.name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
        c.fail("name", format!("`{}` must be non-empty letters, digits, `-` or `_` (it names files)", spec.name));
    } else if let Some(reason) = super::files::path_component(&spec.name) {
        // It names the experiment's figures directory.
        c.fail("name", reason);
    }
    check_plant(&mut c, &spec.plant);
    check_data(&mut c, &spec.data);
    let plant = spec.plant.robot();
    let state_dim = plant.state_dim();
    // A declared robot has no closed-loop trials to run; its control section is judged once it has states of
    // interest to control.
    let controlled =
        spec.plant.no_simulator().is_none() || !spec.control.states.is_empty() || !plant.interest.is_empty();
    if controlled {
        for (field, message) in super::control::check_control(&spec.control, &plant) {
            c.fail(&field, message);
        }
    }
    if let DataSpec::Recordings(r) = &spec.data {
        check_recordings(&mut c, r, &plant);
    }
    let train = TrainCheck::new(spec, state_dim, plant.input_dim());
    c.0.extend(train.base.iter().cloned());
    check_study(&mut c, spec, &train);
    if let Some(t) = &spec.tune {
        check_tune_space(&mut c, t, &train);
    }
    for (i, f) in spec.figures.iter().enumerate() {
        if let Err(e) = f.parse::<super::FigureKind>() {
            c.fail(&format!("figures.{i}"), e.to_string());
        }
    }
    if let Some(t) = &spec.tune {
        if t.objective == super::tune::Objective::OpenLoopIae && !matches!(spec.data, super::DataSpec::Simulate(_)) {
            c.fail(
                "tune.objective",
                "`open_loop_iae` compares with the simulated plant, so it needs `data.source: simulate`".into(),
            );
        }
        if let Some(d) = t.control_duration {
            if finite(&[d, spec.control.duration]) && d > spec.control.duration {
                c.fail(
                    "tune.control_duration",
                    format!("{d} s is longer than the control task (control.duration: {} s)", spec.control.duration),
                );
            }
        }
    }
    if let (Some(_), Some(t)) = (&spec.train.start_from, &spec.tune) {
        let fixed = ["hidden_nodes", "extra_hidden_layers", "activation"];
        if let Some(p) = fixed.iter().find(|p| t.space.contains_key(**p)) {
            c.fail(
                "train.start_from",
                format!("the models to start from fix the layers and activation; the tune space cannot vary `{p}`"),
            );
        }
    }
    for (field, message) in spec.tune.iter().flat_map(|t| t.problems()) {
        c.fail(&field, message);
    }
    check_schedule(&mut c, &spec.schedule, &plant);
    if let PlantSpec::Mujoco(m) = &spec.plant {
        check_mujoco_timing(&mut c, spec, m);
    }
    if let super::ExecutorSpec::Slurm(s) = &spec.resources.executor {
        check_slurm(&mut c, s);
    }
    for (field, message) in
        spec.live.problems(&plant).into_iter().chain(spec.emulator.problems(&plant, spec.plant.timestep()))
    {
        c.fail(&field, message);
    }
    c.at_least_one("validate.steps", spec.validate.steps);
    c.positive("validate.hold_min", spec.validate.hold_min);
    if finite(&[spec.validate.hold_max, spec.validate.hold_min]) && spec.validate.hold_max < spec.validate.hold_min {
        c.fail(
            "validate.hold_max",
            format!("cannot be less than `hold_min` ({} < {})", spec.validate.hold_max, spec.validate.hold_min),
        );
    }
    if let DataSpec::File(f) = &spec.data {
        if !f.states.is_empty() && f.states.len() != plant.state_dim() {
            c.fail(
                "data.states",
                format!(
                    "{} columns listed, the {} plant has {} states ({})",
                    f.states.len(),
                    plant.name,
                    plant.state_dim(),
                    plant.state_list()
                ),
            );
        }
        if !f.inputs.is_empty() && f.inputs.len() != plant.input_dim() {
            c.fail(
                "data.inputs",
                format!(
                    "{} columns listed, the {} plant has {} inputs ({})",
                    f.inputs.len(),
                    plant.name,
                    plant.input_dim(),
                    plant.input_names().join(", ")
                ),
            );
        }
        let is_npy = f.path.to_ascii_lowercase().ends_with(".npy");
        if f.columns.is_some() && !is_npy {
            c.fail("data.columns", "only for .npy files (a CSV names its columns in its header row)".to_string());
        }
    }
    // A NaN or an infinity is said once, as such: the section's rules about it (a NaN is not "less than" anything)
    // add nothing.
    let mut said = std::collections::BTreeSet::new();
    c.0.into_iter()
        .filter(|(field, message)| {
            !non_finite.contains(field)
                || (message.starts_with("must be a finite number") && said.insert(field.clone()))
        })
        .map(|(field, message)| Problem { field, message })
        .collect()
}

/// Whether every value of a cross-field rule is finite: a NaN or an infinity is refused as such (by the walk over
/// every float), so the rule comparing it with another key has nothing to add.
fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

fn check_slurm(c: &mut Problems, s: &super::SlurmSpec) {
    let at = |f: &str| format!("resources.executor.{f}");
    c.at_least_one(&at("cpus_per_task"), s.cpus_per_task);
    c.at_least_one(&at("max_jobs"), s.max_jobs);
    c.positive(&at("probe_timeout"), s.probe_timeout);
    if s.time.trim().is_empty() {
        c.fail(&at("time"), "a job needs a time limit (`30`, `2:00:00`, `1-00:00:00`)".into());
    }
    // The options moldy sets itself would be overridden silently, or break the job's output files.
    for (i, a) in s.extra_args.iter().enumerate() {
        if let Some(message) = super::slurm_args::own_option(a) {
            c.fail(&at(&format!("extra_args.{i}")), message);
        }
    }
}

fn check_plant(c: &mut Problems, plant: &PlantSpec) {
    match plant {
        PlantSpec::Grub(g) => {
            c.positive("plant.mass", g.mass);
            c.positive("plant.height", g.height);
            c.positive("plant.radius", g.radius);
            c.non_negative("plant.stiffness", g.stiffness);
            c.non_negative("plant.damping", g.damping);
            c.positive("plant.pressure_rate", g.pressure_rate);
            c.positive("plant.torque_per_kpa", g.torque_per_kpa);
            c.non_negative("plant.gravity", g.gravity);
        }
        PlantSpec::Pendulum(p) => {
            c.positive("plant.mass", p.mass);
            c.positive("plant.length", p.length);
            c.non_negative("plant.damping", p.damping);
            c.non_negative("plant.gravity", p.gravity);
        }
        PlantSpec::Robot(r) => check_robot(c, r),
        PlantSpec::Mujoco(m) => {
            c.at_least_one("plant.substeps", m.substeps);
            match &m.loaded {
                None => c.fail("plant.model", "the model was not loaded (moldy loads it with the spec file)".into()),
                Some(Err(p)) => c.fail(&p.field, p.message.clone()),
                Some(Ok(_)) => check_robot(c, &m.declared()),
            }
        }
    }
}

fn check_robot(c: &mut Problems, r: &super::plant::RobotSpec) {
    let name_ok = |n: &str| !n.is_empty() && n.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-');
    if !name_ok(&r.name) {
        c.fail("plant.name", format!("`{}` must be non-empty letters, digits, `-` or `_`", r.name));
    }
    let mut seen = std::collections::HashSet::new();
    for (list, signals) in [("states", &r.states), ("inputs", &r.inputs)] {
        if signals.is_empty() {
            c.fail(&format!("plant.{list}"), format!("the robot needs at least one of its {list}"));
        }
        for (i, s) in signals.iter().enumerate() {
            let at = format!("plant.{list}.{i}");
            if !name_ok(&s.name) || s.name.contains('-') {
                c.fail(&format!("{at}.name"), format!("`{}` must be non-empty letters, digits or `_`", s.name));
            } else if !seen.insert(s.name.as_str()) {
                c.fail(&format!("{at}.name"), format!("`{}` names two signals", s.name));
            }
            if !(s.min.is_finite() && s.max.is_finite() && s.min < s.max) {
                c.fail(
                    &format!("{at}.max"),
                    format!("the bounds must be finite with min < max, got [{}, {}]", s.min, s.max),
                );
            }
            if list == "inputs" && (s.wrap || s.interest) {
                c.fail(&at, "`wrap` and `interest` are for states".into());
            }
        }
    }
}

/// A MuJoCo plant steps in whole timesteps of its model: a sample is `plant.substeps` of them, and the control
/// period (and its filter's substeps) and the emulator's physics step must be whole numbers of them too.
fn check_mujoco_timing(c: &mut Problems, spec: &ExperimentSpec, m: &super::MujocoSpec) {
    let Some(ts) = spec.plant.timestep() else { return };
    let whole = |seconds: f64| {
        let n = seconds / ts;
        n.is_finite() && n.round() >= 1.0 && (n - n.round()).abs() <= 1e-6 * n.round()
    };
    if let DataSpec::Simulate(s) = &spec.data {
        let sample = m.substeps as f64 * ts;
        if s.dt.is_finite() && (s.dt - sample).abs() > 1e-9 * sample {
            c.fail(
                "data.dt",
                format!(
                    "{} s is not `plant.substeps` ({}) MuJoCo steps of the model's timestep {ts} s ({sample} s)",
                    s.dt, m.substeps
                ),
            );
        }
    }
    let period = spec.control.period();
    if period.is_finite() && !whole(period) {
        c.fail(
            "control.rate",
            format!("a period of {period} s is not a whole number of the model's {ts} s MuJoCo timesteps"),
        );
    } else if spec.control.command_filter > 0.0 && !whole(period / spec.control.substeps.max(1) as f64) {
        c.fail(
            "control.substeps",
            format!(
                "with the command filter, each of the {} substeps of the {period} s period must be a whole number of \
                 the model's {ts} s MuJoCo timesteps",
                spec.control.substeps
            ),
        );
    }
    let e = &spec.emulator;
    if let Some(rate) = e.physics_rate.filter(|r| r.is_finite() && *r > 0.0 && !whole(1.0 / r)) {
        c.fail(
            "emulator.physics_rate",
            format!("a physics step of {} s is not a whole number of the model's {ts} s timesteps", 1.0 / rate),
        );
    }
    if e.vary_params_percent != 0.0 {
        c.fail(
            "emulator.vary_params_percent",
            "a MuJoCo model's parameters are its MJCF file's; vary them there (moldy varies the built-in plants')"
                .into(),
        );
    }
}

fn check_data(c: &mut Problems, data: &DataSpec) {
    match data {
        DataSpec::Simulate(s) => {
            if s.samples < 10 {
                c.fail(
                    "data.samples",
                    format!("must be at least 10 to split into training and validation, got {}", s.samples),
                );
            }
            c.positive("data.dt", s.dt);
            c.at_least_one("data.substeps", s.substeps);
            c.fraction("data.validation_fraction", s.validation_fraction);
            match &s.generator {
                GeneratorSpec::Random(_) => {}
                GeneratorSpec::Step(g) => {
                    c.positive("data.generator.hold_min", g.hold_min);
                    if finite(&[g.hold_max, g.hold_min]) && g.hold_max < g.hold_min {
                        c.fail(
                            "data.generator.hold_max",
                            format!("cannot be less than `hold_min` ({} < {})", g.hold_max, g.hold_min),
                        );
                    }
                }
                GeneratorSpec::Sine(g) => {
                    c.positive("data.generator.frequency_min", g.frequency_min);
                    if finite(&[g.frequency_max, g.frequency_min]) && g.frequency_max < g.frequency_min {
                        c.fail(
                            "data.generator.frequency_max",
                            format!("cannot be less than `frequency_min` ({} < {})", g.frequency_max, g.frequency_min),
                        );
                    }
                    if finite(&[g.frequency_max, s.dt]) && g.frequency_max * s.dt > 0.5 {
                        c.fail(
                            "data.generator.frequency_max",
                            format!(
                                "{} Hz is above the Nyquist frequency of `data.dt` ({} Hz)",
                                g.frequency_max,
                                0.5 / s.dt
                            ),
                        );
                    }
                }
            }
        }
        DataSpec::Recordings(_) => {}
        DataSpec::File(f) => {
            if f.path.trim().is_empty() {
                c.fail("data.path", "must name a CSV or .npy file".to_string());
            }
            if f.states.is_empty() {
                c.fail("data.states", "must list at least one state column".to_string());
            }
            if f.inputs.is_empty() {
                c.fail("data.inputs", "must list at least one input column".to_string());
            }
            let mut seen = std::collections::HashSet::new();
            for (i, name) in f.states.iter().chain(&f.inputs).chain(&f.time_column).enumerate() {
                if !seen.insert(name) {
                    let field = if i < f.states.len() { "data.states" } else { "data.inputs" };
                    c.fail(field, format!("column `{name}` is listed twice"));
                }
            }
            c.positive("data.period", f.period);
            c.at_least_one("data.stride", f.stride);
            c.fraction("data.validation_fraction", f.validation_fraction);
        }
    }
}

fn check_recordings(c: &mut Problems, r: &super::data::RecordingsSpec, robot: &crate::plant::Robot) {
    if r.files.is_empty() || r.files.iter().any(|f| f.trim().is_empty()) {
        c.fail("data.files", "must name at least one recording (a file or a glob pattern)".into());
    }
    c.positive("data.period", r.period);
    c.at_least_one("data.stride", r.stride);
    if let Some(g) = r.max_gap {
        c.positive("data.max_gap", g);
        if finite(&[g, r.period]) && g < r.period {
            c.fail("data.max_gap", format!("{g} s is shorter than the period ({} s)", r.period));
        }
    }
    if let Some(k) = r.outliers {
        c.positive("data.outliers", k);
    }
    if let Some(sm) = &r.smoothing {
        // `order` + 2 is computed checked: a huge order must not wrap around to a small bound.
        match sm.order.checked_add(2) {
            None => c.fail(
                "data.smoothing.order",
                format!("{} is too large: the window needs `order` + 2 samples", sm.order),
            ),
            Some(least) if sm.window % 2 == 0 || sm.window < least => c.fail(
                "data.smoothing.window",
                format!("must be odd and at least `order` + 2 ({least}), got {}", sm.window),
            ),
            Some(_) => {}
        }
    }
    c.fraction("data.validation_fraction", r.validation_fraction);
    let names: Vec<String> = robot.state_names().into_iter().chain(robot.input_names()).collect();
    let bags = r.files.iter().any(|f| {
        let f = f.to_ascii_lowercase();
        f.ends_with(".bag") || f.ends_with(".mcap")
    });
    for (name, source) in &r.signals {
        let at = format!("data.signals.{name}");
        if !names.contains(name) {
            c.fail(&at, format!("`{name}` is not a state or input of the {} plant ({})", robot.name, names.join(", ")));
            continue;
        }
        let forms = [source.topic.is_some(), source.column.is_some(), source.derivative_of.is_some()];
        if forms.iter().filter(|&&f| f).count() > 1 {
            c.fail(&at, "give one of `topic` (with `field`), `column` or `derivative_of`".into());
        }
        if source.topic.is_some() != source.field.is_some() {
            c.fail(&at, "`topic` and `field` go together: the field path within the topic's messages".into());
        }
        if let Some(of) = &source.derivative_of {
            match robot.state(of) {
                None => {
                    c.fail(&format!("{at}.derivative_of"), format!("`{of}` is not a state ({})", robot.state_list()))
                }
                Some(_) if r.signals.get(of).is_some_and(|s| s.derivative_of.is_some()) => {
                    c.fail(&format!("{at}.derivative_of"), format!("`{of}` is itself a derivative"))
                }
                Some(_) if robot.input_names().contains(name) => {
                    c.fail(&format!("{at}.derivative_of"), "only a state can be a derivative".into())
                }
                Some(_) => {}
            }
        }
    }
    if bags {
        let missing: Vec<&String> = names
            .iter()
            .filter(|n| r.signals.get(*n).is_none_or(|s| s.topic.is_none() && s.derivative_of.is_none()))
            .collect();
        if !missing.is_empty() {
            let list: Vec<&str> = missing.iter().map(|s| s.as_str()).collect();
            c.fail(
                "data.signals",
                format!("a bag's signals need a `topic` and `field` each; none for {}", list.join(", ")),
            );
        }
    }
    let mut seen = std::collections::HashSet::new();
    for (i, v) in r.validation_sessions.iter().enumerate() {
        if !seen.insert(v) {
            c.fail(&format!("data.validation_sessions.{i}"), format!("`{v}` is listed twice"));
        }
    }
}

fn check_schedule(c: &mut Problems, s: &super::schedule::ScheduleSpec, robot: &crate::plant::Robot) {
    c.positive("schedule.duration", s.duration);
    c.non_negative("schedule.period", s.period);
    c.positive("schedule.hold_min", s.hold_min);
    if finite(&[s.hold_max, s.hold_min]) && s.hold_max < s.hold_min {
        c.fail("schedule.hold_max", format!("cannot be less than `hold_min` ({} < {})", s.hold_max, s.hold_min));
    }
    c.non_negative("schedule.steady", s.steady);
    if finite(&[s.duration, s.steady]) && s.duration > 0.0 && 2.0 * s.steady >= s.duration {
        c.fail("schedule.steady", format!("two steady stretches of {} s leave nothing of {} s", s.steady, s.duration));
    }
    let b = &robot.bounds;
    if !s.steady_command.is_empty() {
        if s.steady_command.len() != robot.input_dim() {
            c.fail(
                "schedule.steady_command",
                format!(
                    "needs one value per input ({}: {}), got {}",
                    robot.input_dim(),
                    robot.input_names().join(", "),
                    s.steady_command.len()
                ),
            );
        } else {
            for (i, v) in s.steady_command.iter().enumerate() {
                if !(b.u_min[i]..=b.u_max[i]).contains(v) {
                    c.fail(
                        &format!("schedule.steady_command.{i}"),
                        format!("{v} is outside `{}`'s bounds [{}, {}]", robot.inputs[i].name, b.u_min[i], b.u_max[i]),
                    );
                }
            }
        }
    }
    let inputs = robot.input_names();
    for (k, l) in s.limits.iter().enumerate() {
        let at = format!("schedule.limits.{k}");
        c.non_negative(&format!("{at}.max_difference"), l.max_difference);
        for name in &l.inputs {
            if !inputs.contains(name) {
                c.fail(&format!("{at}.inputs"), format!("`{name}` is not an input ({})", inputs.join(", ")));
            }
        }
        if l.inputs[0] == l.inputs[1] {
            c.fail(&format!("{at}.inputs"), format!("`{}` is paired with itself", l.inputs[0]));
        }
    }
}

fn check_train(c: &mut Problems, t: &TrainSpec, state_dim: usize) {
    c.at_least_one("train.hidden_nodes", t.hidden_nodes);
    c.at_least_one("train.batch_size", t.batch_size);
    c.at_least_one("train.epochs", t.epochs);
    c.at_least_one("train.seeds", t.seeds);
    if t.seeds as u64 > crate::util::rng::streams::MAX_MEMBERS {
        c.fail(
            "train.seeds",
            format!(
                "at most {} members per ensemble (their seeds' streams end where tuning's begin), got {}",
                crate::util::rng::streams::MAX_MEMBERS,
                t.seeds
            ),
        );
    }
    if let Some(start) = &t.start_from {
        match (&start.checkpoint, &start.experiment) {
            (Some(_), Some(_)) | (None, None) => c.fail(
                "train.start_from",
                "give either `checkpoint` (a file or directory) or `experiment` with `level` and `source`".into(),
            ),
            (Some(p), None) => {
                if p.trim().is_empty() {
                    c.fail("train.start_from.checkpoint", "must name a checkpoint file or directory".into());
                }
                if start.level.is_some() || start.source.is_some() {
                    c.fail("train.start_from", "`level` and `source` go with `experiment`, not `checkpoint`".into());
                }
            }
            (None, Some(_)) => {
                if start.level.is_none() {
                    c.fail("train.start_from.level", "which level of that experiment to start from".into());
                }
            }
        }
    }
    c.positive("train.learning_rate", t.learning_rate);
    c.non_negative("train.weight_decay", t.weight_decay);
    if !(0.0..1.0).contains(&t.dropout) {
        c.fail("train.dropout", format!("must be in [0, 1), got {}", t.dropout));
    }
    if let Some(w) = &t.loss_weights {
        if w.len() != state_dim {
            c.fail("train.loss_weights", format!("needs one weight per state ({state_dim}), got {}", w.len()));
        }
        if let Some(bad) = w.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            c.fail("train.loss_weights", format!("weights must be zero or positive, got {bad}"));
        }
    }
    match &t.lr_schedule {
        LrSchedule::Constant(_) => {}
        LrSchedule::Linear(l) => {
            if !(l.end_factor > 0.0 && l.end_factor <= 1.0) {
                c.fail("train.lr_schedule.end_factor", format!("must be in (0, 1], got {}", l.end_factor));
            }
        }
        LrSchedule::ReduceOnPlateau(p) => {
            if !(p.factor > 0.0 && p.factor < 1.0) {
                c.fail("train.lr_schedule.factor", format!("must be strictly between 0 and 1, got {}", p.factor));
            }
            c.non_negative("train.lr_schedule.threshold", p.threshold);
            c.non_negative("train.lr_schedule.min_lr", p.min_lr);
            c.non_negative("train.lr_schedule.eps", p.eps);
        }
        LrSchedule::Cyclic(y) => {
            c.positive("train.lr_schedule.base_lr", y.base_lr);
            c.at_least_one("train.lr_schedule.step_size_up", y.step_size_up);
            if finite(&[y.base_lr, t.learning_rate]) && y.base_lr >= t.learning_rate {
                c.fail(
                    "train.lr_schedule.base_lr",
                    format!(
                        "must be below `train.learning_rate` (the cycle's peak), got {} ≥ {}",
                        y.base_lr, t.learning_rate
                    ),
                );
            }
        }
    }
}

fn check_study(c: &mut Problems, spec: &ExperimentSpec, train: &TrainCheck) {
    let Some(study) = &spec.study else { return };
    if study.levels.is_empty() {
        c.fail("study.levels", "must list at least one level".to_string());
    }
    if study.compares_controllers() {
        return check_controller_study(c, study);
    }
    if study.sources.is_empty() {
        c.fail("study.sources", "must list `tuned`, `uniform` or both".to_string());
    }
    if study.sources.contains(&super::study::Source::Tuned) && spec.tune.is_none() {
        c.fail("study.sources", "`tuned` needs a `tune` section (the search space and budget)".to_string());
    }
    for (i, level) in study.levels.iter().enumerate() {
        train.setting(c, &format!("study.levels.{i}"), &study.factor, level);
    }
    if let Some(from) = &study.uniform_from {
        if !study.levels.contains(from) {
            c.fail("study.uniform_from", format!("`{from}` is not one of `study.levels`"));
        }
        if spec.tune.is_none() {
            c.fail(
                "study.uniform_from",
                "takes a level's tuned hyperparameters, so it needs a `tune` section".to_string(),
            );
        }
    }
}

/// A study of controllers: each level names one once, and the models are trained once, as `train` says.
fn check_controller_study(c: &mut Problems, study: &super::StudySpec) {
    let mut seen = Vec::new();
    for (i, level) in study.levels.iter().enumerate() {
        let at = format!("study.levels.{i}");
        let named = match level {
            crate::tune::ParamValue::Str(s) => super::ControllerChoice::named(s),
            other => Err(format!("`{other}` is not a controller (allowed: nempc, mppi, cem)")),
        };
        match named {
            Ok(k) if seen.contains(&k) => c.fail(&at, format!("`{k}` is listed twice")),
            Ok(k) => seen.push(k),
            Err(reason) => c.fail(&at, reason),
        }
    }
    if study.sources != [super::study::Source::Uniform] {
        c.fail(
            "study.sources",
            "a controller study trains one set of models, as `train` says: use `sources: [uniform]`".to_string(),
        );
    }
    if study.uniform_from.is_some() {
        c.fail("study.uniform_from", "has no tuned level to take in a controller study".to_string());
    }
}

/// Every value a tune space can give a trial is checked as `train` would check it: each choice, both ends of a
/// range (every rule on a train key holds on an interval, so the ends decide), the fixed value; a name that is not
/// a train option is refused once, naming the allowed ones.
fn check_tune_space(c: &mut Problems, tune: &super::tune::TuneSpec, train: &TrainCheck) {
    use super::tune::ParamSpec;
    use crate::tune::ParamValue;
    for (name, param) in &tune.space {
        let at = format!("tune.space.{name}");
        if let Err(reason) = super::params::train_option(name) {
            c.fail(&at, reason);
            continue;
        }
        if param.param().problem().is_some() {
            // The domain itself is malformed (`TuneSpec::problems` says how); its values are not judged.
            continue;
        }
        let ends = |low: ParamValue, high: ParamValue| vec![(format!("{at}.low"), low), (format!("{at}.high"), high)];
        let values = match param {
            ParamSpec::Choice(ch) => {
                ch.values.iter().enumerate().map(|(k, v)| (format!("{at}.values.{k}"), v.clone())).collect()
            }
            ParamSpec::Int(r) => ends(ParamValue::Int(r.low), ParamValue::Int(r.high)),
            ParamSpec::Uniform(r) => ends(ParamValue::Float(r.low), ParamValue::Float(r.high)),
            ParamSpec::Loguniform(r) => ends(ParamValue::Float(r.low), ParamValue::Float(r.high)),
            ParamSpec::Fixed(f) => vec![(format!("{at}.value"), f.value.clone())],
        };
        for (field, value) in values {
            train.setting(c, &field, name, &value);
        }
    }
}

/// The checks of the `train` section — its own rules and the memory its models need — kept to be run again on
/// every value a study level or a tune space sets in it: one function judges a key wherever its value comes from.
struct TrainCheck<'a> {
    spec: &'a ExperimentSpec,
    state_dim: usize,
    input_dim: usize,
    available: Option<u64>,
    /// The problems of `train` as written (reported at their own keys).
    base: Vec<(String, String)>,
}

impl<'a> TrainCheck<'a> {
    fn new(spec: &'a ExperimentSpec, state_dim: usize, input_dim: usize) -> Self {
        let mut this = Self { spec, state_dim, input_dim, available: super::memory::available_bytes(), base: vec![] };
        this.base = this.problems(&spec.train);
        this
    }

    /// The problems of `train` in this spec, by the train section's rules and the memory estimates.
    fn problems(&self, train: &TrainSpec) -> Vec<(String, String)> {
        let mut c = Problems::default();
        check_train(&mut c, train, self.state_dim);
        if let Some(available) = self.available {
            let spec = ExperimentSpec { train: train.clone(), ..self.spec.clone() };
            super::memory::check_memory(&mut c, &spec, self.state_dim, self.input_dim, available);
        }
        c.0
    }

    /// Fails `at` for each problem that setting train option `name` to `value` brings, beyond those of `train` as
    /// written: a value that does not fit the key's type or variants, or breaks its range, a cross-field rule or
    /// the memory limit.
    fn setting(&self, c: &mut Problems, at: &str, name: &str, value: &crate::tune::ParamValue) {
        let train = match super::params::with_param(&self.spec.train, name, value) {
            Ok(t) => t,
            Err(reason) => return c.fail(at, reason),
        };
        let own = format!("train.{name}");
        for (field, message) in self.problems(&train) {
            // What `train` as written already breaks is said at its own key; the level is blamed for its own key's
            // new problems and for rules of other keys that only it breaks.
            let said = |(f, m): &(String, String)| *f == field && (field != own || *m == message);
            if self.base.iter().any(said) {
                continue;
            }
            if field == own {
                c.fail(at, format!("`{name}: {value}`: {message}"));
            } else {
                c.fail(at, format!("`{name}: {value}`: {field}: {message}"));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;
    use std::path::Path;

    const BASE: &str = "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n";

    /// The (field, message) of every problem of `BASE` plus `extra`.
    fn problems(extra: &str) -> Vec<(String, String)> {
        let spec = SpecSource::from_text(Path::new("t.yaml"), format!("{BASE}{extra}")).parse().unwrap();
        check(&spec).into_iter().map(|p| (p.field, p.message)).collect()
    }

    #[test]
    fn a_study_level_is_judged_by_the_check_of_the_key_it_sets() {
        // The same words as the train key's own check, at the level.
        let own = problems("train: {batch_size: 0}\n");
        assert_eq!(own, [("train.batch_size".to_string(), "must be at least 1, got 0".to_string())]);
        let level = problems("study: {factor: batch_size, levels: [64, 0], sources: [uniform]}\n");
        assert_eq!(level, [("study.levels.1".to_string(), "`batch_size: 0`: must be at least 1, got 0".to_string())]);
        // A cross-field rule the level breaks names the other key.
        let level = problems(
            "train: {learning_rate: 0.01, lr_schedule: {kind: cyclic, base_lr: 0.001}}\nstudy: {factor: learning_rate, \
             levels: [0.0001], sources: [uniform]}\n",
        );
        assert_eq!(level.len(), 1, "{level:?}");
        assert_eq!(level[0].0, "study.levels.0");
        assert!(
            level[0].1.starts_with("`learning_rate: 0.0001`: train.lr_schedule.base_lr: must be below"),
            "{level:?}"
        );
        // The memory check too, when this machine's memory is known.
        if crate::spec::available_bytes().is_some() {
            let level = problems("study: {factor: hidden_nodes, levels: [100000000], sources: [uniform]}\n");
            assert_eq!(level.len(), 2, "{level:?}");
            assert!(level.iter().all(|(f, m)| f == "study.levels.0" && m.contains("needs about")), "{level:?}");
        }
        assert!(problems("study: {factor: loss, levels: [mse, mae], sources: [uniform]}\n").is_empty());
    }

    #[test]
    fn every_value_of_a_tune_space_is_judged_as_its_key() {
        let space = |s: &str| problems(&format!("tune: {{trials: 2, max_epochs: 2, space: {{{s}}}}}\n"));
        let unknown = space("hidden_nodez: {kind: choice, values: [16]}");
        assert_eq!(unknown.len(), 1);
        assert_eq!(unknown[0].0, "tune.space.hidden_nodez");
        assert!(unknown[0].1.contains("not a train option (allowed: extra_hidden_layers, hidden_nodes"), "{unknown:?}");
        let fields = |p: Vec<(String, String)>| p.into_iter().map(|(f, _)| f).collect::<Vec<_>>();
        assert_eq!(fields(space("dropout: {kind: uniform, low: 0, high: 3.0}")), ["tune.space.dropout.high"]);
        assert_eq!(fields(space("seeds: {kind: int, low: 0, high: 4}")), ["tune.space.seeds.low"]);
        assert_eq!(
            fields(space("activation: {kind: choice, values: [relu, swish]}, init: {kind: fixed, value: 3}")),
            ["tune.space.activation.values.1", "tune.space.init.value"]
        );
        // A malformed domain is said once, by the tune section's own check.
        assert_eq!(
            fields(space("learning_rate: {kind: loguniform, low: 0, high: 0.1}")),
            ["tune.space.learning_rate.low"]
        );
        assert!(space("dropout: {kind: uniform, low: 0, high: 0.5}, hidden_nodes: {kind: int, low: 8, high: 64}")
            .is_empty());
    }

    #[test]
    fn a_non_finite_float_is_said_once() {
        assert_eq!(
            problems("validate: {hold_max: .nan}\n"),
            [("validate.hold_max".to_string(), "must be a finite number, got NaN".to_string())]
        );
        // `positive` would refuse it too, in other words; only the finite check speaks.
        assert_eq!(
            problems("validate: {hold_min: .inf}\n"),
            [("validate.hold_min".to_string(), "must be a finite number, got inf".to_string())]
        );
    }

    #[test]
    fn counts_that_would_wrap_are_refused() {
        let text = "name: t\nplant: {kind: robot, name: r, states: [{name: a, min: 0, max: 1}], inputs: [{name: c, min: \
                    0, max: 1}]}\ndata: {source: recordings, files: [a.csv], period: 0.1, smoothing: {window: 5, order: \
                    18446744073709551615}}\n";
        let spec = SpecSource::from_text(Path::new("t.yaml"), text.to_string()).parse().unwrap();
        let fields: Vec<String> = check(&spec).into_iter().map(|p| p.field).collect();
        assert_eq!(fields, ["data.smoothing.order"]);
        let huge = problems(&format!("control: {{nempc: {{parents: {}, strangers: {}}}}}\n", usize::MAX, usize::MAX));
        assert!(
            huge.iter().any(|(f, m)| f == "control.nempc.parents" && m.contains("must be below the population")),
            "{huge:?}"
        );
    }

    #[test]
    fn a_name_must_make_a_file_name() {
        let spec =
            SpecSource::from_text(Path::new("t.yaml"), BASE.replace("name: t", &format!("name: {}", "x".repeat(256))))
                .parse()
                .unwrap();
        let p = check(&spec);
        assert_eq!(p.len(), 1);
        assert_eq!(
            (p[0].field.as_str(), p[0].message.as_str()),
            ("name", "256 bytes long; a file name takes at most 255")
        );
    }
}
