//! The CLI's end-to-end tests: they drive the real `moldy` executable (spec text in, exit code and output out).

mod common;
use common::*;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};

#[test]
fn shipped_experiments_validate() {
    for name in ["quickstart", "loss_study", "loss_study_paper"] {
        let run = moldy(&["validate", &format!("experiments/{name}.yaml")]);
        assert_eq!(run.code, 0, "{name}: {}", run.stderr);
        assert!(run.stdout.contains(&format!("experiment `{name}`")), "{}", run.stdout);
    }
}

#[test]
fn unknown_key_is_located_with_allowed_keys() {
    let run = refused(
        "name: demo\nplant:\n  kind: pendulum\n  lenght: 2.0\ndata:\n  source: simulate\n  samples: 100\n",
        &[],
    );
    assert!(
        run.stderr
            .contains("spec.yaml:4:3: plant.lenght: unknown field `lenght` (allowed: mass, length, damping, gravity)"),
        "{}",
        run.stderr
    );
}

#[test]
fn wrong_type_is_located_at_the_value() {
    let run = refused("name: demo\nplant: {kind: pendulum}\ndata:\n  source: simulate\n  samples: many\n", &[]);
    assert!(run.stderr.contains("spec.yaml:5:12: data.samples: invalid type: string \"many\""), "{}", run.stderr);
}

#[test]
fn missing_required_field_names_its_path() {
    let run = refused("name: demo\nplant: {kind: pendulum}\ndata:\n  source: simulate\n  dt: 0.01\n", &[]);
    assert!(run.stderr.contains("spec.yaml:3:1: data.samples: missing required field"), "{}", run.stderr);
}

#[test]
fn three_problems_give_three_located_messages() {
    let spec = "name: demo\nplant:\n  kind: grub\n  masss: 5.0\n  height: tall\ndata:\n  source: simulate\n";
    let run = refused(spec, &[]);
    let errors: Vec<&str> = run.stderr.lines().filter(|l| l.starts_with("error: spec.yaml:")).collect();
    assert_eq!(errors.len(), 3, "{}", run.stderr);
    assert!(errors[0].starts_with("error: spec.yaml:4:3: plant.masss: unknown field"), "{}", errors[0]);
    assert!(errors[1].starts_with("error: spec.yaml:5:11: plant.height: invalid type"), "{}", errors[1]);
    assert!(errors[2].starts_with("error: spec.yaml:6:1: data.samples: missing required field"), "{}", errors[2]);
    assert!(run.stderr.contains("the spec has 3 problems; nothing was run"));
}

#[test]
fn bad_inputs_are_refused_with_precise_messages() {
    let table: &[(&str, &[&str], &str)] = &[
        ("name: x\nplant: [kind\n", &[], "spec.yaml:3:1: malformed YAML"),
        ("", &[], "spec.yaml:1:1: name: missing required field"),
        ("- a\n- b\n", &[], "the spec must be a mapping"),
        ("name: x\nplant: {kind: robott}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:15: plant.kind: unknown variant `robott` (allowed: grub, pendulum, robot)"),
        ("name: x\nplant: {kind: robot}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:1: plant.states: missing required field"),
        (&robot("[{name: a, min: 1, max: 1}]", "[{name: c, min: 0, max: 1}]", ""), &[], "plant.states.0.max: the bounds must be finite with min < max, got [1, 1]"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: a, min: 0, max: 1}]", ""), &[], "plant.inputs.0.name: `a` names two signals"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1, wrap: true}]", ""), &[], "plant.inputs.0: `wrap` and `interest` are for states"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {b: {column: x}}\n"), &[], "data.signals.b: `b` is not a state or input of the r plant (a, c)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {a: {derivative_of: z}}\n"), &[], "data.signals.a.derivative_of: `z` is not a state (a)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {a: {topic: /a}}\n"), &[], "data.signals.a: `topic` and `field` go together"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  smoothing: {window: 4}\n"), &[], "data.smoothing.window: must be odd and at least `order` + 2 (5), got 4"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  max_gap: 0.01\n"), &[], "data.max_gap: 0.01 s is shorter than the period (0.1 s)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  validation_sessions: [s, s]\n"), &[], "data.validation_sessions.1: `s` is listed twice"),
        (&grub("schedule: {hold_min: 3, hold_max: 1}"), &[], "schedule.hold_max: cannot be less than `hold_min` (1 < 3)"),
        (&grub("schedule: {steady_command: [1, 2]}"), &[], "schedule.steady_command: needs one value per input (4: p0_cmd, p1_cmd, p2_cmd, p3_cmd), got 2"),
        (&grub("schedule: {limits: [{inputs: [p0_cmd, p9], max_difference: 5}]}"), &[], "schedule.limits.0.inputs: `p9` is not an input"),
        (&grub("train: {start_from: {checkpoint: a.safetensors, experiment: e}}"), &[], "train.start_from: give either `checkpoint`"),
        (&grub("train: {start_from: {experiment: e}}"), &[], "train.start_from.level: which level of that experiment to start from"),
        (&grub("train: {start_from: {checkpoint: a.safetensors}}\ntune: {trials: 2, max_epochs: 2, space: {hidden_nodes: {kind: choice, values: [8, 16]}}}"), &[], "train.start_from: the models to start from fix the layers and activation; the tune space cannot vary `hidden_nodes`"),
        ("name: x\nplant: {mass: 1}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:1: plant.kind: missing required field"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: tape, samples: 100}\n", &[], "data.source: unknown variant `tape` (allowed: simulate, file, recordings)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, target: dx}\n", &[], "data.target: unknown variant `dx` (allowed: delta_x, next_x)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, generator: {kind: step, hold_min: 3, hold_max: 1}}\n", &[], "data.generator.hold_max: cannot be less than `hold_min` (1 < 3)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, generator: {kind: step, hold: 3}}\n", &[], "data.generator.hold: unknown field `hold`"),
        ("name: x\nplant: {kind: pendulum, mass: -1}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:31: plant.mass: must be a positive number, got -1"),
        ("name: bad name\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:1:7: name: `bad name` must be non-empty letters"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\nresources: {device: gpu}\n", &[], "resources.device: unknown device `gpu` (allowed: auto, cpu, cuda, cuda:N)"),
        (GOOD, &["--set", "training.epochs=5"], "--set training.epochs=5: training: unknown field `training`"),
        (GOOD, &["--set", "train.epochz=5"], "--set train.epochz=5: train.epochz: unknown field `epochz`"),
        (GOOD, &["--set", "data.samples=0"], "--set data.samples=0: data.samples: must be at least 10"),
        (GOOD, &["--set", "data.samples=100000000000"], "data.samples: needs about 12.0 TB of memory (100000000000 samples × 5 values × 24 B), more than the "),
        (GOOD, &["--set", "data.samples=lots"], "--set data.samples=lots: data.samples: invalid type: string \"lots\""),
        (GOOD, &["--set", "data.samples"], "parse --set data.samples: expected PATH=VALUE"),
        (&grub("train: {epochs: 0}"), &[], "spec.yaml:4:17: train.epochs: must be at least 1, got 0"),
        (&grub("train: {seeds: -1}"), &[], "spec.yaml:4:16: train.seeds: invalid value: integer `-1`, expected usize"),
        (&grub("train: {seeds: 20000}"), &[], "spec.yaml:4:16: train.seeds: at most 9999 members per ensemble"),
        (&grub("train: {activation: swish}"), &[], "train.activation: unknown variant `swish` (allowed: relu, tanh, sigmoid, leaky_relu)"),
        (&grub("control: {nempc: {population: 0}}"), &[], "control.nempc.population: must be at least 2, got 0"),
        (&grub("control: {nempc: {horizon: 0}}"), &[], "control.nempc.horizon: must be at least 1, got 0"),
        (&grub("control: {nempc: {selection: {kind: tournament, size: 5000}}}"), &[], "control.nempc.selection.size: cannot exceed the population (5000 > 1000)"),
        (&grub("control: {nempc: {parents: 900, strangers: 200}}"), &[], "control.nempc.parents: parents + strangers must be below the population (900 + 200 ≥ 1000)"),
        (&grub("control: {nempc: {knots: 60, horizon: 50}}"), &[], "control.nempc.knots: cannot exceed the horizon (60 > 50)"),
        (&grub("control: {nempc: {q: [1.0]}}"), &[], "control.nempc.q: needs one weight per state of interest (2) or none, got 1"),
        (&grub("control: {nempc: {r: [1, 1, 1, -1]}}"), &[], "control.nempc.r: weights must be zero or positive, got -1"),
        (&grub("control: {reference: {kind: steps, points: [[0.0, 2.5]]}}"), &[], "control.reference.points.0: a reference outside the plant's bounds"),
        (&grub("control: {rate: -5}"), &[], "spec.yaml:4:17: control.rate: must be a positive number, got -5"),
        (&grub("control: {nempc: {foo: 1}}"), &[], "spec.yaml:4:19: control.nempc.foo: unknown field `foo`"),
        (&grub("control: {reference: {kind: steps, hold: 1, extra: 2}}"), &[], "control.reference.extra: unknown field `extra` (allowed: points, hold)"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {learning_rate: {kind: loguniform, low: 1.0e-2, high: 1.0e-4}}}"), &[], "tune.space.learning_rate.high: must be greater than `low`"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {learning_rate: {kind: loguniform, low: 0.0, high: 1.0e-4}}}"), &[], "tune.space.learning_rate.low: must be positive on a log scale, got 0"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {x: {kind: choice, values: []}}}"), &[], "tune.space.x.values: must list at least one value"),
        (&grub("study: {levels: [mse, l4], sources: [uniform]}"), &[], "study.levels.1: `loss: l4`: unknown variant `l4` (allowed: mse, mae, rmse, smooth_l1, cosine)"),
        (&grub("study: {levels: [mse], sources: [tuned]}"), &[], "study.sources: `tuned` needs a `tune` section"),
        (&grub("live: {link: {kind: udp, listen: \"nonsense\"}}"), &[], "spec.yaml:4:34: live.link.listen: `nonsense` is not a `host:port` address"),
        (&grub("live: {link: {kind: udpp}}"), &[], "live.link.kind: unknown variant `udpp` (allowed: udp, ros1, ros2)"),
        (&grub("live: {safe_command: [1, 2]}"), &[], "spec.yaml:4:22: live.safe_command: needs one value per input (p0_cmd, p1_cmd, p2_cmd, p3_cmd), got 2"),
        (&grub("live: {safe_command: [1, 2, 3, 900]}"), &[], "live.safe_command.3: 900 is outside the bounds [0, 275] of `p3_cmd`"),
        (&grub("emulator: {drop_probability: 2}"), &[], "spec.yaml:4:30: emulator.drop_probability: must be in [0, 1), got 2"),
        (&grub("live: {link: {kind: ros1, state: {topic: /s, fields: [\"data[0]\"]}}}"), &[], "live.link.state: `fields` names 1 fields for the 8 signals (p0, p1, p2, p3, u_dot, v_dot, u, v)"),
        (&grub("live: {link: {kind: ros1, state: {topic: /s, type: geometry_msgs/Twist}}}"), &[], "live.link.state: message type `geometry_msgs/Twist` is not one a link reads; use std_msgs/Float64MultiArray, sensor_msgs/JointState"),
        (&grub("live: {link: {kind: ros1, master: \"localhost:11311\"}}"), &[], "live.link.master: `localhost:11311` is not a master URI such as http://127.0.0.1:11311"),
        (&grub("live: {link: {kind: ros2, domain_id: 300}}"), &[], "live.link.domain_id: 300 is not a ROS 2 domain (0 to 232)"),
        (GOOD, &["--set", "name.first=1"], "parse --set name.first=1: `name` is not a mapping"),
    ];
    for (spec, extra, expected) in table {
        let run = refused(spec, extra);
        assert!(run.stderr.contains(expected), "for {spec:?} {extra:?} expected {expected:?}, got:\n{}", run.stderr);
    }
}

#[test]
fn overrides_apply_like_the_file() {
    let dir = Scratch::new();
    dir.write("spec.yaml", GOOD);
    let run = moldy_in(&dir.0, &["validate", "spec.yaml", "--set", "data.samples=2000", "--set", "data.target=next_x"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
}

#[test]
fn missing_spec_file_is_bad_input() {
    let run = moldy(&["validate", "does/not/exist.yaml"]);
    assert_eq!(run.code, 2);
    assert!(run.stderr.contains("read spec file does/not/exist.yaml"), "{}", run.stderr);
}

#[test]
fn bad_cli_usage_exits_2_and_help_shows_examples() {
    assert_eq!(moldy(&["frobnicate"]).code, 2);
    assert_eq!(moldy(&["run", "experiments/quickstart.yaml", "--device", "tpu"]).code, 2);
    let bench = moldy(&["bench", "trian"]);
    assert_eq!(bench.code, 2);
    assert!(bench.stderr.contains("`trian`") && bench.stderr.contains("data, train, nempc, study"), "{}", bench.stderr);
    let help = moldy(&["run", "--help"]);
    assert_eq!(help.code, 0);
    assert!(help.stdout.contains("Examples:") && help.stdout.contains("--set"), "{}", help.stdout);
    let version = moldy(&["--version"]);
    assert_eq!(version.stdout.trim(), format!("moldy {}", env!("CARGO_PKG_VERSION")));
}

/// The bench's plumbing, not its speed: every row of `bench study --quick` is there with finite ratios.
#[test]
fn bench_study_prints_its_rows_with_finite_ratios() {
    let run = moldy(&["bench", "study", "--quick"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    for row in ["study: train 4 tanh seeds", "study: nempc 12 → 128 → 8", "study: nempc 12 → 128 → 128 → 8"] {
        let line =
            run.stdout.lines().find(|l| l.starts_with(row)).unwrap_or_else(|| panic!("no `{row}`:\n{}", run.stdout));
        let ratio: f64 = line
            .split("; ")
            .nth(1)
            .and_then(|r| r.split('×').next())
            .and_then(|r| r.parse().ok())
            .unwrap_or_else(|| panic!("no ratio in `{line}`"));
        assert!(ratio.is_finite() && ratio > 0.0, "{line}");
    }
    assert_eq!(run.stdout.lines().filter(|l| l.starts_with("  baseline:")).count(), 5, "{}", run.stdout);
}

#[test]
fn figures_of_a_missing_database_are_refused() {
    // Figures of an experiment that was never run: bad input, nothing drawn.
    let dir = Scratch::new();
    let run = moldy_in(&dir.0, &["figures", "--results", "out", "--experiment", "nope"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
}

#[test]
fn doctor_runs_without_ld_library_path_and_reports_libtorch() {
    let run = moldy(&["doctor"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("libtorch       2.11.0"), "{}", run.stdout);
    assert!(run.stdout.contains("cuda linked    yes") || !run.stdout.contains("cu1"), "{}", run.stdout);
    assert!(run.stdout.contains("sqlite         3."), "{}", run.stdout);
}

#[test]
fn moldy_isa_caps_the_kernels_and_an_unknown_level_is_bad_input() {
    let capped = |level: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_moldy")).arg("doctor").env("MOLDY_ISA", level).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stdout).into_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stdout, stderr) = capped("avx2");
    assert_eq!(code, Some(0), "{stderr}");
    let line = stdout.lines().find(|l| l.starts_with("kernels use")).unwrap_or_else(|| panic!("{stdout}"));
    assert!(!line.split('(').next().unwrap().contains("avx512"), "AVX-512 in use under MOLDY_ISA=avx2: {line}");
    assert!(line.contains("capped by MOLDY_ISA=avx2"), "{line}");
    if moldy::kernels::isa::Cpu::detect().avx2_fma {
        assert!(line.starts_with("kernels use    avx2 path; "), "{line}");
    }
    let (code, stdout, stderr) = capped("portable");
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stdout.contains("kernels use    portable path; none (CPU has: "), "{stdout}");
    let (code, stdout, stderr) = capped("avx3");
    assert_eq!(code, Some(2), "{stdout}{stderr}");
    assert!(stderr.contains("MOLDY_ISA=\"avx3\" names no instruction-set level"), "{stderr}");
    assert!(stdout.is_empty(), "{stdout}");
}

#[test]
fn binary_carries_libtorch_runpath() {
    let out = Command::new("readelf").args(["-d", env!("CARGO_BIN_EXE_moldy")]).output();
    let Ok(out) = out else {
        eprintln!("readelf not installed; skipping the RUNPATH check");
        return;
    };
    let text = String::from_utf8_lossy(&out.stdout);
    let runpath = text.lines().find(|l| l.contains("(RUNPATH)")).unwrap_or_else(|| panic!("no RUNPATH:\n{text}"));
    let dir = runpath.split('[').nth(1).unwrap().trim_end_matches(']');
    assert!(Path::new(dir).join("libtorch_cpu.so").exists(), "RUNPATH {dir} lacks libtorch_cpu.so");
}

/// Rows of a read-only SQL query, as CSV lines without the header.
fn sql(dir: &Path, query: &str) -> Vec<String> {
    let run = moldy_in(dir, &["query", "--results", "out", "--format", "csv", "sql", query]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    run.stdout.lines().skip(1).map(|l| l.trim().to_string()).collect()
}

#[test]
fn a_tiny_study_runs_end_to_end_and_a_rerun_redoes_nothing() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = ["run", spec, "--device", "cpu", "--results", "out", "--set", "tune.trials=3", "--set", "train.seeds=2"];
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("dataset   done: built 4000 samples (3200 train / 800 validation)"), "{}", run.stdout);
    // 2 loss levels × (tuned, uniform) × 2 seeds; 2 studies × 3 trials; the PID baseline.
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models WHERE state = 'ok'"), ["8"]);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models"), ["8"]);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM tuning_trials WHERE state IN ('complete', 'pruned')"), ["6"]);
    assert_eq!(sql(&dir.0, "SELECT count(DISTINCT level) FROM models"), ["2"]);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM open_loop"), ["8"]);
    // One NEMPC trial per model, plus the PID and analytical baselines.
    assert_eq!(
        sql(&dir.0, "SELECT controller, count(*) FROM control_trials GROUP BY 1 ORDER BY 1"),
        ["analytical,1", "nempc,8", "pid,1"]
    );
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM trajectories WHERE name = 'tracking'"), ["10"]);
    // Every checkpoint recorded exists with the recorded sha256.
    let rows = sql(&dir.0, "SELECT checkpoint_path, checkpoint_sha256 FROM models");
    for row in rows {
        let (path, sha) = row.split_once(',').unwrap();
        let bytes = std::fs::read(dir.0.join(path.trim_matches('"')))
            .or_else(|_| std::fs::read(path.trim_matches('"')))
            .unwrap();
        assert_eq!(moldy::util::hash::sha256_hex(&bytes), sha.trim_matches('"'));
    }
    let iae = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae.code, 0, "{}", iae.stderr);
    for row in ["pid", "analytical", "nempc/tuned", "nempc/uniform", "loss=mse", "loss=smooth_l1"] {
        assert!(iae.stdout.contains(row), "{row} missing from\n{}", iae.stdout);
    }
    // The comparison: every configuration ranked, the best the reference, Holm-adjusted p-values never below the
    // raw ones, and the baselines among them.
    let compare = moldy_in(&dir.0, &["query", "--results", "out", "--format", "csv", "compare"]);
    assert_eq!(compare.code, 0, "{}", compare.stderr);
    let lines: Vec<&str> = compare.stdout.lines().collect();
    assert!(lines[0].starts_with("configuration,n,median,median CI,group,δ,test,p,p Holm,diff"), "{}", lines[0]);
    assert_eq!(lines.len(), 1 + 6, "{}", compare.stdout);
    assert_eq!(lines.iter().filter(|l| l.contains(",ref,")).count(), 1, "one reference: {}", compare.stdout);
    for name in ["pid", "analytical", "mse/tuned", "smooth_l1/uniform"] {
        assert!(lines.iter().any(|l| l.starts_with(name)), "{name} missing from {}", compare.stdout);
    }
    let pairs =
        moldy_in(&dir.0, &["query", "--results", "out", "--format", "json", "compare", "--all-pairs", "--paired"]);
    assert_eq!(pairs.code, 0, "{}", pairs.stderr);
    let json: serde_json::Value = serde_json::from_str(&pairs.stdout).unwrap();
    let rows = json.as_array().expect("an array of pairs");
    assert_eq!(rows.len(), 15, "6 configurations, 15 pairs");
    // Models of two levels share their seeds (member k's seed comes from the experiment seed and k): paired.
    assert!(rows.iter().any(|r| r["test"] == "W"), "{rows:?}");
    let bad = moldy_in(&dir.0, &["query", "--results", "out", "compare", "--reference", "cosine/tuned"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("no configuration `cosine/tuned`"), "{}", bad.stderr);
    // The run recorded its CPU and kernel path.
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM runs WHERE cpu IS NULL OR kernels IS NULL"), ["0"]);
    let figs = std::fs::read_dir(dir.0.join("out/figures/quickstart")).unwrap().count();
    assert!(figs >= 6, "the spec's three figures as PNG and SVG: {figs} files");
    // One recorded model, controlled again from the command line; the grub task refuses a pendulum model.
    let path =
        sql(&dir.0, "SELECT checkpoint_path FROM models WHERE state = 'ok' LIMIT 1")[0].trim_matches('"').to_string();
    let control =
        moldy_in(&dir.0, &["control", spec, "--model", &path, "--set", "control.duration=1", "--device", "cpu"]);
    assert_eq!(control.code, 0, "{}", control.stderr);
    assert!(
        control.stdout.contains("NEMPC on pendulum (50 steps at 50 Hz") && control.stdout.contains("theta"),
        "{}",
        control.stdout
    );
    // A configuration's checkpoints in its order (the first whose trials all kept the pendulum up), controlled
    // again, repeat the study's trials: same seeds, same noise, and the same lock-step.
    let rows = sql(
        &dir.0,
        "SELECT m.checkpoint_path, printf('%.3f', c.total_iae) FROM control_trials c JOIN models m ON m.id = c.model_id \
         WHERE (m.level, m.hparam_source) = (SELECT m.level, m.hparam_source FROM control_trials c \
         JOIN models m ON m.id = c.model_id GROUP BY 1, 2 HAVING sum(c.state <> 'ok') = 0 ORDER BY 1, 2 LIMIT 1) \
         ORDER BY m.job_key",
    );
    let (paths, recorded): (Vec<String>, Vec<String>) = rows
        .iter()
        .map(|r| r.split_once(',').map(|(p, v)| (p.trim_matches('"').to_string(), v.trim_matches('"').to_string())))
        .map(Option::unwrap)
        .unzip();
    assert_eq!(paths.len(), 2, "{rows:?}");
    let again = moldy_in(&dir.0, &["control", spec, "--model", &paths[0], "--model", &paths[1], "--device", "cpu"]);
    assert_eq!(again.code, 0, "{}", again.stderr);
    let repeated: Vec<String> = again
        .stdout
        .lines()
        .filter(|l| l.split_whitespace().next().is_some_and(|w| w.ends_with(".safetensors")))
        .map(|l| l.split_whitespace().nth(1).unwrap().to_string())
        .collect();
    assert_eq!(repeated, recorded, "{}", again.stdout);
    assert!(again.stdout.contains("each solve served all 2 trials at once"), "{}", again.stdout);
    let grub = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/loss_study.yaml");
    let wrong = moldy_in(&dir.0, &["control", grub, "--model", &path]);
    assert_eq!(wrong.code, 2, "{}", wrong.stderr);
    assert!(wrong.stderr.contains("model card key `state_names` names 2 signals"), "{}", wrong.stderr);
    let again = moldy_in(&dir.0, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert!(again.stdout.contains("(reused)"), "{}", again.stdout);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models"), ["8"], "a rerun must not add rows");
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM runs"), ["2"]);
    assert_eq!(
        sql(&dir.0, "SELECT sum(attempts) FROM jobs"),
        sql(&dir.0, "SELECT count(*) FROM jobs"),
        "nothing redone"
    );
}

/// `--results` and `--db` on each subcommand that takes them do what `--help` says; the others refuse them.
#[test]
fn results_and_db_flags_do_what_help_says_on_every_subcommand() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let small = "study.levels=[mse] study.sources=[uniform] train.seeds=1 train.epochs=2 data.samples=600 \
                 control.duration=0.4 figures=[]";
    let with = |head: &[&str]| -> Vec<String> {
        let sets = small.split_whitespace().flat_map(|s| ["--set", s]);
        head.iter().copied().chain(sets).map(str::to_string).collect()
    };
    let run = |args: Vec<String>| moldy_in(&dir.0, &args.iter().map(String::as_str).collect::<Vec<_>>());
    // run: the database goes to --db, everything else under --results.
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "out", "--db", "elsewhere/my.sqlite"]));
    assert_eq!(r.code, 0, "{}\n{}", r.stdout, r.stderr);
    assert!(dir.0.join("elsewhere/my.sqlite").is_file());
    assert!(!dir.0.join("out/moldy.sqlite").exists(), "--db was ignored");
    assert!(dir.0.join("out/models").is_dir() && dir.0.join("out/datasets").is_dir());
    // The run records the commit this binary was built from, as git itself names it.
    let head = Command::new("git").args(["rev-parse", "HEAD"]).current_dir(env!("CARGO_MANIFEST_DIR")).output();
    match head.ok().filter(|o| o.status.success()) {
        Some(o) => {
            let commit = String::from_utf8_lossy(&o.stdout).trim().to_string();
            let conn = rusqlite::Connection::open(dir.0.join("elsewhere/my.sqlite")).unwrap();
            let recorded: String = conn.query_row("SELECT git_revision FROM runs", [], |r| r.get(0)).unwrap();
            assert!(recorded == commit || recorded == format!("{commit}-dirty"), "{recorded} vs HEAD {commit}");
        }
        None => moldy::kernels::isa::testing::skipped("cli::git revision check", "the sources are not a git checkout"),
    }
    // query, status and figures read the database --db names; without it they look in --results.
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "out", "--db", "elsewhere/my.sqlite", "--format", "csv"]);
    assert_eq!(q.code, 0, "{}", q.stderr);
    assert!(q.stdout.contains("quickstart"), "{}", q.stdout);
    let db = ["--db", "elsewhere/my.sqlite"];
    let q = moldy_in(&dir.0, &[&["query", "models", "--format", "json"][..], &db].concat());
    assert_eq!(q.code, 0, "{}", q.stderr);
    let models: serde_json::Value = serde_json::from_str(&q.stdout).expect("--format json prints JSON");
    assert_eq!(models.as_array().map(Vec::len), Some(1), "{}", q.stdout);
    let q = moldy_in(&dir.0, &[&["query", "runs", "--experiment", "nope"][..], &db].concat());
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert!(q.stderr.contains("no such experiment (recorded: quickstart)"), "{}", q.stderr);
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "out"]);
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert!(q.stderr.contains("out/moldy.sqlite: no such file"), "{}", q.stderr);
    let st = moldy_in(&dir.0, &["status", "--db", "elsewhere/my.sqlite"]);
    assert_eq!(st.code, 0, "{}", st.stderr);
    assert!(st.stdout.contains("quickstart"), "{}", st.stdout);
    let f = moldy_in(&dir.0, &["figures", "open_loop", "--db", "elsewhere/my.sqlite", "--results", "out"]);
    assert_eq!(f.code, 0, "{}", f.stderr);
    assert!(dir.0.join("out/figures/quickstart").is_dir(), "figures go under --results");
    // data writes its dataset under --results; data and train write no database, so they refuse --db.
    let d = run(with(&["data", spec, "--results", "data-out"]));
    assert_eq!(d.code, 0, "{}", d.stderr);
    assert!(dir.0.join("data-out/datasets").is_dir());
    for command in ["data", "train"] {
        let before = dir.files();
        let r = run(with(&[command, spec, "--results", "x", "--db", "x.sqlite"]));
        assert_eq!(r.code, 2, "{command}: {}", r.stderr);
        assert!(r.stderr.contains(&format!("`moldy {command}` writes no results database")), "{}", r.stderr);
        assert_eq!(dir.files(), before, "{command} --db wrote files");
    }
    // control takes no results directory, and says so as a usage error.
    let c = moldy_in(&dir.0, &["control", spec, "--model", "m.safetensors", "--results", "out"]);
    assert_eq!(c.code, 2, "{}", c.stderr);
    assert!(c.stderr.contains("unexpected argument '--results'"), "{}", c.stderr);
    // A results path that is a file is bad input, and the file is left alone.
    dir.write("taken", "mine");
    for command in ["run", "data", "train"] {
        let r = run(with(&[command, spec, "--results", "taken"]));
        assert_eq!(r.code, 2, "{command}: {}", r.stderr);
        assert!(r.stderr.contains("use results directory taken: it exists and is not a directory"), "{}", r.stderr);
        assert_eq!(std::fs::read_to_string(dir.0.join("taken")).unwrap(), "mine");
    }
    // A database file that is not SQLite is named once, as bad input.
    dir.write("bad/moldy.sqlite", &"not a database ".repeat(300));
    let q = moldy_in(&dir.0, &["query", "runs", "--results", "bad"]);
    assert_eq!(q.code, 2, "{}", q.stderr);
    assert_eq!(q.stderr.matches("bad/moldy.sqlite").count(), 1, "{}", q.stderr);
    assert!(q.stderr.contains("not an SQLite database"), "{}", q.stderr);
    let before = dir.files();
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "bad"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert_eq!(dir.files(), before, "a run refused for its database wrote files");
    // Two runs sharing a database through --db exclude each other, whatever their results directories.
    let held = std::fs::File::create(dir.0.join("elsewhere/moldy.lock")).unwrap();
    held.try_lock().unwrap();
    let r = run(with(&["run", spec, "--device", "cpu", "--results", "out-2", "--db", "elsewhere/my.sqlite"]));
    assert_eq!(r.code, 2, "{}", r.stderr);
    assert!(r.stderr.contains("elsewhere/moldy.lock is held by"), "{}", r.stderr);
    drop(held);
}

/// A stage that fails as a whole is reported as failed, the run goes on, and the exit code says so.
#[test]
fn a_failed_figures_stage_is_reported_as_failed_and_the_rest_is_kept() {
    let dir = Scratch::new();
    // The figures' directory cannot be made: a file stands where it goes.
    dir.write("out/figures", "in the way");
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let mut args = vec!["run", spec, "--device", "cpu", "--results", "out"];
    for set in ["study.levels=[mse]", "study.sources=[uniform]", "train.seeds=1", "train.epochs=2", "data.samples=600"]
    {
        args.extend(["--set", set]);
    }
    args.extend(["--set", "control.duration=0.4", "--set", "figures=[open_loop]"]);
    let r = moldy_in(&dir.0, &args);
    assert_eq!(r.code, 1, "{}\n{}", r.stdout, r.stderr);
    let line =
        r.stdout.lines().find(|l| l.trim_start().starts_with("figures")).unwrap_or_else(|| panic!("{}", r.stdout));
    assert!(line.contains("FAILED: ") && !line.contains("done"), "{line}");
    assert!(r.stdout.contains("\nfailed: figures: "), "{}", r.stdout);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models WHERE state = 'ok'"), ["1"]);
    assert_eq!(std::fs::read_to_string(dir.0.join("out/figures")).unwrap(), "in the way");
}

#[test]
fn data_command_summarizes_and_numpy_layout_is_complete() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let run = moldy_in(&dir.0, &["data", spec, "--results", "out", "--set", "data.generator.kind=step"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("source step"), "{}", run.stdout);
    assert!(run.stdout.contains("(contiguous blocks)"), "{}", run.stdout);
    assert!(run.stdout.contains("theta_dot") && run.stdout.contains("coverage"), "{}", run.stdout);
    let names: Vec<String> =
        dir.files().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    for f in ["manifest.json", "normalization.json", "train_inputs.npy", "train_targets.npy", "validation_inputs.npy"] {
        assert!(names.iter().any(|n| n == f), "{f} missing from {names:?}");
    }
    assert!(!names.iter().any(|n| n.contains("tmp")), "temporary files left: {names:?}");
}

fn fixture(name: &str) -> String {
    format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn file_spec(path: &str, extra: &str) -> String {
    format!(
        "name: rec\nplant: {{kind: pendulum}}\ndata:\n  source: file\n  path: {path}\n  states: [theta_dot, theta]\n  inputs: [torque]\n  time_column: time\n  period: 0.02\n{extra}"
    )
}

#[test]
fn recorded_csv_imports_as_a_sequential_dataset() {
    let dir = Scratch::new();
    dir.write("spec.yaml", &file_spec(&fixture("pendulum_log.csv"), "  stride: 2\n"));
    let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    // 201 recorded rows, 2 ahead: 199 transitions; 2 of 10 blocks (19 or 20 rows each) held out; the model step
    // is 2 × 0.02 s.
    assert!(run.stdout.contains("dt 0.04 s"), "{}", run.stdout);
    let ok = ["rows: 160 train, 39 validation", "rows: 159 train, 40 validation", "rows: 161 train, 38 validation"];
    assert!(ok.iter().any(|r| run.stdout.contains(r)), "{}", run.stdout);
    assert!(run.stdout.contains("(contiguous blocks)"), "{}", run.stdout);
}

#[test]
fn bad_data_files_are_refused_naming_file_row_and_column() {
    let cases: &[(&str, &str, &str)] = &[
        (
            "nan.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,nan,0.1,0\n",
            "nan.csv: row 3, column `theta_dot`: NaN is not a finite number",
        ),
        (
            "ragged.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,0,0.1\n",
            "ragged.csv: row 3: expected 4 columns, found 3",
        ),
        ("empty.csv", "", "empty.csv: the file holds no data rows"),
        (
            "time.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,0,0.1,0\n0.01,0,0.1,0\n",
            "time.csv: row 4, column `time`: time does not increase",
        ),
        (
            "cols.csv",
            "time,omega,theta,torque\n0,0,0.1,0\n0.02,0,0.1,0\n",
            "column `theta_dot` named by `data.states` is not in the file",
        ),
    ];
    for (name, text, expected) in cases {
        let dir = Scratch::new();
        let data = dir.write(name, text);
        dir.write("spec.yaml", &file_spec(data.to_str().unwrap(), ""));
        let before = dir.files();
        let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
        assert_eq!(run.code, 2, "{name}: {}", run.stderr);
        assert!(run.stderr.contains(expected), "{name}: expected {expected:?}, got {}", run.stderr);
        assert_eq!(dir.files(), before, "{name}: nothing may be written");
        assert!(!dir.0.join("out").exists());
    }
    let dir = Scratch::new();
    dir.write("spec.yaml", &file_spec("missing.csv", ""));
    let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
    assert_eq!(run.code, 2);
    assert!(
        run.stderr.contains("read data file ./missing.csv") || run.stderr.contains("missing.csv: No such file"),
        "{}",
        run.stderr
    );
    let wrong_dims = refused(&file_spec("x.csv", "").replace("[theta_dot, theta]", "[theta]"), &[]);
    assert!(
        wrong_dims.stderr.contains("data.states: 1 columns listed, the pendulum plant has 2 states (theta_dot, theta)"),
        "{}",
        wrong_dims.stderr
    );
}

#[test]
fn simulate_writes_named_columns_that_follow_the_pressure_law() {
    let dir = Scratch::new();
    let mut cmds = String::from("p0_cmd,p1_cmd,p2_cmd,p3_cmd\n");
    for _ in 0..50 {
        cmds.push_str("250,250,100,100\n");
    }
    dir.write("cmds.csv", &cmds);
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/loss_study.yaml");
    let run = moldy_in(&dir.0, &["simulate", spec, "--commands", "cmds.csv", "--out", "traj.csv", "--dt", "0.02"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let text = std::fs::read_to_string(dir.0.join("traj.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "time,p0,p1,p2,p3,u_dot,v_dot,u,v,p0_cmd,p1_cmd,p2_cmd,p3_cmd");
    let last: Vec<f64> = text.lines().last().unwrap().split(',').map(|c| c.parse().unwrap()).collect();
    assert_eq!(text.lines().count(), 52);
    assert!((last[0] - 1.0).abs() < 1e-12);
    // ṗ = α (p_cmd − p), α = 2.856/s, from 200 kPa: p0(1 s) = 250 − 50 e^{−2.856}.
    let expected = 250.0 - 50.0 * (-2.856f64).exp();
    assert!((last[1] - expected).abs() < 1e-4, "{} vs {expected}", last[1]);
    let bad = moldy_in(&dir.0, &["simulate", spec, "--commands", "cmds.csv", "--out", "t2.csv", "--x0", "1,2"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("2 values given, the grub plant has 8 states"), "{}", bad.stderr);
    assert!(!dir.0.join("t2.csv").exists());
}

#[test]
fn schema_command_prints_the_committed_schema() {
    let run = moldy(&["schema"]);
    assert_eq!(run.code, 0);
    let committed =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/schemas/experiment.schema.json")).unwrap();
    assert_eq!(run.stdout, committed);
}

/// What an experiment's results are, without ids, timings or run bookkeeping: the rows that must come out the same
/// however often a run was killed.
fn results_fingerprint(dir: &Path) -> Vec<String> {
    let queries = [
        "SELECT level, hparam_source, seed, state, epochs, best_epoch, printf('%.9g', best_validation_loss), checkpoint_sha256 FROM models ORDER BY level, hparam_source, seed",
        "SELECT level, number, params, state, epochs, pruned_at, printf('%.9g', objective) FROM tuning_trials ORDER BY level, number",
        "SELECT m.level, m.hparam_source, m.seed, o.horizon_steps, printf('%.9g', o.total_iae) FROM open_loop o JOIN models m ON m.id = o.model_id ORDER BY 1, 2, 3",
        "SELECT controller, state, printf('%.9g', total_iae) FROM control_trials ORDER BY controller, total_iae",
        "SELECT kind, state, count(*) FROM jobs GROUP BY kind, state ORDER BY kind, state",
        "SELECT count(*) FROM training_epochs",
        "SELECT count(*) FROM tuning_epochs",
    ];
    queries.iter().flat_map(|q| sql(dir, q).into_iter().map(move |row| format!("{q}: {row}"))).collect()
}

fn results_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = Scratch::files_under(&dir.join("out"))
        .into_iter()
        .filter(|p| !p.to_string_lossy().contains("moldy.sqlite"))
        .map(|p| p.strip_prefix(dir).unwrap().display().to_string())
        .collect();
    names.sort();
    names
}

/// `kill -9` at N random points (N = 10; MOLDY_KILL_POINTS for a long mode): each point in a fresh results
/// directory, killed once early and once more while resuming, then run to the end. Every final database equals an
/// uninterrupted run's, row for row, with no job left running and no orphan or half-written file.
#[test]
fn killed_runs_resume_to_the_same_results() {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = [
        "run",
        spec,
        "--device",
        "cpu",
        "--results",
        "out",
        "--set",
        "tune.trials=4",
        "--set",
        "train.seeds=2",
        "--set",
        "control.duration=3",
    ];
    let reference = Scratch::new();
    let run = moldy_in(&reference.0, &args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let starts = run.stderr.lines().filter(|l| is_job_start(l)).count();
    let expected = results_fingerprint(&reference.0);
    let expected_files = results_files(&reference.0);
    assert!(expected.len() > 20, "the fixture study records too little to compare: {expected:?}");

    // Each point kills a run as it starts its n-th job (one of the first two thirds, so that jobs are left), then
    // the resumed run as it starts its first or second (it may have finished them all), and a third run finishes.
    assert!(starts > 12, "the study starts too few jobs to kill it at:\n{}", run.stderr);
    let points: usize = std::env::var("MOLDY_KILL_POINTS").ok().and_then(|v| v.parse().ok()).unwrap_or(10);
    let mut rng = moldy::util::rng::Rng::new(99);
    for point in 0..points {
        let dir = Scratch::new();
        let first = 1 + rng.below(2 * starts as u64 / 3) as usize;
        assert_eq!(kill_at(&dir.0, &args, first), Some(true), "kill point {point}: job start {first}");
        let second = 1 + rng.below(2) as usize;
        let resumed = kill_at(&dir.0, &args, second);
        assert!(resumed.is_some(), "kill point {point}: the resumed run failed");
        let last = moldy_in(&dir.0, &args);
        assert_eq!(last.code, 0, "kill point {point}: the final run failed:\n{}", last.stderr);
        assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"], "kill point {point}");
        let got = results_fingerprint(&dir.0);
        for (a, b) in expected.iter().zip(&got) {
            assert_eq!(a, b, "kill point {point} (job starts {first}, {second}): the results differ");
        }
        assert_eq!(expected.len(), got.len(), "kill point {point}: the row counts differ");
        assert_eq!(expected_files, results_files(&dir.0), "kill point {point}: orphan or half-written files");
    }
}

#[test]
fn a_database_from_a_newer_moldy_is_refused_and_left_untouched() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = ["run", spec, "--device", "cpu", "--results", "out", "--set", "tune.trials=3", "--set", "train.seeds=1"];
    assert_eq!(moldy_in(&dir.0, &args).code, 0);
    let db = dir.0.join("out/moldy.sqlite");
    rusqlite::Connection::open(&db).unwrap().pragma_update(None, "user_version", 99).unwrap();
    let before = std::fs::read(&db).unwrap();
    for run in [moldy_in(&dir.0, &args), moldy_in(&dir.0, &["query", "iae", "--results", "out"])] {
        assert_eq!(run.code, 2, "{}", run.stderr);
        assert!(run.stderr.contains("schema version 99, newer than this moldy's"), "{}", run.stderr);
    }
    assert_eq!(std::fs::read(&db).unwrap(), before);
}

#[test]
fn init_writes_a_template_that_validates_and_never_overwrites() {
    let dir = Scratch::new();
    let run = moldy_in(&dir.0, &["init", "demo"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("wrote demo.yaml"), "{}", run.stdout);
    let text = std::fs::read_to_string(dir.0.join("demo.yaml")).unwrap();
    assert!(text.contains("name: demo\n") && text.contains("# "), "{text}");
    let valid = moldy_in(&dir.0, &["validate", "demo.yaml"]);
    assert_eq!(valid.code, 0, "{}", valid.stderr);
    assert!(valid.stdout.contains("experiment `demo`"), "{}", valid.stdout);

    let again = moldy_in(&dir.0, &["init", "demo"]);
    assert_eq!(again.code, 2);
    assert!(again.stderr.contains("write demo.yaml: the file exists"), "{}", again.stderr);
    assert_eq!(std::fs::read_to_string(dir.0.join("demo.yaml")).unwrap(), text, "overwritten");

    let other = moldy_in(&dir.0, &["init", "other", "--out", "spec.yaml"]);
    assert_eq!(other.code, 0, "{}", other.stderr);
    assert!(std::fs::read_to_string(dir.0.join("spec.yaml")).unwrap().contains("name: other\n"));
    let bad = moldy_in(&dir.0, &["init", "bad name"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("name: `bad name` must be"), "{}", bad.stderr);
    assert!(!dir.0.join("bad name.yaml").exists());
}

/// Rows of `query` on the results database under `dir/out`, read in this process (a `moldy query` costs a
/// libtorch start), each row's columns joined by `,`.
fn db(dir: &Path, query: &str) -> Vec<String> {
    use rusqlite::types::Value;
    let conn =
        rusqlite::Connection::open_with_flags(dir.join("out/moldy.sqlite"), rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    let mut stmt = conn.prepare(query).unwrap();
    let n = stmt.column_count();
    let rows = stmt.query_map([], |row| {
        let cells: Vec<String> = (0..n)
            .map(|i| match row.get::<_, Value>(i).unwrap() {
                Value::Null => String::new(),
                Value::Integer(v) => v.to_string(),
                Value::Real(v) => v.to_string(),
                Value::Text(v) => v,
                Value::Blob(v) => format!("{} bytes", v.len()),
            })
            .collect();
        Ok(cells.join(","))
    });
    rows.unwrap().map(Result::unwrap).collect()
}

/// The tiny study of the end-to-end test.
fn tiny_study<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let mut args =
        vec!["run", spec, "--device", "cpu", "--results", "out", "--set", "tune.trials=3", "--set", "train.seeds=2"];
    args.extend_from_slice(extra);
    args
}

/// Attempts per job kind, e.g. `["baseline,2", "control,2", …]`.
fn attempts(dir: &Path) -> Vec<String> {
    db(dir, "SELECT kind, max(attempts) FROM jobs GROUP BY kind ORDER BY kind")
}

#[test]
fn force_redoes_a_stage_and_everything_after_it_without_duplicate_rows() {
    let dir = Scratch::new();
    let first = moldy_in(&dir.0, &tiny_study(&[]));
    assert_eq!(first.code, 0, "{}", first.stderr);
    let counts = |dir: &Path| {
        ["models", "training_epochs", "open_loop", "control_trials", "trajectories", "tuning_trials", "datasets"]
            .map(|t| format!("{t} {}", db(dir, &format!("SELECT count(*) FROM {t}"))[0]))
    };
    let before = counts(&dir.0);

    let control = moldy_in(&dir.0, &tiny_study(&["--force", "control"]));
    assert_eq!(control.code, 0, "{}", control.stderr);
    assert_eq!(attempts(&dir.0), ["baseline,2", "control,2", "dataset,1", "train,1", "tune,1", "validate,1"]);
    assert!(!control.stderr.contains("train loss="), "training was redone:\n{}", control.stderr);
    assert!(control.stderr.contains("control loss=mse/tuned: NEMPC with 2 models"), "{}", control.stderr);
    assert!(control.stderr.contains("figures: "), "{}", control.stderr);
    assert_eq!(counts(&dir.0), before, "a forced stage must replace its rows, not add to them");

    // Validation is a job of its own: forcing it redoes it and control, not the training.
    let validate = moldy_in(&dir.0, &tiny_study(&["--force", "validate"]));
    assert_eq!(validate.code, 0, "{}", validate.stderr);
    assert_eq!(attempts(&dir.0), ["baseline,3", "control,3", "dataset,1", "train,1", "tune,1", "validate,2"]);
    assert_eq!(counts(&dir.0), before);

    let train = moldy_in(&dir.0, &tiny_study(&["--force", "train"]));
    assert_eq!(train.code, 0, "{}", train.stderr);
    assert_eq!(attempts(&dir.0), ["baseline,4", "control,4", "dataset,1", "train,2", "tune,1", "validate,3"]);
    assert!(!train.stderr.contains("tune loss="), "tuning was redone:\n{}", train.stderr);
    assert_eq!(counts(&dir.0), before);

    let all = moldy_in(&dir.0, &tiny_study(&["--force", "dataset", "--force", "figures"]));
    assert_eq!(all.code, 0, "{}", all.stderr);
    assert_eq!(attempts(&dir.0), ["baseline,5", "control,5", "dataset,2", "train,3", "tune,2", "validate,4"]);
    assert!(all.stdout.contains("dataset   done: built"), "{}", all.stdout);
    assert_eq!(counts(&dir.0), before);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);

    let bad = moldy_in(&dir.0, &tiny_study(&["--force", "training"]));
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("unknown stage `training` (allowed: dataset, tune, train, validate"), "{}", bad.stderr);
    let help = moldy(&["run", "--help"]);
    assert!(help.stdout.contains("Every later stage is redone too"), "{}", help.stdout);
}

/// Starts `moldy args` in `dir` as a user's shell would (no `LD_LIBRARY_PATH`), with its log to read line by line.
fn spawn_logging(
    dir: &Path,
    args: &[&str],
    stdout: std::process::Stdio,
) -> (std::process::Child, std::io::BufReader<std::process::ChildStderr>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_moldy"))
        .args(args)
        .current_dir(dir)
        .env_remove("LD_LIBRARY_PATH")
        .stdout(stdout)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    (child, stderr)
}

/// Runs `moldy args` in `dir` and sends it Ctrl-C (SIGINT) at the first line of its log that `when` accepts: its
/// output, its log lines, and whether the signal was sent. Without `LD_LIBRARY_PATH`, as a user's shell runs it.
fn interrupt_at(dir: &Path, args: &[&str], when: impl Fn(&str) -> bool) -> (std::process::Output, Vec<String>, bool) {
    use std::io::BufRead;
    let (child, stderr) = spawn_logging(dir, args, std::process::Stdio::piped());
    let mut lines = Vec::new();
    let mut sent = false;
    for line in stderr.lines() {
        let line = line.unwrap();
        if !sent && when(&line) {
            send_signal(child.id(), "INT");
            sent = true;
        }
        lines.push(line);
    }
    (child.wait_with_output().unwrap(), lines, sent)
}

/// Whether a log line announces a job starting (`Progress::job`'s first line): after it, that job and every later
/// one are still to come, so a kill there lands on a running process.
fn is_job_start(line: &str) -> bool {
    let starts = [" trials of up to ", " seeds × ", " models over ", ": tuning the gains", ": NEMPC on the true plant"];
    starts.iter().any(|s| line.contains(s)) || (line.contains("] control ") && line.contains(": NEMPC with "))
}

/// Runs moldy in `dir` and SIGKILLs it as it logs its `nth` job start (from 1): `Some(true)` when the kill landed
/// (it died of SIGKILL); `Some(false)` when it ended first, having logged fewer starts, with exit code 0; `None`
/// when it ended any other way.
fn kill_at(dir: &Path, args: &[&str], nth: usize) -> Option<bool> {
    use std::io::BufRead;
    use std::os::unix::process::ExitStatusExt;
    let (mut child, stderr) = spawn_logging(dir, args, std::process::Stdio::null());
    let mut starts = 0;
    for line in stderr.lines() {
        let Ok(line) = line else { break };
        starts += usize::from(is_job_start(&line));
        if starts == nth {
            send_signal(child.id(), "KILL");
            break;
        }
    }
    let status = child.wait().unwrap();
    match (status.signal(), status.code()) {
        (Some(SIGKILL), _) => Some(true),
        (None, Some(0)) if starts < nth => Some(false),
        _ => None,
    }
}

#[test]
fn ctrl_c_stops_cleanly_and_the_next_run_resumes() {
    let dir = Scratch::new();
    // Trainings long enough to be caught running.
    let args = tiny_study(&["--set", "train.epochs=100"]);
    // The dataset and the studies are done; a training has begun.
    let (out, lines, sent) =
        interrupt_at(&dir.0, &args, |line| line.contains("train loss=") && line.contains("× 100 epochs"));
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), lines.join("\n"));
    assert!(sent, "no training started:\n{stderr}");
    assert_eq!(out.status.code(), Some(130), "{stdout}\n{stderr}");
    assert!(stderr.contains("interrupted: finishing running jobs, starting no new ones"), "{stderr}");
    assert!(stdout.contains("interrupted: stopped train loss="), "{stdout}");
    assert!(stdout.contains("run `moldy run` again to resume"), "{stdout}");
    assert_eq!(db(&dir.0, "SELECT state FROM runs"), ["interrupted"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state = 'running'"), ["0"]);
    let stopped = db(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'train' AND state = 'interrupted'");
    assert_ne!(stopped, ["0"], "{stdout}\n{stderr}");
    // A stopped training leaves no model, done or not, and no file.
    assert_eq!(
        db(&dir.0, "SELECT count(*) FROM models m JOIN jobs j ON j.key = m.job_key WHERE j.state <> 'done'"),
        ["0"]
    );
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state = 'done' AND kind = 'control'"), ["0"]);
    let files = results_files(&dir.0);
    assert!(!files.iter().any(|f| f.contains("tmp")), "half-written files: {files:?}");
    let models: Vec<&String> = files.iter().filter(|f| f.contains("/models/")).collect();
    assert_eq!(
        models.len(),
        2 * db(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'train' AND state = 'done' AND key NOT LIKE '%/seed-%'")
            [0]
        .parse::<usize>()
        .unwrap(),
        "{models:?}"
    );

    let again = moldy_in(&dir.0, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM models WHERE state = 'ok'"), ["8"], "as an uninterrupted run");
    assert_eq!(
        db(&dir.0, "SELECT controller, count(*) FROM control_trials GROUP BY 1 ORDER BY 1"),
        ["analytical,1", "nempc,8", "pid,1"]
    );
}

/// A rerun with other control settings records new trials beside the old ones; the comparison, the per-model IAE
/// and the figures read only the latest, never a mix of two trial lengths.
#[test]
fn after_a_control_change_only_the_latest_trials_are_compared() {
    let dir = Scratch::new();
    let first = moldy_in(&dir.0, &tiny_study(&["--set", "control.duration=2"]));
    assert_eq!(first.code, 0, "{}", first.stderr);
    let second = moldy_in(&dir.0, &tiny_study(&["--set", "control.duration=1"]));
    assert_eq!(second.code, 0, "{}", second.stderr);
    // Both runs' trials are kept: 8 NEMPC and 2 baselines each.
    assert_eq!(db(&dir.0, "SELECT count(*) FROM control_trials"), ["20"]);
    assert_eq!(db(&dir.0, "SELECT DISTINCT steps FROM current_control_trials"), ["50"]);
    let iae = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae.code, 0, "{}", iae.stderr);
    let rows: Vec<Vec<&str>> = iae.stdout.lines().skip(1).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 6, "{}", iae.stdout);
    for cells in rows {
        // Trials that fail are counted apart from the statistics (`n`, `failed`); together they are one trial per
        // model of the latest run: two per configuration, one per baseline.
        let expected = if cells[0].starts_with("nempc") { 2 } else { 1 };
        let trials: usize = cells[3].parse::<usize>().unwrap() + cells[4].parse::<usize>().unwrap();
        assert_eq!(trials, expected, "{cells:?}");
    }
}

/// A tuning batch trains in groups of shared architecture, and a group can hold trials 0 and 5 while the next holds
/// 1 and 2: a stop during the first group must leave all six on record, or the resumed study has a gap in its
/// trial numbers and cannot be rebuilt.
#[test]
fn a_study_stopped_in_its_first_ensemble_of_a_batch_resumes() {
    let dir = Scratch::new();
    let args = tiny_study(&[
        "--set",
        "tune.sampler={kind: grid, points: 2}",
        "--set",
        "tune.trials=6",
        "--set",
        "tune.batch=6",
        "--set",
        "tune.max_epochs=400",
        "--set",
        "study.levels=[mse]",
        "--set",
        "train.epochs=2",
        "--set",
        "control.duration=1",
    ]);
    // This seed's grid order puts trial 5 beside trial 0.
    let (out, lines, sent) =
        interrupt_at(&dir.0, &args, |line| line.contains("tune loss=mse: trials 0, 5 train as one ensemble"));
    assert!(sent, "the batch did not start with trials 0 and 5:\n{}", lines.join("\n"));
    assert_eq!(out.status.code(), Some(130), "{}", lines.join("\n"));
    assert_eq!(
        db(&dir.0, "SELECT group_concat(number) FROM (SELECT number FROM tuning_trials ORDER BY number)"),
        ["0,1,2,3,4,5"]
    );
    let again = moldy_in(&dir.0, &args);
    assert_eq!(again.code, 0, "{}", again.stderr);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM tuning_trials WHERE state IN ('complete', 'pruned')"), ["6"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs WHERE state <> 'done'"), ["0"]);
}

/// An IAE objective's reports to ASHA, and what a killed study resumes from.
fn tuning_fingerprint(dir: &Path) -> Vec<String> {
    let mut rows = sql(dir, "SELECT level, number, params, state, epochs, pruned_at, printf('%.9g', objective) FROM tuning_trials ORDER BY level, number");
    rows.extend(sql(dir, "SELECT t.level, t.number, r.step, printf('%.9g', r.value) FROM tuning_reports r JOIN tuning_trials t ON t.id = r.trial_id ORDER BY 1, 2, 3"));
    rows
}

#[test]
fn iae_objectives_are_evaluated_at_the_rungs_and_a_killed_study_resumes_on_them() {
    let dir = Scratch::new();
    let objective = ["--set", "tune.objective=control_iae", "--set", "tune.trials=4", "--set", "tune.max_epochs=4"];
    let mut args = tiny_study(&objective);
    args.extend_from_slice(&["--set", "study.sources=[tuned]"]);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    // The tuning studies' starts, the first job starts of the run.
    let studies = run.stderr.lines().filter(|l| l.contains("] tune ") && is_job_start(l)).count();
    assert_eq!(studies, 2, "{}", run.stderr);
    // quickstart's ASHA (grace 1, factor 3) below 4 epochs has rungs at epochs 1 and 3: reports only there.
    let steps = db(&dir.0, "SELECT DISTINCT step FROM tuning_reports ORDER BY step");
    assert_eq!(steps, ["1", "3"]);
    // A pruned trial's objective is its last report; a complete one's is its best model's control IAE, a positive
    // number of the same kind (no validation loss sneaks in: those are below 1 here).
    let pruned = db(
        &dir.0,
        "SELECT count(*) FROM tuning_trials t WHERE state = 'pruned' AND objective IS NOT (SELECT value FROM \
         tuning_reports r WHERE r.trial_id = t.id ORDER BY step DESC LIMIT 1)",
    );
    assert_eq!(pruned, ["0"]);
    let complete = db(&dir.0, "SELECT min(objective) FROM tuning_trials WHERE state = 'complete'");
    let best: f64 = complete[0].parse().unwrap();
    assert!(best > 1.0, "control IAE over 2 s at 50 Hz: {best}");
    let trials = db(&dir.0, "SELECT count(*) FROM tuning_trials WHERE state IN ('complete', 'pruned')");
    assert_eq!(trials, ["8"], "4 trials for each of 2 levels");

    // Killed while tuning, twice, then resumed: the same trials, reports and choices as the uninterrupted study
    // (ASHA's rungs are rebuilt from the recorded reports, not from validation losses).
    let expected = tuning_fingerprint(&dir.0);
    let mut rng = moldy::util::rng::Rng::new(5);
    for point in 0..3 {
        let again = Scratch::new();
        // Killed as one of the studies starts, then as the resumed run starts its first job (a study to resume).
        let study = 1 + rng.below(studies as u64) as usize;
        assert_eq!(kill_at(&again.0, &args, study), Some(true), "kill point {point}: study {study}");
        assert_eq!(kill_at(&again.0, &args, 1), Some(true), "kill point {point}: the resumed run");
        let last = moldy_in(&again.0, &args);
        assert_eq!(last.code, 0, "kill point {point}:\n{}", last.stderr);
        assert_eq!(tuning_fingerprint(&again.0), expected, "kill point {point}");
    }
}

#[test]
fn trials_that_share_an_architecture_train_together_with_the_results_they_get_alone() {
    // A random sampler and no early stopping make the trials independent of the order they finish in, so asking
    // three at a time must give the same trials, and (members of an ensemble being independent) the same results.
    let common =
        ["--set", "tune.sampler={kind: random}", "--set", "tune.scheduler={kind: none}", "--set", "tune.trials=6"];
    let trials = |dir: &Path| {
        db(
            dir,
            "SELECT level, number, params, state, epochs, printf('%.6g', objective) FROM tuning_trials ORDER BY 1, 2",
        )
    };
    let alone = Scratch::new();
    let run = moldy_in(&alone.0, &tiny_study(&common));
    assert_eq!(run.code, 0, "{}", run.stderr);
    let together = Scratch::new();
    let mut args = tiny_study(&common);
    args.extend_from_slice(&["--set", "tune.batch=3"]);
    let run = moldy_in(&together.0, &args);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains("train as one ensemble"), "no two trials shared an architecture:\n{}", run.stderr);
    assert_eq!(trials(&together.0), trials(&alone.0));
    assert_eq!(trials(&alone.0).len(), 12);
}

/// A one-state, one-input robot read from `file`: both signals from `topic`'s `field`.
fn probe_spec(file: &str, topic: &str, field: &str, extra: &str) -> String {
    format!(
        "name: probe\nplant:\n  kind: robot\n  name: probe\n  states: [{{name: x, min: -1.0e9, max: 1.0e9}}]\n  \
         inputs: [{{name: c, min: -1.0e9, max: 1.0e9}}]\ndata:\n  source: recordings\n  files: [{file}]\n  \
         period: 0.5\n  signals:\n    x: {{topic: {topic}, field: \"{field}\"}}\n    c: {{topic: {topic}, field: \"{field}\"}}\n{extra}"
    )
}

#[test]
fn bad_recordings_are_refused_naming_file_topic_field_and_time() {
    let readers = |name: &str| fixture(&format!("readers/{name}"));
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            probe_spec(&readers("ros1.bag"), "/nope", "data[0]", ""),
            vec![
                "ros1.bag: no topic `/nope`",
                "/arm (rad_msgs/BellowsArmState)",
                "/array (std_msgs/Float64MultiArray)",
            ],
        ),
        (
            probe_spec(&readers("ros2.mcap"), "/array", "nosuch[0]", ""),
            vec!["ros2.mcap: topic `/array`", "has no numeric field `nosuch[0]`", "data[i]"],
        ),
        (
            probe_spec(&readers("problems.mcap"), "/raw", "data", ""),
            vec!["problems.mcap: topic `/raw`", "has no message definition in the file"],
        ),
        (
            probe_spec(&readers("backwards.bag"), "/x", "data", ""),
            vec!["backwards.bag: topic `/x`", "comes before the previous one"],
        ),
        (probe_spec(&readers("nan.mcap"), "/x", "data", ""), vec!["nan.mcap: topic `/x`: field `data` is NaN at"]),
        (
            probe_spec(&readers("ros1.bag"), "/array", "data[0]", "").replace("period: 0.5", "period: 100.0"),
            vec!["ros1.bag: no stretch of the recording is long enough for one transition"],
        ),
        (
            probe_spec(&readers("ros1.bag"), "/array", "data[0]", "")
                .replace("max: 1.0e9}]\n  inputs", "max: 0.001}]\n  inputs"),
            vec![
                "ros1.bag: `x` (topic /array field data[0]) lies outside its bounds [-1000000000, 0.001]",
                "% of its samples",
            ],
        ),
    ];
    for (spec, expected) in &cases {
        for command in ["data", "run"] {
            let dir = Scratch::new();
            dir.write("spec.yaml", spec);
            let before = dir.files();
            let run = moldy_in(&dir.0, &[command, "spec.yaml", "--results", "out"]);
            assert_eq!(run.code, 2, "{command} {spec}: {}", run.stderr);
            for e in expected {
                assert!(run.stderr.contains(e), "{command}: expected {e:?} in:\n{}", run.stderr);
            }
            assert_eq!(dir.files(), before, "{command}: nothing may be written");
        }
    }
    // A signal without a topic in a bag is caught by validation, naming the signals.
    let run = refused(&probe_spec("a.bag", "/x", "data", "").replace("    c: {topic: /x, field: \"data\"}\n", ""), &[]);
    assert!(run.stderr.contains("a bag's signals need a `topic` and `field` each; none for c"), "{}", run.stderr);
}

#[test]
fn the_shipped_robot_study_learns_from_bags_and_validates_on_a_held_out_session() {
    let dir = Scratch::new();
    let spec = format!("{}/experiments/grub_from_bags.yaml", env!("CARGO_MANIFEST_DIR"));
    let out = dir.0.join("out");
    let quick = ["--set", "train.epochs=8", "--set", "train.seeds=2", "--set", "study.levels=[mse]"];
    let mut args = vec!["run", spec.as_str(), "--results", out.to_str().unwrap()];
    args.extend_from_slice(&quick);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("control   skipped: the robot `grub` is declared by its signals"), "{}", run.stdout);
    // Three sessions; session_b (60 s at 50 Hz) is held out whole and validated open-loop over its 2999 steps.
    let models = moldy_in(&dir.0, &["query", "--results", "out", "--format", "csv", "models"]);
    assert_eq!(models.code, 0, "{}", models.stderr);
    let rows: Vec<&str> = models.stdout.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{}", models.stdout);
    for row in &rows {
        let open_loop: f64 = row.split(',').nth(8).unwrap().parse().expect("an open-loop IAE");
        assert!(open_loop.is_finite() && open_loop > 0.0, "{row}");
    }
    let steps = sql(&dir.0, "SELECT DISTINCT horizon_steps FROM open_loop");
    assert_eq!(steps, ["2999"]);
    let status = moldy_in(&dir.0, &["status", "--results", "out"]);
    assert!(status.stdout.contains("control skipped by the latest run: the robot `grub`"), "{}", status.stdout);
    assert!(out.join("figures/grub_from_bags/open_loop.png").exists());
    // The held-out session as moldy resampled it from the bag matches the noise-free trajectory the fixture script
    // simulated (truth_session_b.csv): within the sensor noise (σ 0.002 rad, 0.5 kPa, smoothed) and the ~1 ms
    // between the bag's first receive time and its first header stamp.
    let held = std::fs::read_dir(out.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().path().join("held_out.npy"))
        .next()
        .unwrap();
    let (cols, values) = read_npy_f64(&held);
    assert_eq!(cols, 2 + 8 + 4);
    let truth = std::fs::read_to_string(fixture("grub-bags/truth_session_b.csv")).unwrap();
    let header: Vec<&str> = truth.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> =
        truth.lines().skip(1).map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
    let at = |name: &str, t: f64| {
        let c = header.iter().position(|h| *h == name).unwrap();
        let k = ((t / 0.02).floor() as usize).min(rows.len() - 2);
        let f = (t - rows[k][0]) / (rows[k + 1][0] - rows[k][0]);
        rows[k][c] * (1.0 - f) + rows[k + 1][c] * f
    };
    for (name, col, mean_tol, max_tol) in [("u", 8, 0.004, 0.03), ("v", 9, 0.004, 0.03), ("p0", 2, 1.0, 6.0)] {
        let errors: Vec<f64> = values.chunks(cols).map(|r| (r[col] - at(name, r[1])).abs()).collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        assert!(errors.len() > 2900, "{}", errors.len());
        assert!(mean < mean_tol && max < max_tol, "{name}: mean error {mean}, max {max}");
    }
}

/// The shape and values of a 2-D little-endian f64 `.npy` file, read the plain way.
fn read_npy_f64(path: &Path) -> (usize, Vec<f64>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    assert!(header.contains("'<f8'"), "{header}");
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let cols: usize = shape.split(',').nth(1).unwrap().trim().parse().unwrap();
    let values = bytes[10 + len..].chunks(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    (cols, values)
}

#[test]
fn fine_tuning_starts_from_a_simulated_model_and_refuses_a_mismatch() {
    let dir = Scratch::new();
    let root = env!("CARGO_MANIFEST_DIR");
    // A model of the simulated grub, then the bags' robot fine-tuned from it (its signals have the grub's names).
    dir.write(
        "sim.yaml",
        "name: sim\nplant: {kind: grub}\ndata: {source: simulate, samples: 2000, dt: 0.02}\ntrain: {hidden_nodes: 32, epochs: 3, seeds: 2, batch_size: 128}\n",
    );
    let run = moldy_in(
        &dir.0,
        &["run", "sim.yaml", "--results", "out", "--set", "control.duration=0.2", "--set", "control.baselines=[]"],
    );
    assert_eq!(run.code, 0, "{}", run.stderr);
    let spec = format!("{root}/experiments/grub_from_bags.yaml");
    let tune = |extra: &[&str]| {
        let mut args =
            vec!["run", spec.as_str(), "--results", "out", "--set", "train.hidden_nodes=32", "--set", "train.epochs=2"];
        args.extend_from_slice(&["--set", "train.seeds=2", "--set", "study.levels=[mse]"]);
        args.extend_from_slice(extra);
        moldy_in(&dir.0, &args)
    };
    let level = sql(&dir.0, "SELECT DISTINCT level FROM models");
    assert_eq!(level.len(), 1, "{level:?}");
    let start = format!("train.start_from={{experiment: sim, level: {}, source: uniform}}", level[0]);
    let run = tune(&["--set", &start]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let hparams = sql(&dir.0, "SELECT hparams FROM models m JOIN experiments e ON e.id = m.experiment_id WHERE e.name = 'grub_from_bags' LIMIT 1");
    assert!(hparams[0].contains("start_from"), "{hparams:?}");
    // Other sizes: refused, naming both.
    // Other sizes, another normalization: bad input, refused before anything runs.
    let jobs = sql(&dir.0, "SELECT count(*) FROM jobs");
    let run = tune(&["--set", &start, "--set", "train.hidden_nodes=16"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("was trained with layer sizes [12, 32, 8], this training has [12, 16, 8]"),
        "{}",
        run.stderr
    );
    let run = tune(&["--set", &start, "--set", "data.normalization=standard"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("was trained with normalization Max, this dataset has Standard"), "{}", run.stderr);
    // The level by its value alone names the same configuration.
    let run = tune(&["--set", "train.start_from={experiment: sim, level: default}"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE state = 'failed'"), ["0"]);
    let _ = jobs;
    // No such experiment: bad input, refused before anything runs.
    let jobs = sql(&dir.0, "SELECT count(*) FROM jobs");
    let run = tune(&["--set", "train.start_from={experiment: nope, level: mse}"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("experiment `nope` has no trained models of level `mse`"), "{}", run.stderr);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs"), jobs);
}

#[test]
fn a_schedule_steps_every_input_within_bounds_and_simulate_replays_it() {
    let dir = Scratch::new();
    let spec = format!("{}/experiments/grub_from_bags.yaml", env!("CARGO_MANIFEST_DIR"));
    let limits = "schedule.limits=[{inputs: [p0_cmd, p1_cmd], max_difference: 60.0}]";
    let run =
        moldy_in(&dir.0, &["schedule", &spec, "--out", "cmds.csv", "--set", "schedule.duration=60", "--set", limits]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("3000 rows of 4 inputs"), "{}", run.stdout);
    let text = std::fs::read_to_string(dir.0.join("cmds.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("time,p0_cmd,p1_cmd,p2_cmd,p3_cmd"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 3000);
    assert!((rows[1][0] - 0.02).abs() < 1e-12);
    // Steady 2 s at the spec's steady command at both ends; in between, every value within [0, 275] and the pair
    // within 60 kPa of each other.
    for r in rows[..100].iter().chain(&rows[2900..]) {
        assert_eq!(&r[1..], &[200.0; 4]);
    }
    assert!(rows.iter().all(|r| r[1..].iter().all(|v| (0.0..=275.0).contains(v))));
    assert!(rows.iter().all(|r| (r[1] - r[2]).abs() <= 60.0 + 1e-9));
    let changes = rows.windows(2).filter(|w| w[1][3] != w[0][3]).count();
    assert!((8..=60).contains(&changes), "p2_cmd changed {changes} times in 56 s of 1–5 s holds");
    // The same file drives the simulated grub at its own period (no --dt): a trajectory of 3000 steps of 0.02 s.
    dir.write("grub.yaml", "name: g\nplant: {kind: grub}\ndata: {source: simulate, samples: 100, dt: 0.01}\n");
    let sim = moldy_in(&dir.0, &["simulate", "grub.yaml", "--commands", "cmds.csv", "--out", "traj.csv"]);
    assert_eq!(sim.code, 0, "{}", sim.stderr);
    assert!(sim.stdout.contains("3000 steps of 0.02 s"), "{}", sim.stdout);
    // A robot has no simulator to replay it on: refused, naming why.
    let robot = moldy_in(&dir.0, &["simulate", &spec, "--commands", "cmds.csv", "--out", "x.csv"]);
    assert_eq!(robot.code, 2);
    assert!(robot.stderr.contains("has no simulator"), "{}", robot.stderr);
    assert!(!dir.0.join("x.csv").exists());
}

#[test]
fn a_robot_with_many_signals_learns_like_the_grub() {
    // A 3-joint arm: 24 states (per joint 4 pressures, 2 angles, 2 rates) and 12 inputs, recorded as CSV sessions.
    let dir = Scratch::new();
    let (mut states, mut inputs, mut header) = (String::new(), String::new(), vec!["time".to_string()]);
    for j in 0..3 {
        for k in 0..4 {
            states += &format!("    - {{name: p{j}{k}, unit: kPa, min: -10, max: 400}}\n");
        }
        for a in ["u", "v"] {
            states += &format!("    - {{name: {a}{j}, unit: rad, min: -2, max: 2}}\n");
        }
        for a in ["u", "v"] {
            states += &format!("    - {{name: {a}{j}_dot, unit: rad/s, min: -10, max: 10}}\n");
        }
        for k in 0..4 {
            inputs += &format!("    - {{name: c{j}{k}, unit: kPa, min: 0, max: 300}}\n");
        }
    }
    let names: Vec<String> = states
        .lines()
        .chain(inputs.lines())
        .map(|l| l.split("name: ").nth(1).unwrap().split(',').next().unwrap().to_string())
        .collect();
    header.extend(names.iter().cloned());
    let mut signals = String::new();
    for j in 0..3 {
        for a in ["u", "v"] {
            signals += &format!("    {a}{j}_dot: {{derivative_of: {a}{j}}}\n");
        }
    }
    for session in 0..3 {
        let mut csv = header.iter().filter(|h| !h.ends_with("_dot")).cloned().collect::<Vec<_>>().join(",") + "\n";
        for k in 0..600 {
            let t = k as f64 * 0.02 + session as f64;
            let mut row = vec![t.to_string()];
            for name in names.iter().filter(|n| !n.ends_with("_dot")) {
                let phase = name.bytes().map(f64::from).sum::<f64>();
                let v = match name.as_bytes()[0] {
                    b'p' => 150.0 + 100.0 * (0.3 * t + phase).sin(),
                    b'c' => 150.0 + 100.0 * (0.3 * t + phase + 0.2).sin(),
                    _ => (0.5 * t + phase).sin(),
                };
                row.push(v.to_string());
            }
            csv += &(row.join(",") + "\n");
        }
        dir.write(&format!("run{session}.csv"), &csv);
    }
    dir.write(
        "arm.yaml",
        &format!(
            "name: arm\nplant:\n  kind: robot\n  name: arm3\n  states:\n{states}  inputs:\n{inputs}data:\n  source: recordings\n  \
             files: [run*.csv]\n  period: 0.04\n  validation_sessions: [run1]\n  signals:\n{signals}train: {{hidden_nodes: 32, \
             epochs: 3, seeds: 2, batch_size: 64}}\nfigures: [open_loop]\n"
        ),
    );
    let run = moldy_in(&dir.0, &["run", "arm.yaml", "--results", "out"]);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let steps = sql(&dir.0, "SELECT horizon_steps, json_array_length(iae_per_state) FROM open_loop LIMIT 1");
    assert_eq!(steps, ["299,24"], "the held-out session at 25 Hz, every state's IAE");
    let card = std::fs::read_dir(dir.0.join("out/models"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
        .join("seed-00.safetensors");
    let bytes = std::fs::read(card).unwrap();
    let text = String::from_utf8_lossy(&bytes);
    assert!(
        text.contains("\\\"u2_dot\\\"") && text.contains("\\\"rad/s\\\""),
        "the model card carries names and units"
    );
    assert!(text.contains("\"sizes\":\"36,32,24\""), "36 inputs (24 + 12), 24 outputs");
}

// Live control through the command line: `moldy emulate` (or a stand-in robot) behind the link, `moldy live` on
// the other side, each test on its own loopback ports and in its own scratch directory.

/// Two distinct free loopback UDP ports (bound together, then let go): moldy's and the robot's.
fn free_ports() -> (u16, u16) {
    let bind = || std::net::UdpSocket::bind("127.0.0.1:0").expect("a free port");
    let (a, b) = (bind(), bind());
    let port = |s: &std::net::UdpSocket| s.local_addr().expect("bound").port();
    (port(&a), port(&b))
}

/// A child process of a test (an emulator, a stand-in robot, a master), killed by its pid when the test ends,
/// however it ends.
struct Killed(std::process::Child);

impl Killed {
    /// Waits up to `limit` for it to end by itself: its exit code, or `None` while it still runs.
    fn wait_for(&mut self, limit: std::time::Duration) -> Option<i32> {
        let deadline = std::time::Instant::now() + limit;
        loop {
            if let Some(status) = self.0.try_wait().expect("wait") {
                return Some(status.code().unwrap_or(-1));
            }
            if std::time::Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `moldy args` started in `dir` with `envs`, in the background, its output to `dir/<log>`.
fn spawn_moldy(dir: &Path, log: &str, args: &[&str], envs: &[(&str, String)]) -> Killed {
    let file = std::fs::File::create(dir.join(log)).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_moldy"))
        .args(args)
        .current_dir(dir)
        .env_remove("LD_LIBRARY_PATH")
        .envs(envs.iter().map(|(k, v)| (k, v)))
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .spawn()
        .expect("moldy starts");
    Killed(child)
}

/// `moldy args` in `dir` with `envs`; killed, and the test failed, if it runs past `limit`.
fn moldy_within(dir: &Path, args: &[&str], envs: &[(&str, String)], limit: std::time::Duration) -> Run {
    use std::io::Read;
    use std::process::Stdio;
    let mut child = Killed(
        Command::new(env!("CARGO_BIN_EXE_moldy"))
            .args(args)
            .current_dir(dir)
            .env_remove("LD_LIBRARY_PATH")
            .envs(envs.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("moldy starts"),
    );
    fn drain(mut pipe: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            text
        })
    }
    let (stdout, stderr) = (drain(child.0.stdout.take().unwrap()), drain(child.0.stderr.take().unwrap()));
    let code = child.wait_for(limit);
    drop(child);
    let run = Run { code: code.unwrap_or(-1), stdout: stdout.join().unwrap(), stderr: stderr.join().unwrap() };
    assert!(code.is_some(), "moldy {args:?} ran past {limit:?}; killed:\n{}\n{}", run.stdout, run.stderr);
    run
}

/// `moldy live` (`live` args) in `dir` with `moldy emulate` (`emulate` args) started 0.3 s after it: the emulated
/// pendulum falls under the safe zero torque from the moment it starts, so live control waits for it rather than
/// the other way round, however slowly either binary starts. The live run, and the emulator.
fn live_against_emulator(
    dir: &Path,
    live: &[&str],
    emulate: &[&str],
    envs: &[(&str, String)],
    limit: std::time::Duration,
) -> (Run, Killed) {
    std::thread::scope(|scope| {
        let run = scope.spawn(|| moldy_within(dir, live, envs, limit));
        std::thread::sleep(seconds(0.3));
        let emulator = spawn_moldy(dir, "emulator.log", emulate, envs);
        (run.join().unwrap(), emulator)
    })
}

fn seconds(s: f64) -> std::time::Duration {
    std::time::Duration::from_secs_f64(s)
}

/// A UDP link: moldy listens on `listen`, the robot on `robot`.
fn udp_link(listen: u16, robot: u16) -> String {
    format!("{{kind: udp, listen: \"127.0.0.1:{listen}\", robot: \"127.0.0.1:{robot}\"}}")
}

/// The upright pendulum held at 0 by a fixed PID for 2 s at 50 Hz over `link`, with short holds; `live_extra` adds
/// lines under `live:` (indented two spaces).
fn live_spec(link: &str, live_extra: &str) -> String {
    format!(
        "name: livependulum\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\ncontrol:\n  \
         rate: 50\n  duration: 2\n  states: [theta]\n  reference: {{kind: steps, points: [[0.0]], hold: 2.0}}\n  \
         pid: {{tune: false, kp: 20, ki: 0, kd: 2}}\nlive:\n  link: {link}\n  connect_timeout: 5\n  \
         stale_periods: 10\n  hold_start: 0.2\n  hold_end: 0.2\n{live_extra}"
    )
}

/// An empty results database under `dir/out`, as a study leaves it: live trials are recorded into an existing one.
fn empty_results(dir: &Path) {
    moldy::store::Store::open(dir.join("out/moldy.sqlite")).expect("a new results database");
}

/// A check that cannot run here: a failure under CI, a loud skip elsewhere (stderr and `$MOLDY_SKIP_LOG`).
fn skipped(test: &str, reason: &str) {
    if std::env::var_os("CI").is_some() {
        panic!("{test}: {reason}; CI is set, so it must run");
    }
    moldy::kernels::isa::testing::skipped(test, reason);
}

/// The one MCAP file of live sessions under `dir/out/live`.
fn live_mcap(dir: &Path) -> PathBuf {
    let files = Scratch::files_under(&dir.join("out/live"));
    assert_eq!(files.len(), 1, "one session file: {files:?}");
    assert_eq!(files[0].extension().and_then(|e| e.to_str()), Some("mcap"), "{files:?}");
    files[0].clone()
}

/// A number in `line` after `before`, up to the next space or comma.
fn number_after(line: &str, before: &str) -> f64 {
    let rest = line.split(before).nth(1).unwrap_or_else(|| panic!("no `{before}` in `{line}`"));
    let text: String = rest.chars().take_while(|c| c.is_ascii_digit() || matches!(c, '.' | '-')).collect();
    text.parse().unwrap_or_else(|_| panic!("no number after `{before}` in `{line}`"))
}

/// The line of `text` that starts with `start`.
fn line_starting<'a>(text: &'a str, start: &str) -> &'a str {
    text.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no line starting `{start}` in:\n{text}"))
}

/// Reads a bare `.mcap` with rosbags' AnyReader, decoding every message: per topic, its count and its messages'
/// lengths of `data`.
const ROSBAGS_COUNT: &str = r#"
import sys
from pathlib import Path
from rosbags.highlevel import AnyReader

topics = {}
with AnyReader([Path(sys.argv[1])]) as reader:
    for c, t, raw in reader.messages():
        m = reader.deserialize(raw, c.msgtype)
        count, lengths = topics.setdefault(c.topic, [0, set()])
        topics[c.topic][0] += 1
        lengths.add(len(m.data))
for topic, (count, lengths) in sorted(topics.items()):
    print(topic, count, *sorted(lengths))
"#;

/// Per topic of an MCAP file, as the Python `rosbags` package reads it: its message count and the lengths of its
/// arrays; or why rosbags cannot be run here.
fn rosbags_counts(mcap: &Path) -> Result<Vec<String>, String> {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    let probe = Command::new(&python).args(["-c", "import rosbags.highlevel"]).output();
    match probe {
        Err(e) => return Err(format!("cannot run {}: {e}", python.display())),
        Ok(o) if !o.status.success() => {
            return Err(format!("{} has no rosbags: {}", python.display(), String::from_utf8_lossy(&o.stderr).trim()))
        }
        Ok(_) => {}
    }
    let out = Command::new(&python).args(["-c", ROSBAGS_COUNT]).arg(mcap).output().expect("python runs");
    assert!(out.status.success(), "rosbags cannot read {}: {}", mcap.display(), String::from_utf8_lossy(&out.stderr));
    Ok(String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect())
}

#[test]
fn live_pid_over_udp_controls_the_emulated_pendulum_and_records_the_session() {
    const TEST: &str = "cli::live_pid_over_udp_controls_the_emulated_pendulum_and_records_the_session";
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), ""));
    empty_results(&dir.0);
    let start = std::time::Instant::now();
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "12"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    assert!(start.elapsed() < seconds(12.0), "2.4 s of holds and control took {:?}", start.elapsed());
    // The report: periods and misses, the IAE of a pendulum held near upright from 0.1 rad, the latency.
    let head = line_starting(&run.stdout, "pid over udp 127.0.0.1:");
    assert!(head.contains(&format!("127.0.0.1:{listen} ⇄ 127.0.0.1:{robot}: 100 periods at 50 Hz")), "{head}");
    let misses = number_after(head, "50 Hz, ");
    assert!(misses <= 5.0, "a PID solves in microseconds, yet {misses} of 100 deadlines were missed: {head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    // Σ|θ| over the 100 periods: about 1.2 as θ settles from 0.1 rad (more on a loaded machine); a fallen pendulum
    // scores hundreds.
    assert!(iae.is_finite() && iae > 0.1 && iae < 10.0, "IAE {iae}:\n{}", run.stdout);
    let latency = line_starting(&run.stdout, "latency state → command: p50 ");
    let p99 = number_after(latency, "p99 ");
    assert!(p99 < 40.0, "the PID's command within two 20 ms periods of its state: {latency}");
    assert!(!run.stdout.contains("STOPPED"), "{}", run.stdout);
    // Recorded: one live PID trial and nothing else; the session file under out/live.
    let iae_rows = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae_rows.code, 0, "{}", iae_rows.stderr);
    let rows: Vec<&str> = iae_rows.stdout.lines().skip(1).collect();
    assert_eq!(rows.len(), 1, "{}", iae_rows.stdout);
    let cells: Vec<&str> = rows[0].split(',').collect();
    assert_eq!(&cells[..5], ["live pid", "", "", "1", "0"], "method, level, models, n, fail: {}", rows[0]);
    let table = moldy_in(&dir.0, &["query", "iae", "--results", "out"]);
    assert_eq!(table.code, 0, "{}", table.stderr);
    assert!(table.stdout.contains("live pid"), "{}", table.stdout);
    for line in table.stdout.lines() {
        assert!(line.chars().count() <= 80, "wider than 80 columns: {line}");
    }
    assert_eq!(db(&dir.0, "SELECT kind, state FROM jobs"), ["live,done"]);
    assert_eq!(db(&dir.0, "SELECT controller, state, steps FROM control_trials"), ["pid,ok,100"]);
    assert_eq!(db(&dir.0, "SELECT name, row_count FROM trajectories ORDER BY name"), ["live,101", "tracking,101"]);
    let mcap = live_mcap(&dir.0);
    let recorded = line_starting(&run.stdout, "recorded: out/live/");
    assert!(recorded.ends_with("(404 messages)"), "4 topics × 101 ticks: {recorded}");
    assert!(run.stdout.contains("recorded: job `live/pid/"), "{}", run.stdout);
    // moldy's own reader: each topic once per tick; the pendulum stayed up, the commands within the torque bounds.
    let topics: Vec<(String, u64)> = moldy_recordings::bag::topics(&mcap)
        .unwrap()
        .into_iter()
        .map(|t| {
            assert_eq!(t.type_name, "std_msgs/msg/Float64MultiArray", "{t:?}");
            (t.topic, t.messages)
        })
        .collect();
    let expected: Vec<(String, u64)> =
        ["/moldy/command", "/moldy/reference", "/moldy/state", "/moldy/timing"].map(|t| (t.to_string(), 101)).to_vec();
    assert_eq!(topics, expected);
    use moldy_recordings::bag::FieldRequest;
    let series = moldy_recordings::bag::read_fields(
        &mcap,
        &[FieldRequest::new("/moldy/state", "data[1]"), FieldRequest::new("/moldy/command", "data[0]")],
    )
    .unwrap();
    assert_eq!(series[0].v.len(), 101);
    // The emulated pendulum starts at 0.1 rad, and falls a little under the safe zero torque of the start's hold.
    assert!((0.1..0.3).contains(&series[0].v[0]), "{:?}", &series[0].v[..3]);
    assert!(series[0].v.iter().all(|theta| theta.abs() < 0.5), "upright throughout: {:?}", series[0].v);
    assert!(series[1].v.iter().all(|u| (-2.0..=2.0).contains(u)), "{:?}", series[1].v);
    assert!(series[1].v.iter().any(|u| *u != 0.0), "the PID acted: {:?}", series[1].v);
    // And a third party's reader, rosbags, sees the same.
    match rosbags_counts(&mcap) {
        Ok(counts) => assert_eq!(
            counts,
            ["/moldy/command 101 1", "/moldy/reference 101 1", "/moldy/state 101 2", "/moldy/timing 101 4"],
            "rosbags' reading of {}",
            mcap.display()
        ),
        Err(reason) => skipped(TEST, &reason),
    }
}

#[test]
fn live_stops_with_the_safe_command_when_the_emulator_goes_away_and_records_a_failed_trial() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    // Six seconds of control asked for, the robot gone after about two; the watchdog allows 3 periods (60 ms).
    let spec = live_spec(&udp_link(listen, robot), "")
        .replace("stale_periods: 10", "stale_periods: 3")
        .replace("duration: 2\n", "duration: 6\n");
    dir.write("spec.yaml", &spec);
    empty_results(&dir.0);
    // moldy live waits for the robot first, so that the emulator's 2.5 s all fall in its session.
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "2.5"];
    let (run, mut emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 1, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    assert_eq!(emulator.wait_for(seconds(5.0)), Some(0), "{log}");
    let stopped = line_starting(&run.stdout, "STOPPED at period ");
    assert!(
        stopped.contains("stale state: none fresh for") && stopped.contains("the safe command was sent"),
        "{stopped}"
    );
    let period = number_after(stopped, "STOPPED at period ");
    assert!((20.0..290.0).contains(&period), "stopped while the 300 periods ran, at {period}");
    // Recorded as a failed trial of the live job, the reason with it, and the session written up to the stop.
    let rows = db(
        &dir.0,
        "SELECT j.kind, j.state, c.controller, c.state, c.error FROM control_trials c JOIN jobs j ON j.key = c.job_key",
    );
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert!(rows[0].starts_with("live,done,pid,failed,") && rows[0].contains("stale state"), "{rows:?}");
    let iae = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae.code, 0, "{}", iae.stderr);
    let row = line_starting(&iae.stdout, "live pid,");
    assert!(row.starts_with("live pid,,,0,1,"), "no successful trial, one failed: {row}");
    let states = moldy_recordings::bag::topics(&live_mcap(&dir.0)).unwrap();
    assert!(
        states.iter().all(|t| t.messages as f64 == period + 1.0),
        "one message per tick up to the stop: {states:?}"
    );
}

/// The Python that runs the stand-in robot (only the standard library).
fn python() -> PathBuf {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    [PathBuf::from("/usr/bin/python3"), venv].into_iter().find(|p| p.is_file()).unwrap_or_else(|| "python3".into())
}

#[test]
fn the_watchdog_stops_a_silent_a_wild_and_a_malformed_robot_and_leaves_it_the_safe_command() {
    // The stand-in sends [θ̇, θ] = [0, 0.05] every 10 ms and misbehaves after 20 commands (the 10 of the hold, then
    // 10 periods of control). The safe command, 0.5 N·m, is one the PID never sends for θ = 0.05.
    let cases: &[(&str, &[&str])] = &[
        ("silence", &["stale state: none fresh for", "(the watchdog allows 3 periods)"]),
        ("bounds", &["state `theta` = 5 is out of its bounds [-3.14159", "(with the margin)"]),
        ("length", &["link: state datagram from 127.0.0.1:", "carries 1 values, the spec declares 2"]),
    ];
    for (fault, expected) in cases {
        let dir = Scratch::new();
        let (listen, robot) = free_ports();
        let spec = live_spec(&udp_link(listen, robot), "  safe_command: [0.5]\n")
            .replace("stale_periods: 10", "stale_periods: 3")
            .replace("duration: 2\n", "duration: 4\n");
        dir.write("spec.yaml", &spec);
        empty_results(&dir.0);
        let commands = dir.0.join("commands.csv");
        let mut stand_in = Killed(
            Command::new(python())
                .arg(fixture("udp_robot.py"))
                .args(["--bind", &robot.to_string(), "--controller", &listen.to_string(), "--state", "0", "0.05"])
                .args(["--fault", fault, "--commands"])
                .arg(&commands)
                .args(["--linger", "0.8", "--limit", "20"])
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("the stand-in starts"),
        );
        let run = moldy_within(&dir.0, &["live", "spec.yaml", "--pid", "--results", "out"], &[], seconds(30.0));
        assert_eq!(run.code, 1, "{fault}: {}\n{}", run.stdout, run.stderr);
        let stopped = line_starting(&run.stdout, "STOPPED at period ");
        for e in *expected {
            assert!(stopped.contains(e), "{fault}: expected {e:?} in {stopped}");
        }
        assert!(stopped.ends_with("; the safe command was sent"), "{fault}: {stopped}");
        // Stopped at once: the fault came 10 periods into control (of 200).
        let period = number_after(stopped, "STOPPED at period ");
        assert!((8.0..=40.0).contains(&period), "{fault}: {stopped}");
        let code = stand_in.wait_for(seconds(10.0));
        let stderr = stand_in.0.stderr.take().map(|mut e| {
            let mut s = String::new();
            std::io::Read::read_to_string(&mut e, &mut s).unwrap();
            s
        });
        assert_eq!(code, Some(0), "{fault}: the stand-in: {stderr:?}");
        let received: Vec<Vec<f64>> = std::fs::read_to_string(&commands)
            .unwrap()
            .lines()
            .map(|l| l.split(',').map(|v| v.parse().expect("a command value")).collect())
            .collect();
        assert!(received.iter().all(|c| c.len() == 1), "{fault}: {received:?}");
        let values: Vec<f64> = received.iter().map(|c| c[0]).collect();
        // The hold's safe commands, the PID's (−kp θ = −1 N·m), and after the stop the safe command to the end.
        assert_eq!(values[..10], [0.5; 10], "{fault}: the start's hold: {values:?}");
        assert!(values.iter().any(|&u| (u + 1.0).abs() < 0.1), "{fault}: the PID acted: {values:?}");
        let last_pid = values.iter().rposition(|&u| u != 0.5).unwrap();
        assert!(values[last_pid + 1..].len() >= 10, "{fault}: the end's hold: {values:?}");
        assert_eq!(values.last(), Some(&0.5), "{fault}: the robot's last command is the safe one: {values:?}");
        let error = db(&dir.0, "SELECT state, error FROM control_trials");
        assert!(error.len() == 1 && error[0].starts_with("failed,") && error[0].contains(expected[0]), "{error:?}");
    }
}

#[test]
fn live_with_no_robot_is_bad_input_within_the_connect_timeout_and_records_nothing() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write(
        "spec.yaml",
        &live_spec(&udp_link(listen, robot), "").replace("connect_timeout: 5", "connect_timeout: 1"),
    );
    empty_results(&dir.0);
    let before = dir.files();
    // Timed from the link's opening (moldy logs it), so that a slow start of the binary does not count.
    let mut live = spawn_moldy(&dir.0, "live.log", &["live", "spec.yaml", "--pid", "--results", "out"], &[]);
    let log = || std::fs::read_to_string(dir.0.join("live.log")).unwrap();
    let deadline = std::time::Instant::now() + seconds(20.0);
    while !log().contains("live: the PID on pendulum over udp") && live.0.try_wait().unwrap().is_none() {
        assert!(std::time::Instant::now() < deadline, "moldy live did not start: {}", log());
        std::thread::sleep(seconds(0.02));
    }
    let opened = std::time::Instant::now();
    assert_eq!(live.wait_for(seconds(20.0)), Some(2), "{}", log());
    let took = opened.elapsed();
    assert!(took < seconds(1.0 + 3.0), "the connect timeout is 1 s, moldy took {took:?}");
    let text = log();
    let link = format!("no state from the robot over udp 127.0.0.1:{listen} ⇄ 127.0.0.1:{robot} within 1 s");
    assert!(text.contains(&link), "{text}");
    assert!(text.contains("is the robot, or `moldy emulate`, running?"), "{text}");
    assert!(!dir.0.join("out/live").exists(), "no session file");
    assert_eq!(db(&dir.0, "SELECT count(*) FROM jobs"), ["0"]);
    assert_eq!(db(&dir.0, "SELECT count(*) FROM runs"), ["0"]);
    // Nothing written beside SQLite's own -wal and -shm files of a read.
    let side = |p: &PathBuf| p.to_string_lossy().ends_with("-wal") || p.to_string_lossy().ends_with("-shm");
    let log_file = dir.0.join("live.log");
    let after: Vec<PathBuf> = dir.files().into_iter().filter(|p| !side(p) && *p != log_file).collect();
    assert_eq!(after, before, "nothing written");
    // What to drive must be said; an unknown schedule file is refused before the link opens.
    let run = moldy_within(&dir.0, &["live", "spec.yaml", "--results", "out"], &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("say what to drive: --configuration LEVEL/SOURCE"), "{}", run.stderr);
    let run =
        moldy_within(&dir.0, &["live", "spec.yaml", "--schedule", "nope.csv", "--out", "s.mcap"], &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("nope.csv"), "{}", run.stderr);
    assert!(!dir.0.join("s.mcap").exists() && !dir.0.join("out/live").exists());
}

#[test]
fn live_nempc_runs_a_studied_configuration_beside_its_simulated_trials() {
    let dir = Scratch::new();
    let small = ["study.levels=[mse]", "study.sources=[uniform]", "train.seeds=1", "data.samples=2000"];
    let mut args = tiny_study(&[]);
    for set in small.iter().chain(&["control.duration=0.4", "figures=[]"]) {
        args.extend(["--set", set]);
    }
    let study = moldy_in(&dir.0, &args);
    assert_eq!(study.code, 0, "{}\n{}", study.stdout, study.stderr);
    let simulated = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(simulated.code, 0, "{}", simulated.stderr);
    // The configuration as `moldy query iae` names it: level/source.
    let row = line_starting(&simulated.stdout, "nempc/uniform,");
    let configuration = format!("{}/uniform", row.split(',').nth(1).unwrap());
    assert_eq!(configuration, "loss=mse/uniform");
    // The same experiment, live: a small NEMPC (64 × 10 steps) that meets 50 Hz, over its own ports.
    let (listen, robot) = free_ports();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let live_section = format!(
        "live={{link: {}, hold_start: 0.2, hold_end: 0.2, stale_periods: 10, connect_timeout: 5}}",
        udp_link(listen, robot)
    );
    let mut sets = vec!["--set".to_string(), live_section];
    for set in ["control.duration=2", "control.nempc.population=64", "control.nempc.parents=32"] {
        sets.extend(["--set".to_string(), set.to_string()]);
    }
    for set in ["control.nempc.strangers=8", "control.nempc.horizon=10"] {
        sets.extend(["--set".to_string(), set.to_string()]);
    }
    let with = |head: &[&str]| -> Vec<String> { head.iter().map(|s| s.to_string()).chain(sets.clone()).collect() };
    let emulate = with(&["emulate", spec, "--duration", "15"]);
    let emulate: Vec<&str> = emulate.iter().map(String::as_str).collect();
    let live = with(&["live", spec, "--configuration", &configuration, "--results", "out", "--device", "cpu"]);
    let live: Vec<&str> = live.iter().map(String::as_str).collect();
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(40.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    let head = line_starting(&run.stdout, "nempc-learned over udp 127.0.0.1:");
    assert!(head.contains("100 periods at 50 Hz"), "{head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    assert!(iae.is_finite(), "{}", run.stdout);
    assert!(run.stdout.contains("recorded: job `live/nempc-learned/"), "{}", run.stdout);
    // The live trial is a row of its own, with its model; the simulated rows are all still there.
    let both = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(both.code, 0, "{}", both.stderr);
    let live_row = line_starting(&both.stdout, "live nempc/uniform,");
    assert!(live_row.starts_with("live nempc/uniform,loss=mse,1,1,0,"), "{live_row}");
    for line in simulated.stdout.lines() {
        assert!(both.stdout.lines().any(|l| l == line), "`{line}` is gone from:\n{}", both.stdout);
    }
    assert_eq!(both.stdout.lines().count(), simulated.stdout.lines().count() + 1, "{}", both.stdout);
    assert_eq!(
        sql(
            &dir.0,
            "SELECT c.state, m.level FROM control_trials c JOIN jobs j ON j.key = c.job_key \
             JOIN models m ON m.id = c.model_id WHERE j.kind = 'live'"
        ),
        ["ok,loss=mse"]
    );
    // A configuration the study does not have: bad input, and no session is started or written.
    let files = Scratch::files_under(&dir.0.join("out/live"));
    let mut nope = live.clone();
    let at = nope.iter().position(|a| *a == configuration.as_str()).unwrap();
    nope[at] = "nope/uniform";
    let run = moldy_within(&dir.0, &nope, &[], seconds(20.0));
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(
        run.stderr.contains("experiment `quickstart` has no usable model of configuration `nope/uniform`"),
        "{}",
        run.stderr
    );
    assert_eq!(Scratch::files_under(&dir.0.join("out/live")), files);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM jobs WHERE kind = 'live'"), ["1"]);
}

/// Whether the ROS 1 master on `port` answers an XML-RPC `getPid`.
fn master_answers(port: u16) -> bool {
    use std::io::{Read, Write};
    let body = "<?xml version=\"1.0\"?><methodCall><methodName>getPid</methodName><params>\
                <param><value><string>/probe</string></value></param></params></methodCall>";
    let ask = || -> std::io::Result<String> {
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
        let mut s = std::net::TcpStream::connect_timeout(&addr, seconds(0.2))?;
        s.set_read_timeout(Some(seconds(0.5)))?;
        write!(s, "POST / HTTP/1.0\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n\r\n{body}", body.len())?;
        let mut answer = String::new();
        s.read_to_string(&mut answer)?;
        Ok(answer)
    };
    ask().is_ok_and(|a| a.contains("<int>1</int>"))
}

#[test]
fn live_pid_over_ros1_controls_the_emulated_pendulum_through_a_real_master() {
    const TEST: &str = "cli::live_pid_over_ros1_controls_the_emulated_pendulum_through_a_real_master";
    let on_path =
        std::env::var_os("PATH").is_some_and(|p| std::env::split_paths(&p).any(|d| d.join("rosmaster").is_file()));
    if !on_path {
        return skipped(TEST, "no `rosmaster` on PATH (install ROS 1's ros-core)");
    }
    let dir = Scratch::new();
    let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
    let master = format!("http://127.0.0.1:{port}");
    let home = dir.0.join("ros").to_string_lossy().into_owned();
    // Loopback only, the master the spec names, and ROS's logs in the scratch directory.
    let env: Vec<(&str, String)> = vec![
        ("ROS_MASTER_URI", master.clone()),
        ("ROS_IP", "127.0.0.1".into()),
        ("ROS_HOSTNAME", "127.0.0.1".into()),
        ("ROS_HOME", home.clone()),
        ("ROS_LOG_DIR", home),
    ];
    let _master = Killed(
        Command::new("rosmaster")
            .args(["--core", "-p", &port.to_string()])
            .envs(env.iter().map(|(k, v)| (k, v)))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .expect("rosmaster starts"),
    );
    let deadline = std::time::Instant::now() + seconds(15.0);
    while !master_answers(port) {
        assert!(std::time::Instant::now() < deadline, "rosmaster on port {port} does not answer within 15 s");
        std::thread::sleep(seconds(0.05));
    }
    let link = format!(
        "{{kind: ros1, master: \"{master}\", node: /moldy_cli, state: {{topic: /pendulum/state}}, command: {{topic: \
         /pendulum/command}}}}"
    );
    dir.write("spec.yaml", &live_spec(&link, "").replace("connect_timeout: 5", "connect_timeout: 8"));
    empty_results(&dir.0);
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "20"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &env, seconds(40.0));
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    let head = line_starting(&run.stdout, "pid over ros1 ");
    assert!(head.contains("100 periods at 50 Hz"), "{head}");
    let iae = number_after(line_starting(&run.stdout, "IAE "), "IAE ");
    assert!(iae.is_finite() && iae > 0.1 && iae < 10.0, "upright throughout: IAE {iae}\n{}", run.stdout);
    assert_eq!(
        db(&dir.0, "SELECT j.kind, c.controller, c.state FROM control_trials c JOIN jobs j ON j.key = c.job_key"),
        ["live,pid,ok"]
    );
    let settings = db(&dir.0, "SELECT json_extract(settings, '$.link') FROM control_trials");
    assert!(settings[0].starts_with("ros1 "), "{settings:?}");
    let iae_rows = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert!(line_starting(&iae_rows.stdout, "live pid,").starts_with("live pid,,,1,0,"), "{}", iae_rows.stdout);
    let topics = moldy_recordings::bag::topics(&live_mcap(&dir.0)).unwrap();
    assert!(topics.iter().all(|t| t.messages == 101), "{topics:?}");
}

#[test]
fn sigterm_stops_live_control_like_the_watchdog() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), "").replace("duration: 2\n", "duration: 20\n"));
    empty_results(&dir.0);
    // As `live_against_emulator` does it: the robot after moldy.
    let mut live = spawn_moldy(&dir.0, "live.log", &["live", "spec.yaml", "--pid", "--results", "out"], &[]);
    std::thread::sleep(seconds(0.3));
    let _emulator = spawn_moldy(&dir.0, "emulator.log", &["emulate", "spec.yaml", "--duration", "30"], &[]);
    let log = || std::fs::read_to_string(dir.0.join("live.log")).unwrap();
    let deadline = std::time::Instant::now() + seconds(15.0);
    while !log().contains("live: the PID on pendulum over udp") {
        assert!(std::time::Instant::now() < deadline, "moldy live did not start: {}", log());
        std::thread::sleep(seconds(0.05));
    }
    // Past the start's hold, well before the 20 s of control end.
    std::thread::sleep(seconds(1.5));
    send_signal(live.0.id(), "TERM");
    assert_eq!(live.wait_for(seconds(10.0)), Some(1), "{}", log());
    let text = log();
    let stopped = line_starting(&text, "STOPPED at period ");
    assert!(stopped.contains(": interrupted (Ctrl-C or SIGTERM); the safe command was sent"), "{stopped}");
    let rows = db(&dir.0, "SELECT state, error FROM control_trials");
    let period = number_after(stopped, "STOPPED at period ");
    let error = format!("failed,step {period}: interrupted (Ctrl-C or SIGTERM)");
    assert_eq!(rows, [error]);
    live_mcap(&dir.0);
}

#[test]
fn a_live_schedule_session_is_written_to_out_only() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    dir.write("spec.yaml", &live_spec(&udp_link(listen, robot), ""));
    // Half a second of a small torque at the control period; no results database anywhere.
    let rows: String =
        (0..25).map(|k| format!("{:.2},{}\n", k as f64 * 0.02, if k < 10 { 0.2 } else { -0.2 })).collect();
    dir.write("cmds.csv", &format!("time,torque\n{rows}"));
    let live = ["live", "spec.yaml", "--schedule", "cmds.csv", "--out", "bags/collect.mcap"];
    let emulate = ["emulate", "spec.yaml", "--duration", "10"];
    let (run, _emulator) = live_against_emulator(&dir.0, &live, &emulate, &[], seconds(30.0));
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("schedule over udp") && run.stdout.contains("25 periods at 50 Hz"), "{}", run.stdout);
    assert!(!run.stdout.contains("recorded: job"), "{}", run.stdout);
    let names: Vec<String> =
        dir.files().iter().map(|p| p.strip_prefix(&dir.0).unwrap().display().to_string()).collect();
    assert_eq!(names, ["bags/collect.mcap", "cmds.csv", "emulator.log", "spec.yaml"]);
    use moldy_recordings::bag::FieldRequest;
    let command = moldy_recordings::bag::read_fields(
        &dir.0.join("bags/collect.mcap"),
        &[FieldRequest::new("/moldy/command", "data[0]")],
    )
    .unwrap();
    // One command per period, the schedule's, its last row held at the final tick.
    assert_eq!(command[0].v.len(), 26);
    assert_eq!(command[0].v[..10], [0.2; 10]);
    assert_eq!(command[0].v[10..], [-0.2; 16]);
}

/// SIGKILL's number, as `ExitStatusExt::signal` reports it.
const SIGKILL: i32 = 9;

/// Sends signal `name` (`INT`, `TERM`, `KILL`) to process `pid` with the system's `kill`.
fn send_signal(pid: u32, name: &str) {
    let status = Command::new("kill").args(["-s", name, &pid.to_string()]).status().expect("kill runs");
    assert!(status.success(), "kill -s {name} {pid}: {status}");
}

/// A one-node Slurm cluster of a test (`scripts/slurm-cluster.sh`: slurmctld and slurmd on localhost, on ports of
/// its own), stopped when dropped. `None`, said loudly (a failure under CI), where none can start.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn start(test: &str) -> Option<Self> {
        let uid = Command::new("id").arg("-u").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string());
        if uid.ok().as_deref() != Some("0") {
            skipped(test, "a one-node Slurm cluster runs its daemons as root, and this is not root");
            return None;
        }
        if !Path::new("/usr/sbin/slurmctld").exists() || !Path::new("/usr/bin/sbatch").exists() {
            skipped(test, "Slurm is missing (Debian: apt-get install slurm-wlm munge; .ci/run installs it)");
            return None;
        }
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "moldy-slurm-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::SeqCst)
        ));
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-cluster.sh");
        let out = Command::new("bash").arg(script).arg("start").arg(&dir).output().expect("bash runs");
        assert!(
            out.status.success(),
            "the test cluster did not start:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        Some(Cluster { dir })
    }

    /// The environment that points Slurm's commands (moldy's included) at this cluster.
    fn env(&self) -> Vec<(&'static str, String)> {
        vec![("SLURM_CONF", self.dir.join("slurm.conf").display().to_string())]
    }

    fn command(&self, program: &str, args: &[&str]) -> String {
        let out = Command::new(program).args(args).envs(self.env()).output().expect("a Slurm command runs");
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr)
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/scripts/slurm-cluster.sh");
        let _ = Command::new("bash").arg(script).arg("stop").arg(&self.dir).output();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Everything a study computed, to full precision: the fingerprint of a resumed run, the training and tuning curves,
/// the per-state IAEs and the stored open-loop rollouts. What a Slurm run and a local run must share.
fn computed_rows(dir: &Path) -> Vec<String> {
    let queries = [
        "SELECT level, hparam_source, seed, state, epochs, best_epoch, best_validation_loss, checkpoint_sha256, hparams FROM models ORDER BY level, hparam_source, seed",
        "SELECT m.level, m.hparam_source, m.seed, e.epoch, e.train_loss, e.validation_loss, e.lr FROM training_epochs e JOIN models m ON m.id = e.model_id ORDER BY 1, 2, 3, 4",
        "SELECT level, number, params, state, epochs, pruned_at, objective FROM tuning_trials ORDER BY level, number",
        "SELECT t.level, t.number, e.epoch, e.train_loss, e.validation_loss FROM tuning_epochs e JOIN tuning_trials t ON t.id = e.trial_id ORDER BY 1, 2, 3",
        "SELECT c.level, c.source, t.number FROM tuning_choices c JOIN tuning_trials t ON t.id = c.trial_id ORDER BY 1, 2",
        "SELECT m.level, m.hparam_source, m.seed, o.horizon_steps, o.iae_per_state, o.total_iae FROM open_loop o JOIN models m ON m.id = o.model_id ORDER BY 1, 2, 3",
        "SELECT c.controller, m.level, m.hparam_source, m.seed, c.steps, c.state, c.iae_per_state, c.total_iae FROM control_trials c LEFT JOIN models m ON m.id = c.model_id ORDER BY 1, 2, 3, 4",
        "SELECT key, kind, state FROM jobs ORDER BY key",
        "SELECT job_key, name, row_count, column_names, hex(data) FROM trajectories WHERE name LIKE 'open_loop%' ORDER BY 1, 2",
    ];
    queries.iter().flat_map(|q| db(dir, q).into_iter().map(move |row| format!("{q}: {row}"))).collect()
}

fn assert_same_rows(expected: &[String], got: &[String], what: &str) {
    for (a, b) in expected.iter().zip(got) {
        assert_eq!(a, b, "{what}: the results differ");
    }
    assert_eq!(expected.len(), got.len(), "{what}: the row counts differ");
}

/// The tuning jobs of a Slurm run whose worker waits on the coordinator: a report written, its decision not.
fn waiting_tune_jobs(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir.join("out/slurm")) else { return Vec::new() };
    let mut waiting: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("tune-")))
        .filter(|p| !p.join("result.cbor").exists())
        .filter(|p| {
            let reports = std::fs::read_dir(p.join("reports")).map_or(0, |r| r.count());
            let decisions = std::fs::read_dir(p.join("decisions")).map_or(0, |r| r.count());
            reports > 0 && reports > decisions
        })
        .collect();
    waiting.sort();
    waiting
}

/// The quickstart on a one-node cluster gives the local run's rows, bit for bit. Then a longer-tuned quickstart's
/// coordinator is killed while two tuning workers wait on it; one of them is cancelled in Slurm. The restarted
/// coordinator re-attaches to the other by its recorded job id, records the cancelled one with Slurm's state and
/// submits it again, and ends with the local run's rows; `moldy status` shows the queue on the way.
#[test]
fn the_quickstart_on_slurm_gives_the_local_results_and_a_killed_coordinator_reattaches() {
    let test = "the_quickstart_on_slurm_gives_the_local_results_and_a_killed_coordinator_reattaches";
    let Some(cluster) = Cluster::start(test) else { return };
    let env = cluster.env();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let minutes = seconds(240.0);

    let quick = ["run", spec, "--device", "cpu", "--results", "out"];
    let local = Scratch::new();
    let run = moldy_within(&local.0, &quick, &[], minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let on_slurm = Scratch::new();
    let args: Vec<&str> = quick.iter().copied().chain(["--executor", "slurm"]).collect();
    let run = moldy_within(&on_slurm.0, &args, &env, minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains("slurm: probe job"), "{}", run.stderr);
    let kinds = db(
        &on_slurm.0,
        "SELECT kind, count(*), min(ingested), max(attempt) FROM slurm_jobs GROUP BY kind ORDER BY kind",
    );
    assert_eq!(kinds, ["control,4,1,1", "train,4,1,1", "tune,10,1,1", "validate,4,1,1"], "{}", run.stderr);
    let expected = computed_rows(&local.0);
    assert!(expected.len() > 200, "the quickstart records too little to compare: {}", expected.len());
    assert_same_rows(&expected, &computed_rows(&on_slurm.0), "the quickstart on Slurm");

    // Twenty epochs a trial: each tuning worker asks the coordinator twenty times, long enough to be caught waiting.
    let longer: Vec<&str> = quick.iter().copied().chain(["--set", "tune.max_epochs=20"]).collect();
    let local = Scratch::new();
    let run = moldy_within(&local.0, &longer, &[], minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let dir = Scratch::new();
    let args: Vec<&str> = longer.iter().copied().chain(["--executor", "slurm"]).collect();
    let mut first = spawn_moldy(&dir.0, "first.log", &args, &env);
    let deadline = std::time::Instant::now() + seconds(180.0);
    while waiting_tune_jobs(&dir.0).len() < 2 {
        let log = std::fs::read_to_string(dir.0.join("first.log")).unwrap_or_default();
        assert!(first.wait_for(seconds(0.0)).is_none(), "the run ended before two tuning jobs were in flight:\n{log}");
        assert!(std::time::Instant::now() < deadline, "no two tuning jobs in flight within 180 s:\n{log}");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    first.0.kill().expect("SIGKILL");
    let _ = first.0.wait();
    // Killed in the middle: its workers go on waiting for decisions no one gives.
    std::thread::sleep(seconds(1.0));
    let waiting = waiting_tune_jobs(&dir.0);
    assert!(waiting.len() >= 2, "{waiting:?}");
    let job_of = |path: &Path| {
        let rows = db(&dir.0, &format!("SELECT slurm_id FROM slurm_jobs WHERE dir = '{}'", path.display()));
        assert_eq!(rows.len(), 1, "{path:?}: {rows:?}");
        rows[0].clone()
    };
    let (cancelled, kept) = (job_of(&waiting[0]), job_of(&waiting[1]));
    let out = cluster.command("scancel", &[&cancelled]);
    assert!(out.trim().is_empty(), "scancel: {out}");
    let mut status = String::new();
    for _ in 0..100 {
        let run = moldy_within(&dir.0, &["status", "--results", "out"], &env, seconds(60.0));
        assert_eq!(run.code, 0, "{}", run.stderr);
        status = run.stdout;
        let row = |id: &str| status.lines().find(|l| l.split_whitespace().nth(1) == Some(id)).map(str::to_string);
        if row(&cancelled).is_some_and(|l| l.contains("CANCELLED")) && row(&kept).is_some_and(|l| l.contains("RUNNING"))
        {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(status.contains(" CANCELLED") && status.contains(" RUNNING"), "moldy status:\n{status}");

    let run = moldy_within(&dir.0, &args, &env, minutes);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stderr.contains(&format!("re-attached to job {kept}")), "{}", run.stderr);
    let rows = |id: &str| {
        db(
            &dir.0,
            &format!(
                "SELECT attempt, state, ingested, run_id FROM slurm_jobs WHERE work_key = \
             (SELECT work_key FROM slurm_jobs WHERE slurm_id = '{id}') ORDER BY attempt"
            ),
        )
    };
    // Submitted by the first run, taken in by the second: one submission.
    assert_eq!(rows(&kept), ["1,COMPLETED,1,1"], "{}", run.stderr);
    let again = rows(&cancelled);
    assert_eq!(again.len(), 2, "{again:?}");
    assert_eq!(again[0], "1,CANCELLED,0,1");
    assert_eq!(again[1], "2,COMPLETED,1,2");
    assert!(run.stderr.contains(&format!("Slurm job {cancelled} ended CANCELLED")), "{}", run.stderr);
    // Every other piece of work ran once, and all of it was taken in.
    let pieces = db(&dir.0, "SELECT count(DISTINCT work_key), count(*), sum(ingested) FROM slurm_jobs");
    let n: Vec<i64> = pieces[0].split(',').map(|x| x.parse().unwrap()).collect();
    assert_eq!((n[1], n[2]), (n[0] + 1, n[0]), "{pieces:?}");
    assert_same_rows(&computed_rows(&local.0), &computed_rows(&dir.0), "the killed and resumed run on Slurm");
    let status = moldy_within(&dir.0, &["status", "--results", "out"], &env, seconds(60.0)).stdout;
    assert!(status.contains(&format!("earlier attempts that left no result: {cancelled} CANCELLED")), "{status}");
}

/// What the slurm executor cannot work with is refused before any job is submitted, with exit code 2 and nothing
/// written: Slurm's commands missing, no controller answering, a partition Slurm does not know (its own message),
/// and a results directory the workers cannot see (a probe job finds it out).
#[test]
fn the_slurm_executor_refuses_what_cannot_work_before_anything_is_written() {
    let test = "the_slurm_executor_refuses_what_cannot_work_before_anything_is_written";
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let args = ["run", spec, "--device", "cpu", "--results", "out", "--executor", "slurm"];
    let refused = |envs: &[(&str, String)], extra: &[&str], message: &str| {
        let dir = Scratch::new();
        let all: Vec<&str> = args.iter().chain(extra).copied().collect();
        let run = moldy_within(&dir.0, &all, envs, seconds(120.0));
        assert_eq!(run.code, 2, "{extra:?}: {}", run.stderr);
        assert!(run.stderr.contains(message), "{extra:?}: expected `{message}` in:\n{}", run.stderr);
        assert!(dir.files().is_empty(), "{extra:?} wrote {:?}", dir.files());
    };
    refused(&[("PATH", "/nonexistent".into())], &[], "`sbatch` is not on PATH");
    // A worker started on something that is no job directory says so, and writes nothing there.
    let stray = Scratch::new();
    let run = moldy_in(&stray.0, &["worker", "."]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("no job.cbor (not a moldy job directory)"), "{}", run.stderr);
    assert!(stray.files().is_empty(), "{:?}", stray.files());

    let Some(cluster) = Cluster::start(test) else { return };
    // The cluster's own configuration, with the controller's port one that nobody listens on.
    let free = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let conf = std::fs::read_to_string(cluster.dir.join("slurm.conf")).unwrap();
    let dead: String = conf
        .lines()
        .map(|l| if l.starts_with("SlurmctldPort=") { format!("SlurmctldPort={free}") } else { l.to_string() })
        .collect::<Vec<_>>()
        .join("\n");
    let down = Scratch::new();
    let dead_conf = down.write("slurm.conf", &dead);
    refused(&[("SLURM_CONF", dead_conf.display().to_string())], &[], "no Slurm controller answers");
    let env = cluster.env();
    refused(&env, &["--set", "resources.executor.partition=nosuch"], "invalid partition specified: nosuch");

    // A results directory on a filesystem only the coordinator has: a tmpfs in a mount namespace of its own.
    let probe = Command::new("unshare").args(["--mount", "--propagation", "private", "true"]).output();
    if !probe.is_ok_and(|o| o.status.success()) {
        // Not a CI failure: a container may deny mount namespaces, and nothing else makes a directory invisible
        // to a job on a one-node cluster.
        moldy::kernels::isa::testing::skipped(
            test,
            "unshare --mount is not permitted here: the probe job went untested",
        );
        return;
    }
    let dir = Scratch::new();
    let private = dir.0.join("private");
    std::fs::create_dir_all(&private).unwrap();
    let script = format!(
        "mount -t tmpfs none {p} && cd {p} && {moldy} {args}; echo \"rc=$?\"; find {p} -mindepth 1",
        p = private.display(),
        moldy = env!("CARGO_BIN_EXE_moldy"),
        args = args.iter().map(|a| format!("'{a}'")).collect::<Vec<_>>().join(" ")
    );
    let out = Command::new("unshare")
        .args(["--mount", "--propagation", "private", "sh", "-c", &script])
        .envs(env)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr);
    let rc = text.lines().find(|l| l.starts_with("rc=")).unwrap_or_default();
    assert_eq!(rc, "rc=2", "{text}");
    assert!(text.contains("the workers cannot see the results directory"), "{text}");
    // `find` printed nothing: the probe's directory and the results directory it needed are gone.
    let stdout = String::from_utf8_lossy(&out.stdout);
    let after_rc: Vec<&str> = stdout.lines().skip_while(|l| !l.starts_with("rc=")).skip(1).collect();
    assert!(after_rc.is_empty(), "left behind: {after_rc:?}\n{text}");
}
