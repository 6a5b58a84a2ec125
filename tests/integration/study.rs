//! A study end to end on tiny settings: every stage runs and a rerun redoes nothing, a failed stage is reported
//! and the rest kept, `--force` redoes a stage and what follows, changed control settings, trials of one
//! architecture trained together, fine-tuning, a robot of many signals, and which path trained each model.

use std::path::Path;

use crate::common::*;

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

/// Which path trained each model and tuning trial is recorded and shown by `moldy query models` in every format;
/// the run's summary warns when libtorch trained any on the CPU (here forced by `MOLDY_TRAIN_KERNEL=libtorch`), and
/// is quiet when moldy's kernel trained them all.
#[test]
fn query_models_says_which_path_trained_each_model_and_the_summary_warns_of_libtorch_on_the_cpu() {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let small = [
        "study.levels=[mse]",
        "study.sources=[tuned]",
        "tune.trials=2",
        "tune.max_epochs=2",
        "tune.space={learning_rate: {kind: loguniform, low: 1.0e-3, high: 1.0e-2}}",
        "train.seeds=2",
        "train.epochs=2",
        "data.samples=600",
        "control.duration=0.4",
        "figures=[]",
    ];
    let mut args = vec!["run", spec, "--device", "cpu", "--results", "out"];
    args.extend(small.iter().flat_map(|s| ["--set", s]));
    // One hidden layer of 32 on the pendulum (3 inputs, 2 outputs): the shallow kernel's, on the widest path this
    // process may use (the child inherits its `MOLDY_ISA`).
    let kernel = format!("{} kernel", moldy::kernels::SimdPath::best().name());
    for forced in [false, true] {
        let dir = Scratch::new();
        let mut command = moldy_command(&dir.0, &args);
        if forced {
            command.env("MOLDY_TRAIN_KERNEL", "libtorch");
        } else {
            command.env_remove("MOLDY_TRAIN_KERNEL");
        }
        let out = command.output().expect("moldy runs");
        let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert_eq!(out.status.code(), Some(0), "{stdout}\n{stderr}");
        let expected = if forced { "libtorch" } else { kernel.as_str() };

        let csv = moldy_in(&dir.0, &["query", "--results", "out", "--format", "csv", "models"]);
        assert_eq!(csv.code, 0, "{}", csv.stderr);
        let lines: Vec<&str> = csv.stdout.lines().collect();
        assert!(lines[0].ends_with(",trained on"), "{}", csv.stdout);
        assert_eq!(lines.len(), 3, "a header and two models:\n{}", csv.stdout);
        for line in &lines[1..] {
            assert!(line.ends_with(&format!(",{expected}")), "{line}");
        }
        let json = moldy_in(&dir.0, &["query", "--results", "out", "--format", "json", "models"]);
        assert_eq!(json.stdout.matches(&format!("\"trained on\": \"{expected}\"")).count(), 2, "{}", json.stdout);
        let table = moldy_in(&dir.0, &["query", "--results", "out", "models"]);
        // The aligned table wraps text columns to fit 80 columns: each word is there, if not on one line.
        let words = ["trained", "on"].into_iter().chain(expected.split(' '));
        assert!(words.into_iter().all(|w| table.stdout.contains(w)), "{}", table.stdout);
        assert_eq!(db(&dir.0, "SELECT DISTINCT training_path FROM tuning_trials"), [expected]);

        let warnings: Vec<&str> = stdout.lines().filter(|l| l.starts_with("warning")).collect();
        if forced {
            assert_eq!(
                warnings,
                ["warning: 2 models and 2 tuning trials trained on libtorch on the CPU (3 → 32 → 2): \
                  MOLDY_TRAIN_KERNEL=libtorch turned moldy's kernels off"],
                "{stdout}"
            );
        } else {
            assert!(warnings.is_empty(), "{stdout}");
        }
    }
}

/// A controller study on tiny settings: one training, three planners on its models, each also on the true plant.
const PLANNERS: &str = "name: planners
seed: 3
plant: {kind: pendulum}
data: {source: simulate, generator: {kind: random}, samples: 3000, dt: 0.02}
study: {factor: controller, levels: [nempc, mppi, cem], sources: [uniform]}
train: {hidden_nodes: 32, epochs: 6, batch_size: 256, seeds: 2, learning_rate: 3.0e-3}
validate: {steps: 50}
control:
  rate: 50.0
  duration: 2.0
  states: [theta]
  reference: {kind: steps, points: [[0.0], [0.2]], hold: 1.0}
  nempc: {population: 60, parents: 30, strangers: 10, horizon: 15, q: [1.0], r: [0.0]}
  mppi: {samples: 60, horizon: 15, knots: 5, temperature: 0.005}
  cem: {population: 40, elites: 6, iterations: 2, keep_elites: 2, horizon: 15, knots: 5}
  pid: {tune: false}
figures: [iae_by_metric, solve_time, tracking]
";

#[test]
fn a_controller_study_trains_once_and_compares_the_planners_on_the_same_models() {
    let dir = Scratch::new();
    dir.write("planners.yaml", PLANNERS);
    let args = ["run", "planners.yaml", "--device", "cpu", "--results", "out"];
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    // One configuration of two seeds, controlled by each planner.
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models"), ["2"]);
    assert_eq!(
        sql(&dir.0, "SELECT controller, count(*) FROM control_trials GROUP BY 1 ORDER BY 1"),
        ["analytical,1", "analytical_cem,1", "analytical_mppi,1", "cem,2", "mppi,2", "nempc,2", "pid,1"]
    );
    assert_eq!(sql(&dir.0, "SELECT count(DISTINCT model_id) FROM control_trials WHERE model_id IS NOT NULL"), ["2"]);
    // Each planner's trials record its own settings.
    let settings = sql(&dir.0, "SELECT settings FROM control_trials WHERE controller = 'mppi' LIMIT 1");
    assert!(settings[0].contains("\"\"temperature\"\":0.005"), "{settings:?}");
    let iae = moldy_in(&dir.0, &["query", "iae", "--results", "out", "--format", "csv"]);
    assert_eq!(iae.code, 0, "{}", iae.stderr);
    for row in ["nempc/uniform", "mppi/uniform", "cem/uniform", "analytical_mppi", "analytical_cem", "pid"] {
        assert!(iae.stdout.contains(row), "{row} missing from\n{}", iae.stdout);
    }
    let compare = moldy_in(&dir.0, &["query", "--results", "out", "--format", "csv", "compare"]);
    assert_eq!(compare.code, 0, "{}", compare.stderr);
    assert_eq!(compare.stdout.lines().count(), 1 + 7, "three planners, the PID, three baselines:\n{}", compare.stdout);
    for name in ["default/uniform", "mppi/default/uniform", "cem/default/uniform", "analytical_cem"] {
        assert!(compare.stdout.lines().any(|l| l.starts_with(name)), "{name} missing from\n{}", compare.stdout);
    }
    let figs = std::fs::read_dir(dir.0.join("out/figures/planners")).unwrap().count();
    assert!(figs >= 6, "three figures as PNG and SVG: {figs} files");

    // A planner's own setting redoes its own jobs: the models and the other planners' trials are reused.
    let changed = moldy_in(&dir.0, &[&args[..], &["--set", "control.mppi.temperature=0.01"]].concat());
    assert_eq!(changed.code, 0, "{}", changed.stderr);
    assert_eq!(sql(&dir.0, "SELECT count(*) FROM models"), ["2"], "nothing retrained");
    assert_eq!(
        sql(&dir.0, "SELECT controller, count(*) FROM control_trials GROUP BY 1 ORDER BY 1"),
        ["analytical,1", "analytical_cem,1", "analytical_mppi,2", "cem,2", "mppi,4", "nempc,2", "pid,1"]
    );

    // One of the models, controlled again by each planner from the command line.
    let path =
        sql(&dir.0, "SELECT checkpoint_path FROM models WHERE state = 'ok' LIMIT 1")[0].trim_matches('"').to_string();
    for (controller, words) in [("mppi", "MPPI on pendulum"), ("cem", "CEM on pendulum")] {
        let control = moldy_in(
            &dir.0,
            &["control", "planners.yaml", "--model", &path, "--controller", controller, "--device", "cpu"],
        );
        assert_eq!(control.code, 0, "{}", control.stderr);
        assert!(control.stdout.contains(words), "{}", control.stdout);
    }
    let bad = moldy_in(&dir.0, &["control", "planners.yaml", "--model", &path, "--controller", "ilqr"]);
    assert_eq!(bad.code, 2, "{}", bad.stderr);
    assert!(
        bad.stderr.contains("--controller ilqr") && bad.stderr.contains("unknown variant `ilqr`"),
        "{}",
        bad.stderr
    );
}
