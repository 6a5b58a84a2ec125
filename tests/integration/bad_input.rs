//! Bad input of every kind (spec, flag, data file, bag, checkpoint, database, robot message) refused as the README
//! promises: exit 2, a message naming file and line:col or topic and field, and the directory byte for byte as it
//! was. Table tests, one table per kind of input.

use crate::common::*;

/// A results directory holding a current, empty moldy database with one recorded run of experiment `demo`.
fn results_with_a_run(dir: &Scratch) {
    let mut store = moldy::store::Store::open(dir.0.join("results/moldy.sqlite")).unwrap();
    store
        .begin_run(&moldy::store::NewRun {
            experiment: "demo".into(),
            description: None,
            spec: String::new(),
            spec_hash: "h".into(),
            git_revision: None,
            moldy_version: "0.1.0".into(),
            libtorch_version: None,
            device: "cpu".into(),
            host: "h".into(),
            cpu: None,
            kernels: None,
        })
        .unwrap();
}

/// Results paths, databases and queries: (arguments, what the message must say). Each is refused with exit 2 and
/// leaves the directory (a results directory with a database, a spec, a command file) byte for byte as it was.
#[test]
fn bad_results_paths_databases_and_queries_exit_2_and_change_nothing() {
    let cases: &[(&[&str], &str)] = &[
        (&["query", "sql", "SELECT 1 FORM jobs"], "syntax error (at character 15 of the query)"),
        (&["query", "sql", "SELECT * FROM no_such_table"], "no such table: no_such_table"),
        (&["query", "sql", "SELECT nope FROM jobs"], "no such column: nope"),
        (&["query", "sql", "ATTACH 'other.sqlite' AS o"], "attaches or detaches a database"),
        (&["query", "runs", "--db", "results"], "open database results: it is a directory"),
        (&["query", "runs", "--db", "empty.sqlite"], "empty.sqlite: it holds no moldy results"),
        (&["status", "--db", "empty.sqlite"], "empty.sqlite: it holds no moldy results"),
        (&["run", "spec.yaml", "--db", "results"], "it is a directory, not a database file"),
        (&["run", "spec.yaml", "--results", "/proc/moldy-results"], "/proc/moldy-results: cannot create it"),
        (&["figures", "--out", "spec.yaml"], "create the figures directory spec.yaml"),
        (&["simulate", "spec.yaml", "--commands", "commands.csv", "--out", "results"], "write results: "),
    ];
    for (args, expected) in cases {
        let dir = Scratch::new();
        results_with_a_run(&dir);
        dir.write("spec.yaml", GOOD);
        dir.write("empty.sqlite", "");
        dir.write("commands.csv", "torque\n0.5\n0.5\n");
        let before = dir.snapshot();
        let run = moldy_in(&dir.0, args);
        assert_eq!(run.code, 2, "{args:?}: expected exit 2; stderr:\n{}", run.stderr);
        assert!(run.stderr.contains(expected), "{args:?}: the message should say {expected:?}:\n{}", run.stderr);
        assert!(!run.stderr.contains("panicked"), "{args:?}: {}", run.stderr);
        assert!(dir.snapshot() == before, "{args:?}: the directory changed: {:?}", dir.files());
    }
}

/// Read-only commands on a results directory no run holds leave it as they found it: no `-wal` or `-shm` file, not
/// a byte changed.
#[test]
fn read_only_commands_leave_the_results_directory_as_they_found_it() {
    let dir = Scratch::new();
    results_with_a_run(&dir);
    dir.write("spec.yaml", GOOD);
    let before = dir.snapshot();
    for args in [
        &["query", "runs"][..],
        &["query", "sql", "SELECT count(*) FROM runs"],
        &["status"],
        &["run", "spec.yaml", "--dry-run"],
    ] {
        let run = moldy_in(&dir.0, args);
        assert_eq!(run.code, 0, "{args:?}: {}", run.stderr);
        assert!(dir.snapshot() == before, "{args:?} changed the directory: {:?}", dir.files());
    }
}

/// The spec file itself: what is not a readable spec is refused at once, saying why, with the line:col when the
/// text has one.
#[test]
fn spec_files_that_are_not_specs() {
    let none = |_: &Scratch| {};
    let deep_block: String = (0..30_000).map(|i| format!("{}-\n", " ".repeat(i % 200))).collect();
    let table: Vec<(Vec<u8>, &str)> = vec![
        // 30 000 nested sequences overflowed the stack; they are refused where the limit is passed.
        (
            "- ".repeat(30_000).into_bytes(),
            "spec.yaml:1:129: malformed YAML: lists and mappings nested more than 64 deep",
        ),
        (deep_block.into_bytes(), "spec.yaml:65:65: malformed YAML: lists and mappings nested more than 64 deep"),
        // 100 KB of `[` took 28 s.
        (
            "[".repeat(100_000).into_bytes(),
            "spec.yaml:1:256: malformed YAML: lists and mappings nested more than 64 deep",
        ),
        (format!("name: x\ndata: {}", "{a: ".repeat(50_000)).into_bytes(), "spec.yaml:2:"),
        (
            b"name: x\nplant: {kind: pendulum}\ndata: \xff\xfe\n".to_vec(),
            "spec.yaml:3:7: the spec is not UTF-8 text: byte 38 (0xff)",
        ),
        (vec![b'#'; 5 << 20], "more than the 4 MiB a spec may be"),
    ];
    for (spec, expected) in table {
        let started = std::time::Instant::now();
        let run = refused_in(&spec, &["validate", "spec.yaml"], 20, none);
        assert!(run.stderr.contains(expected), "expected {expected:?}, got:\n{}", run.stderr);
        // Linear parsing: each is refused in well under a second in a release build.
        assert!(started.elapsed().as_secs() < 10, "took {:?}", started.elapsed());
    }
    // A FIFO blocked the loader forever (opening it waits for a writer); a directory is no spec either.
    let fifo = |d: &Scratch| {
        let made = std::process::Command::new("mkfifo").arg(d.0.join("pipe.yaml")).status().unwrap();
        assert!(made.success());
    };
    let run = refused_in(b"", &["validate", "pipe.yaml"], 20, fifo);
    assert!(run.stderr.contains("pipe.yaml: it is a FIFO (named pipe), not a regular file"), "{}", run.stderr);
    let run = refused_in(b"", &["validate", "."], 20, none);
    assert!(run.stderr.contains("it is a directory, not a regular file"), "{}", run.stderr);
}

/// Errors located where the cause is written: a duplicate key at the duplicate, a value from `--set` or a flag
/// at that argument, an index into a list checked against the list.
#[test]
fn spec_errors_point_at_their_cause() {
    let grub_with = |s: &str| grub(s);
    #[rustfmt::skip]
    let table: Vec<(String, Vec<&str>, &str)> = vec![
        // Duplicates were reported at the enclosing mapping.
        (format!("{GOOD}name: again\n"), vec![], "spec.yaml:7:1: name: duplicate key (first written at line 1 column 1)"),
        ("name: x\nplant:\n  kind: pendulum\n  mass: 1\n  mass: 2\ndata: {source: simulate, samples: 100}\n".into(), vec![],
         "spec.yaml:5:3: plant.mass: duplicate key (first written at line 4 column 3)"),
        (grub_with("train: {epochs: 5, seeds: 2, epochs: 6}"), vec![], "spec.yaml:4:30: train.epochs: duplicate key (first written at line 4 column 9)"),
        // A problem that only the `--set` makes names it, even when the message is about another key.
        (grub_with("schedule: {hold_max: 1}"), vec!["--set", "schedule.hold_min=3"],
         "--set schedule.hold_min=3: schedule.hold_max: cannot be less than `hold_min` (1 < 3)"),
        (GOOD.into(), vec!["--set", "control.nempc.horizon=100000000000"], "--set control.nempc.horizon=100000000000: control.nempc."),
        // ... and a problem of the file stays the file's, whatever else is set.
        (grub_with("train: {epochs: 0}"), vec!["--set", "data.samples=200"], "spec.yaml:4:17: train.epochs: must be at least 1, got 0"),
        // An index into a list sets that item, or is out of range, with the list's length.
        (GOOD.into(), vec!["--set", "control.nempc.q.5=1"],
         "parse --set control.nempc.q.5=1: item 5 is out of range: `control.nempc.q` is not in the file and its default is an empty list"),
        (grub_with("control: {nempc: {q: [1.0, 2.0]}}"), vec!["--set", "control.nempc.q.5=1"],
         "parse --set control.nempc.q.5=1: item 5 is out of range: `control.nempc.q` has 2 items (numbered from 0)"),
        (grub_with("control: {nempc: {q: [1.0, 2.0]}}"), vec!["--set", "control.nempc.q.1=-1"], "--set control.nempc.q.1=-1: control.nempc.q"),
        // `control.baselines` defaults to [pid, analytical]: an index sets an item of that list.
        (GOOD.into(), vec!["--set", "control.baselines.1=nonsense"], "--set control.baselines.1=nonsense: control.baselines.1: unknown variant `nonsense`"),
        (GOOD.into(), vec!["--set", "control.baselines.2=pid"],
         "parse --set control.baselines.2=pid: item 2 is out of range: `control.baselines` has 2 items (numbered from 0)"),
    ];
    for (spec, extra, expected) in &table {
        let run = refused(spec, extra);
        assert!(run.stderr.contains(expected), "for {spec:?} {extra:?} expected {expected:?}, got:\n{}", run.stderr);
    }
}

/// A flag that duplicates a spec key is judged by that key's check and named in the message (`--duration -5` ran
/// the emulator forever).
#[test]
fn spec_flags_are_checked_as_their_keys() {
    let none = |_: &Scratch| {};
    let table: Vec<(&[&str], &str)> = vec![
        (
            &["emulate", "spec.yaml", "--duration=-5"],
            "--duration -5: emulator.duration: must be zero or positive, got -5",
        ),
        (&["emulate", "spec.yaml", "--duration", "nan"], "--duration NaN: emulator.duration: "),
        (
            &["simulate", "spec.yaml", "--commands", "c.csv", "--out", "t.csv", "--dt=-0.1"],
            "--dt -0.1: data.dt: must be a positive number",
        ),
        (
            &["simulate", "spec.yaml", "--commands", "c.csv", "--out", "t.csv", "--substeps", "0"],
            "--substeps 0: data.substeps: must be at least 1, got 0",
        ),
        (&["simulate", "spec.yaml", "--commands", "c.csv", "--out", "t.csv", "--x0", "0,nan"], "--x0: value 2 is NaN"),
    ];
    for (args, expected) in table {
        let run = refused_in(GOOD.as_bytes(), args, 20, none);
        assert!(run.stderr.contains(expected), "for {args:?} expected {expected:?}, got:\n{}", run.stderr);
    }
}

/// One check per value, wherever the value comes from: a study level or a tune-space value is judged by the check
/// of the key it sets (its range, its memory, its meaning), every float must be finite, integers cannot wrap,
/// sbatch options moldy sets cannot be passed in any spelling, a too-big key is named as such, a name must make a
/// file name, and every file a run reads is checked at validation.
/// Inputs the spec fuzz test found (`tests/data/spec-fuzz/`, each described in its README), refused at a place
/// inside the file.
#[test]
fn spec_inputs_the_fuzzer_found() {
    let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/spec-fuzz/empty-value-at-end.yaml");
    let run = refused(&std::fs::read_to_string(fixture).unwrap(), &[]);
    // `seed:` ends line 3, the last, without a newline: its empty value is at column 6 of that line.
    assert!(run.stderr.contains("spec.yaml:3:6: seed: invalid type: unit value"), "{}", run.stderr);
}

#[test]
fn spec_values_are_checked_wherever_they_come_from() {
    let long_name =
        format!("name: {}\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\n", "n".repeat(300));
    let tune = |space: &str| format!("{GOOD}tune:\n  trials: 2\n  max_epochs: 2\n  space:\n    {space}\n");
    let slurm =
        |arg: &str| format!("{GOOD}resources:\n  executor: {{kind: slurm, extra_args: [--qos=short, {arg}]}}\n");
    let reference = |path: &str| format!("{GOOD}control:\n  reference: {{kind: file, path: {path}}}\n");
    let nan_csv = Scratch::new();
    let nan_ref = nan_csv.write("ref.csv", "time,theta\n0.0,0.0\n1.0,NaN\n");
    let two_signals = ("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]");
    #[rustfmt::skip]
    let table: Vec<(String, Vec<&str>, &str)> = vec![
        // Study levels were only type-checked.
        (GOOD.into(), vec!["--set", "study={factor: hidden_nodes, levels: [16, 10000000], sources: [uniform]}"],
         "study.levels.1: `hidden_nodes: 10000000`: needs about"),
        (GOOD.into(), vec!["--set", "study={factor: seeds, levels: [100000], sources: [uniform]}"],
         "study.levels.0: `seeds: 100000`: at most"),
        // A batch of 0 passed validation, then spun forever in the training loop.
        (GOOD.into(), vec!["--set", "study={factor: batch_size, levels: [0], sources: [uniform]}"],
         "--set study={factor: batch_size, levels: [0], sources: [uniform]}: study.levels.0: `batch_size: 0`: must be at least 1, got 0"),
        (GOOD.into(), vec!["--set", "study={factor: loss, levels: [mse, l3], sources: [uniform]}"],
         "study.levels.1: `loss: l3`: unknown variant `l3`"),
        // Tune spaces: an unknown option, and values past the key's range.
        (tune("hidden_nodez: {kind: choice, values: [16]}"), vec![],
         "spec.yaml:11:19: tune.space.hidden_nodez: `hidden_nodez` is not a train option (allowed: extra_hidden_layers, hidden_nodes,"),
        (tune("dropout: {kind: uniform, low: 0.0, high: 3.0}"), vec![],
         "spec.yaml:11:46: tune.space.dropout.high: `dropout: 3.0`: must be in [0, 1), got 3"),
        (tune("batch_size: {kind: int, low: 0, high: 64}"), vec![],
         "spec.yaml:11:34: tune.space.batch_size.low: `batch_size: 0`: must be at least 1, got 0"),
        (tune("hidden_nodes: {kind: choice, values: [16, 10000000]}"), vec![],
         "tune.space.hidden_nodes.values.1: `hidden_nodes: 10000000`: needs about"),
        // NaN passed where a comparison was the only check.
        (GOOD.into(), vec!["--set", "validate.hold_max=.nan"], "--set validate.hold_max=.nan: validate.hold_max: must be a finite number, got NaN"),
        (format!("{GOOD}schedule: {{hold_max: .nan}}\n"), vec![], "spec.yaml:7:22: schedule.hold_max: must be a finite number, got NaN"),
        (GOOD.replace("samples: 100", "samples: 100\n  generator: {kind: sine, frequency_max: .nan}"), vec![],
         "spec.yaml:7:42: data.generator.frequency_max: must be a finite number, got NaN"),
        (GOOD.into(), vec!["--set", "control.pid.kp=.inf"], "control.pid.kp: must be a finite number, got inf"),
        // A huge order wrapped around `order + 2`.
        (robot(two_signals.0, two_signals.1, "  smoothing: {window: 5, order: 18446744073709551615}\n"), vec![],
         "data.smoothing.order: 18446744073709551615 is too large"),
        // Slurm options moldy sets, in each spelling sbatch takes.
        (slurm("-o"), vec![], "spec.yaml:8:53: resources.executor.extra_args.1: `-o` (`--output`) is set by moldy for every job"),
        (slurm("--out=x.log"), vec![], "resources.executor.extra_args.1: `--out` (`--output`) is set by moldy"),
        (slurm("-J"), vec![], "resources.executor.extra_args.1: `-J` (`--job-name`) is set by moldy"),
        (slurm("-t5"), vec![], "resources.executor.extra_args.1: `-t5` (`--time`) is set from `resources.executor.time`"),
        // The memory check blamed a huge horizon on the population.
        (GOOD.into(), vec!["--set", "control.nempc.horizon=100000000000"],
         "--set control.nempc.horizon=100000000000: control.nempc.horizon: needs about"),
        // A 300-byte name failed at the figures stage.
        (long_name, vec![], "spec.yaml:1:7: name: 300 bytes long; a file name takes at most 255"),
        // Files a run reads were found missing only at their stage, after others had written results.
        (reference("missing.csv"), vec![], "spec.yaml:8:33: control.reference.path: missing.csv: No such file"),
        (reference(&nan_ref.display().to_string()), vec![], "ref.csv: row 3, column `theta`: NaN is not finite"),
        (reference("."), vec![], "control.reference.path: . is not a regular file"),
        (format!("{GOOD}train: {{start_from: {{checkpoint: gone.safetensors}}}}\n"), vec![],
         "train.start_from.checkpoint: gone.safetensors: No such file"),
        (robot(two_signals.0, two_signals.1, ""), vec![], "data.files.0: a.csv: No such file"),
        (robot(two_signals.0, two_signals.1, "").replace("[a.csv]", "['*.csv']"), vec![], "spec.yaml:5:10: data.files: `*.csv` matches no file"),
    ];
    // Every row is tried, and every miss reported together.
    let missed: Vec<String> = table
        .iter()
        .filter_map(|(spec, extra, expected)| {
            let run = refused(spec, extra);
            let ok = run.stderr.contains(expected) && !run.stderr.contains("panicked");
            (!ok).then(|| format!("for {spec:?} {extra:?} expected {expected:?}, got:\n{}", run.stderr))
        })
        .collect();
    assert!(missed.is_empty(), "{}", missed.join("\n"));
}

/// `moldy run` refuses a reference it cannot read before it writes anything: no results directory, no dataset.
#[test]
fn a_run_with_a_missing_reference_writes_nothing() {
    let dir = Scratch::new();
    dir.write("spec.yaml", &format!("{GOOD}control:\n  reference: {{kind: file, path: missing.csv}}\n"));
    let run = moldy_in(&dir.0, &["run", "spec.yaml", "--results", "out"]);
    assert_eq!(run.code, 2, "{}", run.stderr);
    assert!(run.stderr.contains("control.reference.path: missing.csv: No such file"), "{}", run.stderr);
    assert!(!dir.0.join("out").exists(), "the run wrote {:?}", dir.files());
}

/// A checkpoint of the pendulum (widths `[nx + nu, 8, nx]`, or `first` inputs wide) as `moldy control` loads it,
/// its card edited by `edit` and its bytes by `bytes`.
fn pendulum_checkpoint(
    path: &std::path::Path,
    first: Option<usize>,
    edit: &dyn Fn(&mut serde_json::Value),
    bytes: &dyn Fn(&mut Vec<u8>),
) {
    use moldy::data::{Normalizer, Normalizers};
    use moldy::model::{ModelCard, Network, CHECKPOINT_FORMAT};
    use moldy::spec::{Activation, Init, Normalization, Target};
    let robot = moldy::plant::Robot::of(&moldy::plant::Pendulum::default());
    let (nx, nu) = (robot.state_dim(), robot.input_dim());
    let sizes = [first.unwrap_or(nx + nu), 8, nx];
    let unit = |n: usize| Normalizer { method: Normalization::Max, offset: vec![0.0; n], scale: vec![1.0; n] };
    let card = ModelCard {
        format: CHECKPOINT_FORMAT.into(),
        sizes: sizes.to_vec(),
        activation: Activation::Tanh,
        dropout: 0.0,
        target: Target::DeltaX,
        dt: 0.01,
        plant: robot.name.clone(),
        state_names: robot.state_names(),
        input_names: robot.input_names(),
        normalizers: Normalizers { inputs: unit(nx + nu), targets: unit(nx) },
        x_min: robot.bounds.x_min.clone(),
        x_max: robot.bounds.x_max.clone(),
        u_min: robot.bounds.u_min.clone(),
        u_max: robot.bounds.u_max.clone(),
        seed: 1,
        best_epoch: None,
        best_val_loss: 0.1,
        dataset_key: "k".into(),
        spec_hash: "h".into(),
        moldy_version: "test".into(),
        state_units: vec![],
        input_units: vec![],
        wraps: vec![],
    };
    let net = Network::new(&sizes, Activation::Tanh, 0.0, Init::XavierUniform, &[1], tch::Device::Cpu);
    moldy::model::save_checkpoint(path, &net, 0, &card).unwrap();
    let file = std::fs::read(path).unwrap();
    let n = u64::from_le_bytes(file[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&file[8..8 + n]).unwrap();
    let mut card: serde_json::Value = serde_json::from_str(header["__metadata__"]["moldy"].as_str().unwrap()).unwrap();
    edit(&mut card);
    header["__metadata__"]["moldy"] = card.to_string().into();
    let head = serde_json::to_vec(&header).unwrap();
    let mut out = (head.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&head);
    out.extend_from_slice(&file[8 + n..]);
    bytes(&mut out);
    std::fs::write(path, out).unwrap();
}

/// `moldy control SPEC --model CKPT` with a checkpoint whose model card disagrees with itself, its tensors or the
/// plant: exit 2, the file and the key or tensor at fault named, nothing written, before any trial runs.
#[test]
fn inconsistent_model_cards_are_refused_naming_the_file_and_key() {
    type Edit = &'static dyn Fn(&mut serde_json::Value);
    type Bytes = &'static dyn Fn(&mut Vec<u8>);
    let none: Edit = &|_| {};
    let same: Bytes = &|_| {};
    let cases: &[(&str, Option<usize>, Edit, Bytes, &str)] = &[
        (
            "no sizes",
            None,
            &|c| c["sizes"] = serde_json::json!([]),
            same,
            "model card key `sizes` has 0 entries, at least 2 expected",
        ),
        (
            "a normalizer one entry short",
            None,
            &|c| drop(c["normalizers"]["inputs"]["scale"].as_array_mut().unwrap().pop()),
            same,
            "model card key `normalizers.inputs.scale` has 2 entries, 3 expected (the card's 2 states and 1 inputs)",
        ),
        (
            "empty input bounds",
            None,
            &|c| {
                c["u_min"] = serde_json::json!([]);
                c["u_max"] = serde_json::json!([]);
            },
            same,
            "model card key `u_min` has 0 entries, 1 expected (the card's 1 inputs)",
        ),
        (
            "bounds the wrong way round",
            None,
            &|c| c["u_min"][0] = 100.0.into(),
            same,
            "model card key `u_min[0]` is 100, expected below `u_max[0]`",
        ),
        (
            "a first layer one column wider than the names",
            Some(4),
            none,
            same,
            "model card key `sizes[0]` is 4, expected 3 (the card's 2 states and 1 inputs)",
        ),
        (
            "an unknown activation",
            None,
            &|c| c["activation"] = "relux".into(),
            same,
            "model card key `activation`: unknown variant `relux`",
        ),
        (
            "a dropout of 1",
            None,
            &|c| c["dropout"] = 1.0.into(),
            same,
            "model card key `dropout` is 1, expected a probability in [0, 1)",
        ),
        (
            "a card of another plant",
            None,
            &|c| c["state_names"] = serde_json::json!(["a", "b"]),
            same,
            "model card key `state_names` names 2 signals [\"a\", \"b\"], the plant `pendulum` has 2",
        ),
        (
            "a NaN weight",
            None,
            none,
            &|b| {
                let end = b.len();
                b[end - 4..].copy_from_slice(&f32::NAN.to_le_bytes());
            },
            "tensor `2.bias` is NaN at [1], expected finite values",
        ),
        ("a truncated file", None, none, &|b| b.truncate(b.len() - 8), "tensor `2.bias` is at bytes"),
    ];
    for (what, first, edit, bytes, expected) in cases {
        let dir = Scratch::new();
        dir.write("spec.yaml", GOOD);
        let ckpt = dir.0.join("model.safetensors");
        pendulum_checkpoint(&ckpt, *first, edit, bytes);
        let before = dir.snapshot();
        let run = moldy_in(&dir.0, &["control", "spec.yaml", "--model", "model.safetensors", "--device", "cpu"]);
        assert_eq!(run.code, 2, "{what}: expected exit 2; stderr:\n{}", run.stderr);
        assert!(run.stderr.contains("load checkpoint model.safetensors: "), "{what}: names the file:\n{}", run.stderr);
        assert!(run.stderr.contains(expected), "{what}: the message should say {expected:?}:\n{}", run.stderr);
        assert!(!run.stderr.contains("panicked"), "{what}: {}", run.stderr);
        assert!(dir.snapshot() == before, "{what}: the directory changed: {:?}", dir.files());
    }
    // The same checkpoint unedited gets past the checks (the table's refusals are the edits').
    let dir = Scratch::new();
    dir.write("spec.yaml", GOOD);
    pendulum_checkpoint(&dir.0.join("model.safetensors"), None, none, same);
    let args =
        ["control", "spec.yaml", "--model", "model.safetensors", "--device", "cpu", "--set", "control.duration=0.2"];
    let run = moldy_in(&dir.0, &args);
    assert!(
        run.code != 2 && !run.stderr.contains("load checkpoint"),
        "a consistent checkpoint is refused:\n{}",
        run.stderr
    );
}

/// A robot for `moldy live` to refuse before it connects, on its own loopback socket: it streams the pendulum's
/// state [θ̇, θ] = [0, 0.05] to moldy's port every 10 ms, so that a moldy that did connect would command it, and
/// counts every datagram it receives until stopped (or 60 s).
struct WatchingRobot {
    received: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl WatchingRobot {
    fn start(socket: std::net::UdpSocket, moldy: u16) -> Self {
        use std::sync::atomic::Ordering;
        let received = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (count, done) = (received.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut buf = [0u8; 1024];
            let start = std::time::Instant::now();
            // Bounded: 6000 rounds of 10 ms.
            for seq in 0u64..6000 {
                if done.load(Ordering::SeqCst) {
                    return;
                }
                // The datagram table of the README: magic, version 1, kind 1 (state), 2 values, seq, stamp, values.
                let mut state = b"MLDY\x01\x01\x02\x00".to_vec();
                state.extend(seq.to_le_bytes());
                for v in [0.0f64, 0.0, 0.05] {
                    state.extend(v.to_le_bytes());
                }
                // Refused while nobody listens on moldy's port: the robot streams regardless.
                let _ = socket.send_to(&state, ("127.0.0.1", moldy));
                // Whatever comes until the next state is due (a refusal of the last one returns at once).
                let next = start + std::time::Duration::from_millis(10 * (seq + 1));
                while let Some(left) = next.checked_duration_since(std::time::Instant::now()) {
                    socket.set_read_timeout(Some(left.max(std::time::Duration::from_micros(100)))).unwrap();
                    if socket.recv(&mut buf).is_ok() {
                        count.fetch_add(1, Ordering::SeqCst);
                    }
                }
            }
        });
        Self { received, stop, thread: Some(thread) }
    }

    /// Stops the robot; the datagrams it received.
    fn stop(mut self) -> usize {
        use std::sync::atomic::Ordering;
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().unwrap().join().unwrap();
        self.received.load(Ordering::SeqCst)
    }
}

/// `moldy live` refuses what it cannot record to or read before it opens the link: (case, arguments, what to put
/// in the directory first, what the message must say). Each exits 2 within 30 s, leaves the directory as it was,
/// and a robot streaming states at moldy's port receives nothing.
#[test]
fn live_refuses_bad_records_paths_and_files_before_it_sends_the_robot_anything() {
    let file = |name: &'static str| move |d: &Scratch| drop(d.write(name, "not a directory\n"));
    let folder = |name: &'static str| move |d: &Scratch| std::fs::create_dir_all(d.0.join(name)).unwrap();
    let schedule = |d: &Scratch| drop(d.write("schedule.csv", "time,torque\n0,0.5\n0.02,0.5\n0.04,0\n"));
    type Prepare = Box<dyn Fn(&Scratch)>;
    let cases: Vec<(&str, &[&str], Prepare, &str)> = vec![
        (
            "results is a file",
            &["--pid", "--results", "out"],
            Box::new(file("out")),
            "out: it is not a directory; the session's MCAP file goes there",
        ),
        (
            "results/live is a file",
            &["--pid", "--results", "out"],
            Box::new(file("out/live")),
            "out/live: it is not a directory",
        ),
        (
            "results under a file",
            &["--pid", "--results", "out/run1"],
            Box::new(file("out")),
            "out: it is not a directory",
        ),
        (
            "results under /proc",
            &["--pid", "--results", "/proc/moldy-results"],
            Box::new(|_: &Scratch| {}),
            "/proc: cannot write there",
        ),
        (
            "a missing model",
            &["--model", "missing.safetensors", "--results", "out"],
            Box::new(|_: &Scratch| {}),
            "--model missing.safetensors: No such file or directory",
        ),
        (
            "a model that is a directory",
            &["--model", "models", "--results", "out"],
            Box::new(folder("models")),
            "--model models: it is not a regular file",
        ),
        (
            "--out is a directory",
            &["--schedule", "schedule.csv", "--out", "rec"],
            Box::new(move |d: &Scratch| {
                schedule(d);
                folder("rec")(d)
            }),
            "--out rec: it is a directory",
        ),
        (
            "--out under a file",
            &["--schedule", "schedule.csv", "--out", "blocker/s.mcap"],
            Box::new(move |d: &Scratch| {
                schedule(d);
                file("blocker")(d)
            }),
            "blocker: it is not a directory; the session's MCAP file (--out) goes there",
        ),
    ];
    for (case, args, prepare, expected) in cases {
        let dir = Scratch::new();
        let robot_socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let robot = robot_socket.local_addr().unwrap().port();
        let listen = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        dir.write(
            "spec.yaml",
            &format!(
                "name: livebad\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\ncontrol:\n  \
                 rate: 50\n  duration: 1\n  states: [theta]\n  reference: {{kind: steps, points: [[0.0]], hold: 1.0}}\n  \
                 pid: {{tune: false, kp: 20, ki: 0, kd: 2}}\nlive:\n  link: {{kind: udp, listen: \"127.0.0.1:{listen}\", \
                 robot: \"127.0.0.1:{robot}\"}}\n  connect_timeout: 2\n  hold_start: 0.2\n  hold_end: 0.2\n"
            ),
        );
        prepare(&dir);
        let before = dir.snapshot();
        let watching = WatchingRobot::start(robot_socket, listen);
        let mut argv = vec!["live", "spec.yaml"];
        argv.extend_from_slice(args);
        let run = moldy_in(&dir.0, &argv);
        let received = watching.stop();
        assert_eq!(run.code, 2, "{case}: expected exit 2; stderr:\n{}", run.stderr);
        assert!(run.stderr.contains(expected), "{case}: the message should say {expected:?}:\n{}", run.stderr);
        assert!(!run.stderr.contains("panicked"), "{case}: {}", run.stderr);
        assert_eq!(received, 0, "{case}: the robot received {received} datagrams");
        assert!(dir.snapshot() == before, "{case}: the directory changed: {:?}", dir.files());
    }
    assert!(!std::path::Path::new("/proc/moldy-results").exists());
}
