//! The one integration-test binary: drives the real `moldy` executable (spec text in, exit code and output out).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicUsize, Ordering};

/// A scratch directory for one test, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new() -> Self {
        static N: AtomicUsize = AtomicUsize::new(0);
        let dir =
            std::env::temp_dir().join(format!("moldy-cli-{}-{}", std::process::id(), N.fetch_add(1, Ordering::SeqCst)));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.0.join(name);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(&p, text).unwrap();
        p
    }

    /// Every file under the scratch directory, to check that a rejected input wrote nothing.
    fn files(&self) -> Vec<PathBuf> {
        Self::files_under(&self.0)
    }

    fn files_under(dir: &Path) -> Vec<PathBuf> {
        fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    walk(&p, out)
                } else {
                    out.push(p)
                }
            }
        }
        let mut v = Vec::new();
        if dir.exists() {
            walk(dir, &mut v);
        }
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn moldy_in(dir: &Path, args: &[&str]) -> Run {
    let out: Output = Command::new(env!("CARGO_BIN_EXE_moldy"))
        .args(args)
        .current_dir(dir)
        .env_remove("LD_LIBRARY_PATH")
        .output()
        .expect("moldy runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn moldy(args: &[&str]) -> Run {
    moldy_in(Path::new(env!("CARGO_MANIFEST_DIR")), args)
}

/// A valid grub spec with one more top-level section.
fn grub(section: &str) -> String {
    format!("name: x\nplant: {{kind: grub}}\ndata: {{source: simulate, samples: 100}}\n{section}\n")
}

/// A declared robot with `states` and `inputs` (YAML lists) read from a CSV, and `extra` lines under `data`.
fn robot(states: &str, inputs: &str, extra: &str) -> String {
    format!(
        "name: x\nplant: {{kind: robot, name: r, states: {states}, inputs: {inputs}}}\ndata:\n  source: recordings\n  files: [a.csv]\n  period: 0.1\n{extra}"
    )
}

const GOOD: &str = "name: demo\nplant:\n  kind: pendulum\ndata:\n  source: simulate\n  samples: 100\n";

/// Validates `spec` with extra args; returns the run after checking it was refused with exit 2 and wrote nothing.
fn refused(spec: &str, extra: &[&str]) -> Run {
    let dir = Scratch::new();
    dir.write("spec.yaml", spec);
    let before = dir.files();
    let mut args = vec!["validate", "spec.yaml"];
    args.extend_from_slice(extra);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 2, "expected exit 2 for {spec:?}; stderr:\n{}", run.stderr);
    assert_eq!(dir.files(), before, "a rejected spec must not write files");
    run
}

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
    let (code, stdout, stderr) = capped("portable");
    assert_eq!(code, Some(0), "{stderr}");
    assert!(stdout.contains("kernels use    none (CPU has: "), "{stdout}");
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
        assert_eq!(moldy::hash::sha256_hex(&bytes), sha.trim_matches('"'));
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
    assert!(wrong.stderr.contains("with models of 2 states and 1 inputs"), "{}", wrong.stderr);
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
    let mut rng = moldy::rng::Rng::new(99);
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
            // SAFETY: a plain syscall on our own child's pid.
            assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGINT) }, 0);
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
            // SAFETY: a plain syscall on our own child's pid; it has not been waited for, so the pid is still its.
            assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGKILL) }, 0);
            break;
        }
    }
    let status = child.wait().unwrap();
    match (status.signal(), status.code()) {
        (Some(libc::SIGKILL), _) => Some(true),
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
    let mut rng = moldy::rng::Rng::new(5);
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
