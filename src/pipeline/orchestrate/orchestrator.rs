//! `moldy run`: expands an experiment into jobs (dataset → tune per level → train per configuration, with its
//! open-loop validation → control per configuration, baselines beside them → figures), runs every job whose
//! content key is not recorded as done, and records each job's results in one transaction. Each stage is a file of
//! `stages/` with one entry point; this file opens the run, loops over the stages and closes the run.

use std::path::{Path, PathBuf};

use crate::pipeline::console::interrupt;
use crate::pipeline::console::log::log;
use crate::pipeline::console::progress::Progress;
use crate::pipeline::exec::executor::{Executor, SlurmExecutor};
use crate::pipeline::jobs::{configurations, Context, Outputs, Trouble};
use crate::pipeline::plan::{Plan, StageKind};
use crate::pipeline::runner::{RunReport, StageOutcome};
use crate::pipeline::stages;
use crate::pipeline::work::objective::TrialObjective;
use crate::spec::{ExecutorSpec, ExperimentSpec};
use crate::store::{NewRun, RunLock, RunState, Store};
use crate::util::hash::content_key;

/// One stage's entry point: what it did, given the run and what the stages before it produced.
type Stage = fn(&Context, &mut Store, &mut Outputs, &mut Trouble) -> Result<StageOutcome, crate::Error>;

fn stage(kind: StageKind) -> Stage {
    match kind {
        StageKind::Dataset => stages::dataset::run,
        StageKind::Tune => stages::tune::run,
        StageKind::Train => stages::train::run,
        StageKind::Validate => stages::validate::run,
        StageKind::Control => stages::control::run,
        StageKind::Figures => stages::figures::run,
    }
}

/// Runs the plan. Jobs already done are skipped; failed jobs are recorded and the others go on.
pub fn run(plan: &Plan) -> Result<RunReport, crate::Error> {
    // Bad input is refused before anything is written: a results path that is a file, a foreign database, data
    // that cannot be read (a recording's missing topic, a NaN in a bag).
    crate::pipeline::plan::check_results_dir(&plan.results_dir)?;
    Store::check_existing(&plan.database)?;
    // A cluster without sbatch or a controller, or job options Slurm refuses, are refused before anything is written.
    let cluster = match &plan.spec.resources.executor {
        ExecutorSpec::Slurm(s) => Some((s, crate::pipeline::exec::executor::connect(s)?)),
        ExecutorSpec::Local(_) => None,
    };
    let pending = crate::data::prepare_dataset(
        &plan.spec,
        &plan.spec_dir,
        &plan.results_dir,
        plan.redoes(crate::pipeline::plan::StageKind::Dataset),
    )?;
    let start = crate::pipeline::work::training::check_start_from(
        &plan.spec.train,
        &plan.spec_dir,
        &plan.database,
        &pending.dataset().meta,
    )?;
    let existed = plan.results_dir.exists();
    crate::pipeline::plan::create_results_dir(&plan.results_dir)?;
    let executor = match cluster {
        Some((s, slurm)) => {
            let e = SlurmExecutor::new(plan, s, slurm, plan.device_choice)?;
            if let Err(e) = e.probe() {
                // Bad input leaves nothing behind: not even the results directory this run made for the probe.
                if !existed {
                    let _ = std::fs::remove_dir_all(&plan.results_dir);
                }
                return Err(e);
            }
            Executor::Slurm(Box::new(e))
        }
        None => Executor::Local,
    };
    let lock = RunLock::acquire(&plan.results_dir)?;
    // A database outside the results directory (`--db`) is locked where it lives too: two runs sharing it must
    // not sweep each other's running jobs.
    let _database_lock = database_lock(plan)?;
    let removed = remove_stale_temporaries(&plan.results_dir);
    if removed > 0 {
        log(format!("removed {removed} half-written file(s) left by an interrupted run"));
    }
    let db = plan.database.clone();
    let mut store = Store::open(&db)?;
    let swept = store.sweep_interrupted(&lock)?;
    if swept > 0 {
        log(format!("{swept} job(s) left running by an earlier, interrupted run will be redone"));
    }
    let run = store.begin_run(&new_run(&plan.spec, plan.device))?;
    let configs = configurations(&plan.spec);
    let tune_levels = crate::pipeline::keys::tune_levels(&plan.spec, &configs);
    let baselines = crate::pipeline::keys::baselines(&plan.spec).len();
    // The dataset, the studies, a train, a validate and a control job per configuration, the baselines, the figures;
    // data without an open-loop truth has no validate jobs, a robot without a simulator no control jobs.
    let validations = if crate::pipeline::work::training::has_open_loop_truth(&plan.spec, pending.dataset()) {
        configs.len()
    } else {
        0
    };
    let controls = if plan.spec.plant.no_simulator().is_some() { 0 } else { configs.len() + baselines };
    let jobs = 1 + tune_levels.len() + configs.len() + validations + controls + 1;
    let objective = TrialObjective::new(&plan.spec, &plan.spec_dir)?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.workers)
        .start_handler({
            let threads = plan.threads as i32;
            move |_| tch::set_num_threads(threads)
        })
        .build()
        .map_err(|e| crate::Error::System { action: "start the worker threads", reason: e.to_string() })?;
    let progress = Progress::new(jobs as u64);
    let fallbacks = Default::default();
    let cx = Context { plan, db, run, progress, objective, pool, start, executor, fallbacks };
    tch::set_num_threads(plan.threads as i32);
    let mut report = RunReport::new(plan);
    let mut trouble = Trouble::default();

    cost_model(plan, pending.dataset(), &cx.start.sha256, &cx.progress);
    let mut out = Outputs { configs, pending: Some(pending), ..Outputs::default() };
    for &kind in &plan.stages {
        let outcome = stage(kind)(&cx, &mut store, &mut out, &mut trouble)?;
        if let StageOutcome::Skipped(why) = &outcome {
            store.skip_stage(run, &kind.to_string(), why)?;
        }
        report.push(kind, outcome);
    }
    cx.progress.finish();
    report.fallbacks = std::mem::take(&mut *cx.fallbacks.lock().unwrap_or_else(std::sync::PoisonError::into_inner));
    if interrupt::requested() {
        // The jobs this run stopped were left running; now they, and the run, are recorded `interrupted`.
        store.mark_interrupted(run)?;
        let i = &trouble.interruption;
        if cx.executor.remote().is_some() {
            log("slurm: the jobs in flight stay in Slurm's queue; `moldy run` again re-attaches to them");
        }
        log(format!(
            "interrupted: {} running job(s) stopped and recorded `interrupted`, {} not started; `moldy run` again \
             resumes",
            i.stopped.len(),
            i.not_started
        ));
        report.interruption = Some(trouble.interruption);
        report.failures = trouble.failures;
        return Ok(report);
    }
    let failures = trouble.failures;
    let state = if failures.is_empty() { RunState::Finished } else { RunState::Failed };
    store.finish_run(run, state, (!failures.is_empty()).then(|| failures.join("; ")).as_deref())?;
    report.failures = failures;
    Ok(report)
}

/// Work (trial- and member-sample-epochs of tuning and training) past which a run is long enough to time its
/// pending work with the dry run's cost model first: about a quarter of an hour of training on one core. Shorter
/// runs never pay the few seconds the measurement takes, and take their ETA from their jobs' pace.
const LONG_RUN: f64 = 1e9;

/// Hands `progress` the dry run's cost model of the run's pending jobs when they are many, measured before the
/// jobs take the cores; says so when it cannot be made (the jobs' pace gives the ETA then). `start` hashes the
/// checkpoints the trainings start from, as the run checked them.
fn cost_model(plan: &Plan, dataset: &crate::data::Dataset, start: &[String], progress: &Progress) {
    let started = std::time::Instant::now();
    match crate::pipeline::estimate::pending_costs(plan, dataset, start, LONG_RUN) {
        Ok(None) => {}
        Ok(Some(costs)) => {
            let stages = costs.stages.into_iter().map(|s| (s.stage, s.jobs, s.seconds_each)).collect();
            progress.log(format!(
                "run: long, so its pending work was timed with the dry run's cost model, in {:.1} s",
                started.elapsed().as_secs_f64()
            ));
            progress.cost_model(stages, costs.workers);
        }
        Err(e) => progress
            .log(format!("run: no ETA from the cost model ({}); the jobs' own pace gives it", crate::error::chain(&e))),
    }
}

/// The lock of the database's own directory when it is not the results directory, else `None`.
fn database_lock(plan: &Plan) -> Result<Option<RunLock>, crate::Error> {
    let dir = plan.database.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|source| crate::Error::Io {
        action: "create the database's directory",
        path: dir.into(),
        source,
    })?;
    let same = |a: &Path, b: &Path| matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b);
    if same(dir, &plan.results_dir) {
        return Ok(None);
    }
    Ok(Some(RunLock::acquire(dir)?))
}

/// The record of a run of `spec` on `device` by this process: what `moldy run` and `moldy live` record.
pub fn new_run(spec: &ExperimentSpec, device: tch::Device) -> NewRun {
    NewRun {
        experiment: spec.name.clone(),
        description: Some(spec.description.clone()).filter(|d| !d.is_empty()),
        spec: serde_yaml::to_string(spec).unwrap_or_default(),
        spec_hash: content_key(&spec.computed()),
        git_revision: option_env!("MOLDY_GIT_REVISION").map(str::to_string),
        moldy_version: env!("CARGO_PKG_VERSION").into(),
        libtorch_version: option_env!("MOLDY_LIBTORCH_VERSION").map(str::to_string),
        device: crate::pipeline::device::describe(device),
        host: crate::store::host_name(),
        cpu: Some(crate::util::machine::cpu_description()),
        kernels: Some(moldy_kernels::summary()),
    }
}

/// Where a spec's results database lives.
pub fn database_path(results: &Path) -> PathBuf {
    results.join(crate::store::Store::FILE_NAME)
}

/// Deletes the temporary files and directories (`.…tmp-…`) an interrupted run left under `results`. Safe only while
/// the results lock is held: no other run can be writing them.
fn remove_stale_temporaries(results: &Path) -> usize {
    fn walk(dir: &Path, removed: &mut usize) {
        let Ok(entries) = std::fs::read_dir(dir) else { return };
        for e in entries.flatten() {
            let path = e.path();
            let name = e.file_name().to_string_lossy().into_owned();
            let is_dir = path.is_dir();
            if name.starts_with('.') && name.contains("tmp-") {
                let gone = if is_dir { std::fs::remove_dir_all(&path) } else { std::fs::remove_file(&path) };
                if gone.is_ok() {
                    *removed += 1;
                }
            } else if is_dir {
                walk(&path, removed);
            }
        }
    }
    let mut removed = 0;
    walk(results, &mut removed);
    removed
}
