//! Cross-field and range rules on a parsed spec; each problem names the key it is about.

use super::data::{DataSpec, GeneratorSpec};
use super::experiment::ExperimentSpec;
use super::plant::PlantSpec;
use super::problems::Problems;
use super::train::{LrSchedule, TrainSpec};

/// One rule a spec breaks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    pub field: String,
    pub message: String,
}

/// Every problem of `spec`, in document order; empty when the spec can run.
pub fn check(spec: &ExperimentSpec) -> Vec<Problem> {
    let mut c = Problems::default();
    if spec.name.is_empty() || !spec.name.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_') {
        c.fail("name", format!("`{}` must be non-empty letters, digits, `-` or `_` (it names files)", spec.name));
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
    check_train(&mut c, &spec.train, state_dim);
    if let Some(available) = super::memory::available_bytes() {
        super::memory::check_memory(&mut c, spec, state_dim, plant.input_dim(), available);
    }
    check_study(&mut c, spec);
    for (i, f) in spec.figures.iter().enumerate() {
        if let Err(e) = f.parse::<crate::figures::FigureKind>() {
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
            if d > spec.control.duration {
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
    if let super::ExecutorSpec::Slurm(s) = &spec.resources.executor {
        check_slurm(&mut c, s);
    }
    for (field, message) in spec.live.problems(&plant).into_iter().chain(spec.emulator.problems(&plant)) {
        c.fail(&field, message);
    }
    c.at_least_one("validate.steps", spec.validate.steps);
    c.positive("validate.hold_min", spec.validate.hold_min);
    if spec.validate.hold_max < spec.validate.hold_min {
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
    c.0.into_iter().map(|(field, message)| Problem { field, message }).collect()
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
    let own = ["--array", "--output", "--error", "--chdir", "--parsable", "--wrap", "--job-name"];
    for (i, a) in s.extra_args.iter().enumerate() {
        if let Some(o) = own.iter().find(|o| a == *o || a.starts_with(&format!("{o}="))) {
            c.fail(&at(&format!("extra_args.{i}")), format!("`{o}` is set by moldy for every job"));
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
                    if g.hold_max < g.hold_min {
                        c.fail(
                            "data.generator.hold_max",
                            format!("cannot be less than `hold_min` ({} < {})", g.hold_max, g.hold_min),
                        );
                    }
                }
                GeneratorSpec::Sine(g) => {
                    c.positive("data.generator.frequency_min", g.frequency_min);
                    if g.frequency_max < g.frequency_min {
                        c.fail(
                            "data.generator.frequency_max",
                            format!("cannot be less than `frequency_min` ({} < {})", g.frequency_max, g.frequency_min),
                        );
                    }
                    if g.frequency_max * s.dt > 0.5 {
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
        if g < r.period {
            c.fail("data.max_gap", format!("{g} s is shorter than the period ({} s)", r.period));
        }
    }
    if let Some(k) = r.outliers {
        c.positive("data.outliers", k);
    }
    if let Some(sm) = &r.smoothing {
        if sm.window % 2 == 0 || sm.window < sm.order + 2 {
            c.fail(
                "data.smoothing.window",
                format!("must be odd and at least `order` + 2 ({}), got {}", sm.order + 2, sm.window),
            );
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
    if s.hold_max < s.hold_min {
        c.fail("schedule.hold_max", format!("cannot be less than `hold_min` ({} < {})", s.hold_max, s.hold_min));
    }
    c.non_negative("schedule.steady", s.steady);
    if s.duration > 0.0 && 2.0 * s.steady >= s.duration {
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
    if t.seeds as u64 > crate::rng::streams::MAX_MEMBERS {
        c.fail(
            "train.seeds",
            format!(
                "at most {} members per ensemble (their seeds' streams end where tuning's begin), got {}",
                crate::rng::streams::MAX_MEMBERS,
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
            if y.base_lr >= t.learning_rate {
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

fn check_study(c: &mut Problems, spec: &ExperimentSpec) {
    let Some(study) = &spec.study else { return };
    if study.levels.is_empty() {
        c.fail("study.levels", "must list at least one level".to_string());
    }
    if study.sources.is_empty() {
        c.fail("study.sources", "must list `tuned`, `uniform` or both".to_string());
    }
    if study.sources.contains(&super::study::Source::Tuned) && spec.tune.is_none() {
        c.fail("study.sources", "`tuned` needs a `tune` section (the search space and budget)".to_string());
    }
    for (i, level) in study.levels.iter().enumerate() {
        if let Err(reason) = super::params::with_param(&spec.train, &study.factor, level) {
            c.fail(&format!("study.levels.{i}"), reason);
        }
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
