//! The dry run end to end on small specs: the units it counts, the arithmetic of its table, which jobs it finds done
//! after a real run (and after `--force` or a changed spec), and that it writes nothing.

use std::collections::BTreeSet;
use std::path::PathBuf;

use super::costs::{Cost, CostOrigin, Costs};
use super::layout::{halving_epochs, simulated_epochs, tune_epochs, JobLayout, Machine};
use super::recorded::Recorded;
use super::report::WIDTH;
use super::table::{cpu_hours, table, wall, DatasetBuild};
use super::*;
use crate::pipeline::work::trials::asha_rungs;
use crate::spec::{DeviceChoice, SpecSource};
use crate::test_dir::TempDir;

fn plan(file: &str, results: PathBuf) -> Plan {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    let source = SpecSource::from_text(&path, std::fs::read_to_string(&path).unwrap());
    Plan::new(source.load().unwrap(), &source, Some(DeviceChoice::Cpu), results).unwrap()
}

#[test]
fn asha_epochs_follow_successive_halving() {
    // grace 1, η 3, max 9: rungs after epochs 1 and 3; all trials train 1 epoch, a third 2 more, a ninth 6 more.
    assert_eq!(asha_rungs(1, 3.0, 9), [1, 3]);
    let expected = 1.0 + (3.0 - 1.0) / 3.0 + (9.0 - 3.0) / 9.0;
    assert!((halving_epochs(&[1, 3], 3.0, 9) - expected).abs() < 1e-12);
    // No rung below max_epochs: no pruning.
    assert_eq!(halving_epochs(&asha_rungs(10, 3.0, 10), 3.0, 10), 10.0);
    assert_eq!(asha_rungs(1, 3.0, 500), [1, 3, 9, 27, 81, 243]);
    // A lone trial is the first at every rung, so it always goes on; many trials approach the asymptote from
    // above (the first ones at a rung are kept).
    assert_eq!(simulated_epochs(1, 3.0, 9, 1), 9.0);
    let many = simulated_epochs(1, 3.0, 9, 3000);
    assert!(many >= expected && many < expected + 0.5, "{many}");
}

#[test]
fn the_quickstart_units_are_counted_from_the_spec() {
    let tmp = TempDir::new("estimate-units");
    let plan = plan("experiments/quickstart.yaml", tmp.0.join("results"));
    let dataset = crate::data::prepare_dataset(&plan.spec, &plan.spec_dir, &plan.results_dir, false).unwrap();
    let dataset = dataset.dataset();
    let layout = JobLayout::new(&plan, dataset, &Recorded::default()).unwrap();
    // 4000 samples, 20 % for validation; levels mse and smooth_l1 × sources tuned and uniform.
    assert_eq!(layout.train_rows, 3200);
    assert_eq!(layout.levels.len(), 2);
    assert_eq!(layout.configs.len(), 4);
    assert_eq!(layout.pending_levels(), 2);
    // 4 configurations × 4 seeds × 10 epochs × 3200 samples; 16 models × 100 steps; 8 s at 50 Hz.
    assert_eq!(layout.train_units(), 512_000.0);
    assert_eq!(layout.validate_units(), 1600.0);
    assert_eq!(layout.control_steps, 400);
    assert_eq!(layout.control_units(), 16.0 * 400.0);
    use crate::pipeline::keys::BaselineJob;
    use crate::spec::ControllerChoice;
    assert_eq!(
        layout.baselines,
        [(BaselineJob::Pid, false), (BaselineJob::Analytical(ControllerChoice::Nempc), false)]
    );
    // The tuned configurations' hidden nodes are searched (16, 32 or 64): unknown before tuning ends.
    let known: Vec<bool> = layout.configs.iter().map(|c| c.shape_known).collect();
    assert_eq!(known, [false, true, false, true]);
    let mean: f64 = layout.space.iter().map(|(s, p)| p * s.hidden as f64).sum();
    assert!((mean - (16.0 + 32.0 + 64.0) / 3.0).abs() < 1e-9);
    // Tuning: 5 trials of at most 6 epochs, rungs after 1 and 3 epochs.
    let tune = plan.spec.tune.as_ref().unwrap();
    assert_eq!(asha_rungs(1, 3.0, tune.max_epochs), [1, 3]);
    let e = tune_epochs(tune);
    assert!(e.used >= halving_epochs(&[1, 3], 3.0, 6) && e.used <= 6.0, "{}", e.used);
    assert!((halving_epochs(&[1, 3], 3.0, 6) - (1.0 + 2.0 / 3.0 + 3.0 / 9.0)).abs() < 1e-12);
}

#[test]
fn wall_clock_shares_workers_but_waits_for_the_longest_job() {
    assert_eq!(wall(&[], 4), 0.0);
    assert_eq!(wall(&[2.0, 2.0, 2.0, 2.0], 2), 4.0);
    assert_eq!(wall(&[10.0, 1.0], 8), 10.0);
}

/// A study small enough to run in a test: one level, tuned and uniform.
const TINY: &str = "name: tiny
seed: 1
plant: {kind: pendulum}
data: {source: simulate, generator: {kind: random}, samples: 1000, dt: 0.02}
study: {factor: loss, levels: [mse], sources: [tuned, uniform]}
tune:
  sampler: {kind: random}
  scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
  trials: 2
  max_epochs: 3
  space: {hidden_nodes: {kind: choice, values: [8, 16]}}
train: {hidden_nodes: 16, epochs: 2, batch_size: 128, seeds: 2}
validate: {steps: 20}
control:
  rate: 50.0
  duration: 1.0
  states: [theta]
  reference: {kind: steps, points: [[0.0], [0.3]], hold: 0.5}
  nempc: {population: 50, parents: 20, strangers: 10, horizon: 10, q: [1.0], r: [0.0]}
";

fn tiny_plan(text: &str, results: PathBuf) -> Plan {
    let source = SpecSource::from_text(&results.with_extension("yaml"), text.to_string());
    Plan::new(source.load().unwrap(), &source, Some(DeviceChoice::Cpu), results).unwrap()
}

/// The `done` column of the table's row for `stage`.
fn done(report: &str, stage: &str) -> (usize, usize) {
    let row = report.lines().find(|l| l.split_whitespace().next() == Some(stage)).unwrap();
    let n: Vec<usize> = row.split_whitespace().skip(1).take(2).map(|w| w.parse().unwrap()).collect();
    (n[0], n[1])
}

/// Every path under `dir`.
fn listing(dir: &std::path::Path) -> BTreeSet<PathBuf> {
    fn walk(dir: &std::path::Path, out: &mut BTreeSet<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            if e.path().is_dir() {
                walk(&e.path(), out);
            }
            out.insert(e.path());
        }
    }
    let mut out = BTreeSet::new();
    walk(dir, &mut out);
    out
}

#[test]
fn the_jobs_of_a_finished_run_are_done_and_forcing_a_stage_makes_them_pending() {
    let tmp = TempDir::new("estimate-done");
    let results = tmp.0.join("results");
    let report = crate::pipeline::run(&tiny_plan(TINY, results.clone())).unwrap();
    assert!(report.failures.is_empty(), "{:?}", report.failures);
    let db = results.join(Store::FILE_NAME);
    let bytes = std::fs::read(&db).unwrap();
    let before = listing(&results);

    let dry = dry_run(&tiny_plan(TINY, results.clone())).unwrap();
    // dataset, one tuned level, two configurations' train, validate and control jobs, two baselines; the
    // figures are drawn on every run.
    let expected = [("dataset", (1, 1)), ("tune", (1, 1)), ("train", (2, 2)), ("validate", (2, 2))];
    for (stage, counts) in expected {
        assert_eq!(done(&dry, stage), counts, "{stage}: {dry}");
    }
    assert_eq!(done(&dry, "control"), (4, 4), "{dry}");
    assert_eq!(done(&dry, "figures"), (1, 0), "{dry}");
    assert!(dry.replace("\n    ", " ").contains("(opened read-only)"), "{dry}");
    assert!(dry.lines().last().unwrap().starts_with("estimate: 0 CPU-hours pending"), "{dry}");

    let forced = dry_run(&tiny_plan(TINY, results.clone()).forcing(&[StageKind::Train])).unwrap();
    assert_eq!(done(&forced, "tune"), (1, 1), "{forced}");
    assert_eq!(done(&forced, "train"), (2, 0), "{forced}");
    assert_eq!(done(&forced, "control"), (4, 0), "{forced}");
    // The trainings the run recorded give the cost of the same shapes.
    assert!(forced.contains("(recorded; here"), "{forced}");

    // More training epochs: a new tuning (its key holds the whole train section), new trainings, and so new
    // validations and control jobs; the baselines do not depend on them.
    let longer = dry_run(&tiny_plan(&TINY.replace("epochs: 2,", "epochs: 3,"), results.clone())).unwrap();
    assert_eq!(done(&longer, "dataset"), (1, 1), "{longer}");
    assert_eq!(done(&longer, "tune"), (1, 0), "{longer}");
    assert_eq!(done(&longer, "train"), (2, 0), "{longer}");
    assert_eq!(done(&longer, "validate"), (2, 0), "{longer}");
    assert_eq!(done(&longer, "control"), (4, 2), "{longer}");
    // A control setting only: the control jobs of the configurations are new, the rest is done.
    let steps = dry_run(&tiny_plan(&TINY.replace("rate: 50.0", "rate: 40.0"), results.clone())).unwrap();
    assert_eq!(done(&steps, "train"), (2, 2), "{steps}");
    assert_eq!(done(&steps, "validate"), (2, 2), "{steps}");
    assert_eq!(done(&steps, "control"), (4, 0), "{steps}");

    // Another dataset makes every key new, but not the baselines' (they do not depend on the data).
    let other = dry_run(&tiny_plan(&TINY.replace("samples: 1000", "samples: 1200"), results.clone())).unwrap();
    assert_eq!(done(&other, "dataset"), (1, 0), "{other}");
    assert_eq!(done(&other, "train"), (2, 0), "{other}");
    assert_eq!(done(&other, "control"), (4, 2), "{other}");

    // Read only: the database's content and the directory's files are as the run left them (SQLite's own
    // `-wal` and `-shm` files of the WAL database aside, which any reader opens).
    assert_eq!(std::fs::read(&db).unwrap(), bytes);
    let sqlite_side_files =
        |p: &PathBuf| p.to_string_lossy().ends_with("-wal") || p.to_string_lossy().ends_with("-shm");
    let after: BTreeSet<PathBuf> = listing(&results).into_iter().filter(|p| !sqlite_side_files(p)).collect();
    assert_eq!(after, before.into_iter().filter(|p| !sqlite_side_files(p)).collect());
}

#[test]
fn each_stage_costs_its_units_times_their_cost_on_the_threads_that_run_it() {
    let tmp = TempDir::new("estimate-arithmetic");
    // Without pruning, a tuning trial trains its max_epochs: the units follow from the spec alone.
    let plan =
        tiny_plan(&TINY.replace("kind: asha, grace_period: 1, reduction_factor: 3", "kind: none"), tmp.0.join("r"));
    let dataset = crate::data::prepare_dataset(&plan.spec, &plan.spec_dir, &plan.results_dir, false).unwrap();
    let layout = JobLayout::new(&plan, dataset.dataset(), &Recorded::default()).unwrap();
    assert_eq!(layout.train_rows, 800);
    let measured = |seconds| Some(Cost { seconds, origin: CostOrigin::Measured });
    let costs = Costs {
        train: vec![measured(2e-6); 2],
        tune: measured(1e-6),
        validate: Some(1e-3),
        nempc: vec![measured(0.01); 2],
        pid: Some(3.0),
        analytical: vec![(crate::spec::ControllerChoice::Nempc, Cost { seconds: 0.002, origin: CostOrigin::Measured })],
        ..Costs::default()
    };
    let machine = Machine { workers: 2, threads: 4, measured_threads: 2, cores: 2 };
    let table = table(&plan.spec, &layout, &costs, DatasetBuild { cached: false, seconds: 0.5 }, &machine);
    let row = |stage: &str| table.rows.iter().find(|r| r.stage == stage).unwrap();
    // Worked by hand from TINY: 800 training samples, 2 tuning trials × 3 epochs, 2 configurations × 2 seeds ×
    // 2 epochs, 20 validation steps per model, 1 s of control at 50 Hz (50 steps) for the configurations' 2
    // models each and the analytical baseline, and the PID baseline as one job.
    let expected = [
        // (stage, worker-seconds, of which the coordinator's, wall-clock seconds on 2 workers)
        ("dataset", 0.5, 0.5, 0.5),
        ("tune", 2.0 * 3.0 * 800.0 * 1e-6, 0.0, 2.0 * 3.0 * 800.0 * 1e-6),
        ("train", 2.0 * (2.0 * 2.0 * 800.0 * 2e-6), 0.0, 2.0 * 2.0 * 800.0 * 2e-6),
        ("validate", 2.0 * (2.0 * 20.0 * 1e-3), 0.0, 2.0 * 20.0 * 1e-3),
        ("control", 2.0 * 0.01 * 50.0 + 3.0 + 0.002 * 50.0, 3.0 + 0.002 * 50.0, 3.0 + 0.002 * 50.0 + 0.01 * 50.0),
    ];
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1.0);
    let (mut total, mut total_wall) = (0.0, 0.0);
    for (stage, seconds, coordinator, wall) in expected {
        let r = row(stage);
        assert!(close(r.seconds.unwrap(), seconds), "{stage}: {:?} s, expected {seconds}", r.seconds);
        assert!(close(r.coordinator, coordinator), "{stage}: coordinator {} s, expected {coordinator}", r.coordinator);
        assert!(close(r.wall, wall), "{stage}: wall {} s, expected {wall}", r.wall);
        let hours = (seconds - coordinator) * 4.0 / 3600.0 + coordinator / 3600.0;
        assert!(close(r.cpu_hours.unwrap(), hours), "{stage}");
        assert_eq!(r.cpu_hours, cpu_hours(r, machine.threads), "{stage}");
        total += hours;
        total_wall += wall;
    }
    // Figures are not estimated; the other rows are all the total has.
    assert_eq!(row("figures").cpu_hours, None);
    assert!(close(table.cpu_hours, total), "{} against {total}", table.cpu_hours);
    assert!(close(table.wall, total_wall), "{} against {total_wall}", table.wall);
    assert_eq!(table.rows.iter().map(|r| r.jobs).sum::<usize>(), 1 + 1 + 2 + 2 + 4 + 1);

    // Each pending analytical baseline costs its own planner's step, counted once: MPPI's pending, NEMPC's done.
    use crate::pipeline::keys::BaselineJob;
    use crate::spec::ControllerChoice::{Mppi, Nempc};
    let mut layout = layout;
    layout.baselines =
        vec![(BaselineJob::Pid, false), (BaselineJob::Analytical(Nempc), true), (BaselineJob::Analytical(Mppi), false)];
    let step = |seconds| Cost { seconds, origin: CostOrigin::Measured };
    let costs = Costs { analytical: vec![(Nempc, step(0.002)), (Mppi, step(0.005))], ..costs };
    let again =
        super::table::table(&plan.spec, &layout, &costs, DatasetBuild { cached: false, seconds: 0.5 }, &machine);
    let control = again.rows.iter().find(|r| r.stage == "control").unwrap();
    assert!(close(control.coordinator, 3.0 + 0.005 * 50.0), "coordinator {} s", control.coordinator);
}

#[test]
fn a_slurm_run_names_its_jobs_and_their_cpus() {
    let tmp = TempDir::new("estimate-slurm");
    let results = tmp.0.join("results");
    let text = format!("{TINY}resources: {{executor: {{kind: slurm, partition: debug, cpus_per_task: 4}}}}\n");
    let report = dry_run(&tiny_plan(&text, results.clone())).unwrap();
    assert!(!results.exists());
    assert!(report.contains("executor: slurm, partition debug, --cpus-per-task 4"), "{report}");
    // 2 tuning trials (one sbatch job each), 2 trainings, 2 validations, 2 control jobs.
    let closing = report.rsplit("\n\n").next().unwrap().replace("\n    ", " ");
    assert!(closing.starts_with("estimate: "), "{report}");
    assert!(closing.contains("on 32 Slurm jobs at once); slurm: ≈ 8 sbatch jobs of --cpus-per-task 4"), "{report}");
}

#[test]
fn a_dry_run_writes_nothing() {
    let tmp = TempDir::new("estimate-dry");
    let results = tmp.0.join("results");
    let plan = plan("experiments/quickstart.yaml", results.clone());
    let report = dry_run(&plan).unwrap();
    assert!(!results.exists(), "the dry run created {}", results.display());
    assert!(report.replace("\n    ", " ").contains("does not exist: no job is done"), "{report}");
    assert!(report.lines().all(|l| l.chars().count() <= WIDTH), "{report}");
    let total = report.lines().find(|l| l.starts_with("total")).unwrap();
    assert!(total.contains("   18     0    18"), "{total}");
    assert!(report.lines().last().unwrap().starts_with("estimate: "), "{report}");
}

#[test]
fn a_run_takes_the_cost_model_only_past_its_threshold_and_then_per_pending_job() {
    let tmp = TempDir::new("estimate-pending");
    let plan = plan("experiments/quickstart.yaml", tmp.0.join("results"));
    let dataset = crate::data::prepare_dataset(&plan.spec, &plan.spec_dir, &plan.results_dir, false).unwrap();
    let dataset = dataset.dataset();
    let layout = JobLayout::new(&plan, dataset, &Recorded::default()).unwrap();
    let units = layout.tune_units(&plan.spec) + layout.train_units();
    // Tuning: 2 levels × 5 trials × the scheduler's mean epochs × 3200 samples; training as counted above.
    let e = layout.tune_epochs.as_ref().unwrap().used;
    assert_eq!(layout.tune_units(&plan.spec), 2.0 * 5.0 * e * 3200.0);
    assert!(pending_costs(&plan, dataset, &[], units + 1.0).unwrap().is_none(), "a short run measures nothing");
    let costs = pending_costs(&plan, dataset, &[], units).unwrap().expect("at its threshold a run is timed");
    assert_eq!(costs.workers, plan.workers);
    // Every stage the dry run estimates, with its pending jobs: nothing is done yet (the figures are not
    // estimated). The dataset is in memory already when a run asks (only its record is pending): it costs
    // nothing; every other job costs time.
    let stages: Vec<(&str, usize)> = costs.stages.iter().map(|s| (s.stage, s.jobs)).collect();
    assert_eq!(stages, [("dataset", 1), ("tune", 2), ("train", 4), ("validate", 4), ("control", 6)]);
    assert_eq!(costs.stages[0].seconds_each, 0.0);
    assert!(costs.stages[1..].iter().all(|s| s.seconds_each > 0.0 && s.seconds_each.is_finite()), "{costs:?}");
    assert!(!plan.results_dir.join("moldy.sqlite").exists(), "the model writes nothing");
}
