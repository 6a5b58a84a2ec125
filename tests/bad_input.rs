//! Bad input of every kind (spec, flag, data file, bag, checkpoint, database, robot message) refused as the README
//! promises: exit 2, a message naming file and line:col or topic and field, and the directory byte for byte as it
//! was. Table tests, one table per kind of input.

mod common;
use common::*;

/// One check per value, wherever the value comes from: a study level or a tune-space value is judged by the check
/// of the key it sets (its range, its memory, its meaning), every float must be finite, integers cannot wrap,
/// sbatch options moldy sets cannot be passed in any spelling, a too-big key is named as such, a name must make a
/// file name, and every file a run reads is checked at validation.
#[test]
fn spec_values_are_checked_wherever_they_come_from() {
    let long_name = format!("name: {}\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: 100}}\n", "n".repeat(300));
    let tune = |space: &str| format!("{GOOD}tune:\n  trials: 2\n  max_epochs: 2\n  space:\n    {space}\n");
    let slurm = |arg: &str| format!("{GOOD}resources:\n  executor: {{kind: slurm, extra_args: [--qos=short, {arg}]}}\n");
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
