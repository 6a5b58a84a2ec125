//! `moldy run`: expands an experiment into jobs (dataset → tune per level → train per configuration, with its
//! open-loop validation → control per configuration, baselines beside them → figures), runs every job whose
//! content key is not recorded as done, and records each job's results in one transaction.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;

use super::control_jobs::{reusable, ControlEnv};
use super::interrupt;
use super::log::log;
use super::objective::TrialObjective;
use super::params::{with_param, with_params};
use super::plan::{Plan, StageKind};
use super::progress::Progress;
use super::runner::{Interruption, RunReport, StageOutcome};
use super::training::{member_seed, train_configuration, TrainingReport};
use crate::data::Prepared;
use crate::hash::{content_key, sha256_hex};
use crate::model::{EpochReport, MemberEnd};
use crate::spec::{ExperimentSpec, Source, TrainSpec, TuneSpec};
use crate::store::{
    DatasetRecord, EpochRecord, HparamSource, JobKind, JobState, ModelRecord, ModelState, NewRun, OpenLoopRecord,
    RunId, RunLock, RunState, Store, TrialState, TuningReport, TuningTrialRecord,
};
use crate::tune::{Decision, Intermediate, ParamValue, Study, TrialRecord, TrialResult};

/// Hyperparameters by name.
type Params = BTreeMap<String, ParamValue>;

/// Part of every job key: bumped when what a job computes changes meaning.
const JOB_FORMAT: u32 = 1;

/// One configuration to train: a study level with a hyperparameter source.
#[derive(Debug, Clone)]
pub struct Configuration {
    /// `factor=value`, e.g. `loss=mse` (`default` without a study).
    pub level: String,
    pub value: Option<ParamValue>,
    pub source: Source,
}

/// Everything a job sees.
struct Context<'a> {
    plan: &'a Plan,
    db: PathBuf,
    run: RunId,
    progress: Progress,
    /// What tuning trials minimize.
    objective: TrialObjective,
}

impl Context<'_> {
    fn spec(&self) -> &ExperimentSpec {
        &self.plan.spec
    }
    fn store(&self) -> Result<Store, crate::Error> {
        Ok(Store::open(&self.db)?)
    }
    /// Whether job `key` of `stage` is done and reusable; a done job of a forced stage is reset to run again.
    fn reusable(&self, store: &mut Store, key: &str, stage: StageKind) -> Result<bool, crate::Error> {
        reusable(store, key, self.plan.redoes(stage))
    }
}

/// Why a job gave no result.
#[derive(Clone)]
enum Stop {
    /// Ctrl-C came before it started.
    NotStarted,
    /// Ctrl-C stopped it; it is left to be redone.
    Interrupted,
    Failed(String),
}

impl From<crate::Error> for Stop {
    fn from(e: crate::Error) -> Self {
        match e {
            crate::Error::Interrupted => Stop::Interrupted,
            e => Stop::Failed(e.to_string()),
        }
    }
}

impl Stop {
    /// How a stage summary names it.
    fn word(&self) -> &'static str {
        match self {
            Stop::NotStarted => "not started",
            Stop::Interrupted => "interrupted",
            Stop::Failed(_) => "failed",
        }
    }
}

/// What went wrong in a run, job by job.
#[derive(Default)]
struct Trouble {
    failures: Vec<String>,
    interruption: Interruption,
}

impl Trouble {
    fn file(&mut self, job: String, stop: Stop) {
        match stop {
            Stop::NotStarted => self.interruption.not_started += 1,
            Stop::Interrupted => self.interruption.stopped.push(job),
            Stop::Failed(e) => self.failures.push(format!("{job}: {e}")),
        }
    }
}

/// Runs `job` unless Ctrl-C came first: no job starts after it.
fn unless_interrupted<T>(job: impl FnOnce() -> Result<T, crate::Error>) -> Result<T, Stop> {
    if interrupt::requested() {
        return Err(Stop::NotStarted);
    }
    job().map_err(Stop::from)
}

/// The levels × sources of the spec's study (one `default` configuration without a study).
pub fn configurations(spec: &ExperimentSpec) -> Vec<Configuration> {
    match &spec.study {
        None => vec![Configuration { level: "default".into(), value: None, source: Source::Uniform }],
        Some(study) => study
            .levels
            .iter()
            .flat_map(|v| {
                study.sources.iter().map(move |&source| Configuration {
                    level: format!("{}={v}", study.factor),
                    value: Some(v.clone()),
                    source,
                })
            })
            .collect(),
    }
}

/// Runs the plan. Jobs already done are skipped; failed jobs are recorded and the others go on.
pub fn run(plan: &Plan) -> Result<RunReport, crate::Error> {
    crate::Error::check_results_dir(&plan.results_dir)?;
    let lock = RunLock::acquire(&plan.results_dir)?;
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
    let spec_text = serde_yaml::to_string(&plan.spec).unwrap_or_default();
    let run = store.begin_run(&NewRun {
        experiment: plan.spec.name.clone(),
        description: Some(plan.spec.description.clone()).filter(|d| !d.is_empty()),
        spec: spec_text,
        spec_hash: content_key(&plan.spec),
        git_revision: option_env!("MOLDY_GIT_REVISION").map(str::to_string),
        moldy_version: env!("CARGO_PKG_VERSION").into(),
        libtorch_version: option_env!("MOLDY_LIBTORCH_VERSION").map(str::to_string),
        device: crate::device::describe(plan.device),
        host: crate::store::host_name(),
    })?;
    let configs = configurations(&plan.spec);
    let tune_levels = tune_levels(&plan.spec, &configs);
    let baselines = [crate::spec::Baseline::Pid, crate::spec::Baseline::Analytical]
        .iter()
        .filter(|b| plan.spec.control.baselines.contains(b))
        .count();
    // The dataset, the studies, a train, a validate and a control job per configuration, the baselines, the figures.
    let jobs = 1 + tune_levels.len() + 3 * configs.len() + baselines + 1;
    let objective = TrialObjective::new(&plan.spec, &plan.spec_dir)?;
    let cx = Context { plan, db, run, progress: Progress::new(jobs as u64), objective };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(plan.workers)
        .start_handler({
            let threads = plan.threads as i32;
            move |_| tch::set_num_threads(threads)
        })
        .build()
        .map_err(|e| crate::Error::Run(format!("start {} worker threads: {e}", plan.workers)))?;
    tch::set_num_threads(plan.threads as i32);
    let mut report = RunReport::new(plan);
    let mut trouble = Trouble::default();

    // Dataset.
    let started = Instant::now();
    let dataset_bar = cx.progress.job("dataset", 1, "");
    let rebuild = plan.redoes(StageKind::Dataset);
    let prepared = crate::data::prepare_with(&plan.spec, &plan.spec_dir, &plan.results_dir, rebuild)?;
    let dataset_job = format!("dataset/{}", prepared.dataset.meta.key);
    let reused = record_dataset(&cx, &mut store, &dataset_job, &prepared, started.elapsed().as_secs_f64())?;
    let m = &prepared.dataset.meta;
    let dataset_summary = format!(
        "{} {} samples ({} train / {} validation), {} at {}",
        if reused { "reused" } else { "built" },
        m.train_rows + m.validation_rows,
        m.train_rows,
        m.validation_rows,
        m.source,
        prepared.dir.display()
    );
    if reused {
        dataset_bar.reused();
    } else {
        dataset_bar.finish(&dataset_summary);
    }
    report.push(StageKind::Dataset, StageOutcome::Done(dataset_summary));

    // Tuning, one study per level that needs it.
    let tuned: Vec<(String, Result<Params, Stop>)> = pool.install(|| {
        tune_levels
            .par_iter()
            .map(|(level, value)| {
                (level.clone(), unless_interrupted(|| tune_job(&cx, &prepared, level, value.as_ref())))
            })
            .collect()
    });
    let mut tuned_params = BTreeMap::new();
    let mut tune_summary = Vec::new();
    for (level, result) in tuned {
        match result {
            Ok(p) => {
                tune_summary.push(format!("{level}: {}", render_params(&p)));
                tuned_params.insert(level, p);
            }
            Err(stop) => {
                tune_summary.push(format!("{level}: {}", stop.word()));
                trouble.file(format!("tune {level}"), stop);
            }
        }
    }
    report.push(
        StageKind::Tune,
        if tune_levels.is_empty() {
            StageOutcome::Done("nothing to tune (no `tuned` source)".into())
        } else {
            StageOutcome::Done(tune_summary.join("; "))
        },
    );

    // Training, one ensemble per configuration.
    let trained: Vec<(Configuration, Result<TrainOutcome, Stop>)> = pool.install(|| {
        configs
            .par_iter()
            .map(|c| (c.clone(), unless_interrupted(|| train_job(&cx, &prepared, c, &tuned_params))))
            .collect()
    });
    let mut train_summary = Vec::new();
    for (c, r) in &trained {
        match r {
            Ok(o) => train_summary.push(format!(
                "{}/{}: {} models{}",
                c.level,
                source_name(c.source),
                o.model_jobs.len(),
                if o.reused { " (reused)" } else { "" }
            )),
            Err(stop) => {
                train_summary.push(format!("{}/{}: {}", c.level, source_name(c.source), stop.word()));
                if !matches!(stop, Stop::Failed(_)) {
                    // Nor will its control job start.
                    trouble.interruption.not_started += 1;
                }
                trouble.file(format!("train {}/{}", c.level, source_name(c.source)), stop.clone());
            }
        }
    }
    report.push(StageKind::Train, StageOutcome::Done(train_summary.join("; ")));
    // Open-loop validation of each configuration's models (the control stage's top-k choice reads it).
    let validated: Vec<(Configuration, Result<Option<bool>, Stop>)> = pool.install(|| {
        trained
            .par_iter()
            .filter_map(|(c, r)| r.as_ref().ok().map(|o| (c, o)))
            .map(|(c, o)| (c.clone(), unless_interrupted(|| validate_job(&cx, c, o))))
            .collect()
    });
    let mut validate_summary = Vec::new();
    for (c, r) in validated {
        let name = format!("{}/{}", c.level, source_name(c.source));
        match r {
            Ok(Some(reused)) => validate_summary.push(format!("{name}{}", if reused { " (reused)" } else { "" })),
            Ok(None) => {}
            Err(stop) => {
                validate_summary.push(format!("{name}: {}", stop.word()));
                trouble.file(format!("validate {name}"), stop);
            }
        }
    }
    report.push(
        StageKind::Validate,
        StageOutcome::Done(if validate_summary.is_empty() {
            super::training::NO_OPEN_LOOP_TRUTH.to_string()
        } else {
            validate_summary.join("; ")
        }),
    );
    // Control: the learned models under NEMPC, and the baselines.
    let task = super::control_jobs::Task::new(&plan.spec, &plan.spec_dir)?;
    let env = ControlEnv {
        spec: &plan.spec,
        task: &task,
        run,
        progress: &cx.progress,
        redo: plan.redoes(StageKind::Control),
    };
    let mut control_summary = Vec::new();
    if plan.spec.control.baselines.contains(&crate::spec::Baseline::Pid) {
        match unless_interrupted(|| super::control_jobs::pid_baseline(&env, &mut store)) {
            Ok((_, reused)) => control_summary.push(format!("pid baseline{}", if reused { " (reused)" } else { "" })),
            Err(stop) => {
                control_summary.push(format!("pid baseline: {}", stop.word()));
                trouble.file("baseline pid".into(), stop);
            }
        }
    }
    if plan.spec.control.baselines.contains(&crate::spec::Baseline::Analytical) {
        match unless_interrupted(|| super::control_jobs::analytical_baseline(&env, &mut store)) {
            Ok(reused) => {
                control_summary.push(format!("analytical NEMPC baseline{}", if reused { " (reused)" } else { "" }))
            }
            Err(stop) => {
                control_summary.push(format!("analytical NEMPC baseline: {}", stop.word()));
                trouble.file("baseline analytical".into(), stop);
            }
        }
    }
    // Configurations whose training gave no models have nothing to control.
    cx.progress.reused(trained.iter().filter(|(_, r)| r.is_err()).count() as u64);
    let controlled: Vec<(Configuration, Result<super::control_jobs::ControlOutcome, Stop>)> = pool.install(|| {
        trained
            .par_iter()
            .filter_map(|(c, r)| r.as_ref().ok().map(|o| (c, o)))
            .map(|(c, o)| {
                let result = unless_interrupted(|| {
                    let mut store = cx.store()?;
                    let name = format!("{}/{}", c.level, source_name(c.source));
                    super::control_jobs::nempc_job(&env, &mut store, &name, &o.model_jobs, plan.device)
                });
                (c.clone(), result)
            })
            .collect()
    });
    for (c, r) in controlled {
        match r {
            Ok(o) => control_summary.push(format!(
                "{}/{}: {} trials{}{}",
                c.level,
                source_name(c.source),
                o.trials,
                if o.failed > 0 { format!(" ({} failed)", o.failed) } else { String::new() },
                if o.reused { " (reused)" } else { "" }
            )),
            Err(stop) => {
                control_summary.push(format!("{}/{}: {}", c.level, source_name(c.source), stop.word()));
                trouble.file(format!("control {}/{}", c.level, source_name(c.source)), stop);
            }
        }
    }
    report.push(StageKind::Control, StageOutcome::Done(control_summary.join("; ")));
    if interrupt::requested() {
        trouble.interruption.not_started += 1;
        report.push(StageKind::Figures, StageOutcome::Done("not started (interrupted)".into()));
    } else {
        let bar = cx.progress.job("figures", 1, "");
        let outcome = figures_stage(plan, &cx.db, &mut trouble.failures);
        match &outcome {
            StageOutcome::Done(what) => bar.finish(what),
            StageOutcome::Failed(why) => bar.finish(format!("failed: {why}")),
        }
        report.push(StageKind::Figures, outcome);
    }
    cx.progress.finish();
    if interrupt::requested() {
        // The jobs this run stopped were left running; now they, and the run, are recorded `interrupted`.
        store.mark_interrupted(run)?;
        let i = &trouble.interruption;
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

fn source_name(s: Source) -> &'static str {
    match s {
        Source::Tuned => "tuned",
        Source::Uniform => "uniform",
    }
}

fn render_params(p: &BTreeMap<String, ParamValue>) -> String {
    p.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ")
}

/// Levels that need a tuning study: every level with a `tuned` source, and the level the uniform set comes from.
fn tune_levels(spec: &ExperimentSpec, configs: &[Configuration]) -> Vec<(String, Option<ParamValue>)> {
    let mut levels: Vec<(String, Option<ParamValue>)> = Vec::new();
    let mut add = |level: &str, value: &Option<ParamValue>| {
        if !levels.iter().any(|(l, _)| l == level) {
            levels.push((level.to_string(), value.clone()));
        }
    };
    for c in configs.iter().filter(|c| c.source == Source::Tuned) {
        add(&c.level, &c.value);
    }
    if let Some(study) = &spec.study {
        if let Some(from) = &study.uniform_from {
            add(&format!("{}={from}", study.factor), &Some(from.clone()));
        }
    }
    levels
}

/// Records the dataset job; true when it was already recorded.
fn record_dataset(
    cx: &Context,
    store: &mut Store,
    key: &str,
    p: &Prepared,
    seconds: f64,
) -> Result<bool, crate::Error> {
    if cx.reusable(store, key, StageKind::Dataset)? {
        return Ok(true);
    }
    store.begin_job(key, JobKind::Dataset, cx.run)?;
    let manifest = std::fs::read(p.dir.join("manifest.json")).unwrap_or_default();
    store.transaction(|tx| {
        tx.put_dataset(
            key,
            &DatasetRecord {
                key: p.dataset.meta.key.clone(),
                path: p.dir.display().to_string(),
                manifest_sha256: sha256_hex(&manifest),
                train_rows: p.dataset.meta.train_rows as i64,
                validation_rows: p.dataset.meta.validation_rows as i64,
                source: p.dataset.meta.source.clone(),
            },
        )?;
        tx.finish_job(key, seconds)
    })?;
    Ok(p.reused)
}

/// The `train` options of a level before tuning: the spec's, with the study factor set to the level's value.
fn level_train(spec: &ExperimentSpec, value: Option<&ParamValue>) -> Result<TrainSpec, crate::Error> {
    match (&spec.study, value) {
        (Some(study), Some(v)) => with_param(&spec.train, &study.factor, v).map_err(crate::Error::BadInput),
        _ => Ok(spec.train.clone()),
    }
}

#[derive(Serialize)]
struct TuneKey<'a> {
    format: u32,
    experiment: &'a str,
    dataset: &'a str,
    level: &'a str,
    base: &'a TrainSpec,
    tune: &'a TuneSpec,
    seed: u64,
}

/// Tunes one level (resuming its recorded trials) and returns the chosen hyperparameters.
fn tune_job(
    cx: &Context,
    p: &Prepared,
    level: &str,
    value: Option<&ParamValue>,
) -> Result<BTreeMap<String, ParamValue>, crate::Error> {
    let spec = cx.spec();
    let tune = spec.tune.as_ref().ok_or_else(|| crate::Error::BadInput("tuning needs a `tune` section".into()))?;
    let base = level_train(spec, value)?;
    let key = format!(
        "tune/{}",
        content_key(&TuneKey {
            format: JOB_FORMAT,
            experiment: &spec.name,
            dataset: &p.dataset.meta.key,
            level,
            base: &base,
            tune,
            seed: spec.seed
        })
    );
    let mut store = cx.store()?;
    let done = cx.reusable(&mut store, &key, StageKind::Tune)?;
    if !done {
        store.begin_job(&key, JobKind::Tune, cx.run)?;
    }
    let recorded = if done {
        store.tuning_trials(&spec.name, level)?
    } else {
        store.transaction(|tx| tx.resume_study(&key, level))?
    };
    let from_reports = !cx.objective.is_validation_loss();
    let records: Vec<TrialRecord> =
        recorded.iter().map(|t| to_trial_record(t, from_reports)).collect::<Result<_, _>>()?;
    let study_seed =
        spec.seed ^ content_key(&level).bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    let resumed = records.len();
    let mut study =
        Study::resume_from_spec(tune, study_seed, records).map_err(|e| crate::Error::BadInput(e.to_string()))?;
    if done {
        cx.progress.reused(1);
        let best = study
            .best_trial()
            .ok_or_else(|| crate::Error::Run(format!("tuning {level} recorded no complete trial")))?;
        return Ok(best.params.clone());
    }
    let started = Instant::now();
    let start = format!("{} trials of up to {} epochs", tune.trials, tune.max_epochs);
    let bar = cx.progress.job(format!("tune {level}"), tune.trials as u64, &start);
    if resumed > 0 {
        log(format!("tune {level}: resuming after {resumed} recorded trials"));
    }
    // Trials a crashed run left running are redone with their own parameters, so numbering stays as it was.
    let pending: Vec<(usize, BTreeMap<String, ParamValue>)> =
        study.trials().iter().filter(|t| t.result.is_none()).map(|t| (t.number, t.params.clone())).collect();
    let mut queue: std::collections::VecDeque<(usize, BTreeMap<String, ParamValue>)> = pending.into();
    while study.trials().iter().filter(|t| t.result.is_some()).count() < tune.trials {
        if interrupt::requested() {
            return Err(crate::Error::Interrupted);
        }
        let finished = study.trials().iter().filter(|t| t.result.is_some()).count();
        // Up to `tune.batch` trials at once (the sampler lies about the pending ones so they differ), the crashed
        // run's first.
        let mut batch: Vec<TrialToRun> = Vec::new();
        while batch.len() < tune.batch.max(1).min(tune.trials - finished) {
            match queue.pop_front() {
                Some(t) => batch.push(t),
                None => {
                    let t = study.ask().map_err(|e| crate::Error::Run(e.to_string()))?;
                    batch.push((t.number, t.params));
                }
            }
        }
        bar.set(finished as u64, format!("trials {}-{}/{}", finished + 1, finished + batch.len(), tune.trials));
        let groups = shared_architectures(batch);
        for (i, group) in groups.iter().enumerate() {
            if group.len() > 1 {
                let numbers: Vec<String> = group.iter().map(|t| t.0.to_string()).collect();
                log(format!("tune {level}: trials {} train as one ensemble", numbers.join(", ")));
            }
            // The later groups' trials go on record as running too: a stop during this group must not leave a gap
            // in the trial numbers (a group can hold trials 0 and 2 and the next one trial 1), which a resumed
            // study could not be rebuilt from.
            let waiting: Vec<TrialToRun> = groups[i + 1..].iter().flatten().cloned().collect();
            run_trials(cx, &key, level, &base, tune, &mut study, group, &waiting)?;
        }
    }
    let best =
        study.best_trial().cloned().ok_or_else(|| crate::Error::Run(format!("tuning {level}: every trial failed")))?;
    store.transaction(|tx| {
        let trials = tx.resume_study(&key, level)?;
        if let Some(t) = trials.iter().find(|t| t.record.number == best.number as i64) {
            tx.choose_trial(&key, level, HparamSource::Tuned, t.id)?;
        }
        tx.finish_job(&key, started.elapsed().as_secs_f64())
    })?;
    bar.finish(format!("done, best trial {} ({})", best.number, render_params(&best.params)));
    Ok(best.params)
}

/// A tuning trial to train: its number and parameters.
type TrialToRun = (usize, BTreeMap<String, ParamValue>);

/// Splits trials into groups that can train as one batched ensemble: equal parameters but for `learning_rate`,
/// which each member of an ensemble has its own of. Groups keep the trials' order.
fn shared_architectures(trials: Vec<TrialToRun>) -> Vec<Vec<TrialToRun>> {
    let mut groups: Vec<(BTreeMap<String, ParamValue>, Vec<TrialToRun>)> = Vec::new();
    for t in trials {
        let mut shape = t.1.clone();
        shape.remove("learning_rate");
        match groups.iter_mut().find(|(s, _)| *s == shape) {
            Some((_, g)) => g.push(t),
            None => groups.push((shape, vec![t])),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}

/// Trains tuning trials that share an architecture as one ensemble (one member each, with its own learning rate
/// and seed), reporting each member's epochs to the study's scheduler, which stops members one by one; then
/// records them all in one transaction, so that a crash leaves the whole group to redo. `waiting`, the trials of the
/// batch's later groups, are recorded as running beside them.
#[allow(clippy::too_many_arguments)]
fn run_trials(
    cx: &Context,
    key: &str,
    level: &str,
    base: &TrainSpec,
    tune: &TuneSpec,
    study: &mut Study,
    trials: &[TrialToRun],
    waiting: &[TrialToRun],
) -> Result<(), crate::Error> {
    struct Outcome<'a> {
        number: usize,
        params: &'a BTreeMap<String, ParamValue>,
        state: TrialState,
        epochs: Vec<EpochRecord>,
        objective: Option<f64>,
        pruned_at: Option<i64>,
        error: Option<String>,
        reports: Vec<TuningReport>,
    }
    let started = Instant::now();
    let record = |store: &mut Store, outcomes: &[Outcome]| {
        store.transaction(|tx| {
            for o in outcomes {
                let id = tx.put_tuning_trial(
                    key,
                    &TuningTrialRecord {
                        level: level.to_string(),
                        number: o.number as i64,
                        params: serde_json::to_value(o.params).unwrap_or_default(),
                        state: o.state,
                        epochs: o.epochs.len() as i64,
                        pruned_at: o.pruned_at,
                        objective: o.objective,
                        error: o.error.clone(),
                        seconds: Some(started.elapsed().as_secs_f64()),
                    },
                )?;
                tx.put_tuning_epochs(id, &o.epochs)?;
                tx.put_tuning_reports(id, &o.reports)?;
            }
            Ok::<(), crate::store::StoreError>(())
        })
    };
    let outcome = |number, params, state| Outcome {
        number,
        params,
        state,
        epochs: Vec::new(),
        objective: None,
        pruned_at: None,
        error: None,
        reports: Vec::new(),
    };
    let mut store = cx.store()?;
    record(
        &mut store,
        &trials.iter().chain(waiting).map(|(n, p)| outcome(*n, p, TrialState::Running)).collect::<Vec<_>>(),
    )?;
    // Parameters that do not make a training spec fail the trial alone.
    let mut members = Vec::new();
    let mut failed = Vec::new();
    for (number, params) in trials {
        match with_params(base, params) {
            Ok(t) => members.push((*number, params, TrainSpec { epochs: tune.max_epochs, seeds: 1, ..t })),
            Err(reason) => {
                study
                    .tell(*number, TrialResult::Failed(reason.clone()))
                    .map_err(|e| crate::Error::Run(e.to_string()))?;
                failed.push(Outcome { error: Some(reason), ..outcome(*number, params, TrialState::Failed) });
            }
        }
    }
    if members.is_empty() {
        return record(&mut store, &failed).map_err(Into::into);
    }
    let train_spec = members[0].2.clone();
    let rates: Vec<f64> = members.iter().map(|m| m.2.learning_rate).collect();
    let seeds: Vec<u64> = members.iter().map(|m| member_seed(cx.spec().seed, 10_000 + m.0)).collect();
    let prepared = crate::data::prepare(cx.spec(), &cx.plan.spec_dir, &cx.plan.results_dir)?;
    // An IAE objective costs a rollout or a control trial, so it is evaluated only where ASHA decides.
    let rungs = rung_epochs(tune);
    let mut pruned = vec![false; members.len()];
    let mut reports: Vec<Vec<TuningReport>> = vec![Vec::new(); members.len()];
    let mut failure: Option<crate::Error> = None;
    let evaluate = |network: &crate::model::Network, k: usize, spec: &TrainSpec| {
        cx.objective.evaluate(cx.spec(), &prepared, spec, network, k, seeds[k], cx.plan.device)
    };
    let mut observer = |r: &EpochReport| {
        let step = r.epoch + 1;
        let mut stop = vec![interrupt::requested(); r.records.len()];
        for (k, rec) in r.records.iter().enumerate() {
            let Some(rec) = rec else { continue };
            let v = if cx.objective.is_validation_loss() {
                rec.val_loss
            } else if rungs.contains(&step) && failure.is_none() {
                match evaluate(r.network, k - r.first, &members[k].2) {
                    Ok(v) => {
                        reports[k].push(TuningReport { step: step as i64, value: Some(v) });
                        v
                    }
                    Err(e) => {
                        failure = Some(e);
                        stop[k] = true;
                        continue;
                    }
                }
            } else {
                continue;
            };
            let prune = matches!(study.report(members[k].0, step, v), Ok(Decision::Prune));
            pruned[k] |= prune;
            stop[k] |= prune || failure.is_some();
        }
        stop
    };
    let trained = crate::model::train_members(
        &prepared.dataset,
        &train_spec,
        &seeds,
        &rates,
        cx.plan.device,
        &mut observer,
        crate::model::Engine::Auto,
    )
    .map_err(|e| crate::Error::Run(e.to_string()))?;
    if interrupt::requested() || matches!(failure, Some(crate::Error::Interrupted)) {
        // Left `running`: the next run redoes these trials with their own parameters.
        return Err(crate::Error::Interrupted);
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let mut outcomes = failed;
    for (k, (number, params, spec)) in members.iter().enumerate() {
        let m = &trained.members[k];
        let epochs: Vec<EpochRecord> = m.curve.iter().map(epoch_record).collect();
        let (state, result, pruned_at, error) = match &m.end {
            MemberEnd::Diverged { epoch, reason } => (
                TrialState::Failed,
                TrialResult::Failed(format!("diverged at epoch {epoch}: {reason}")),
                None,
                Some(reason.clone()),
            ),
            MemberEnd::Stopped { epoch } if pruned[k] => {
                let last = match reports[k].last() {
                    Some(r) => r.value.unwrap_or(f64::NAN),
                    None => m.curve.last().map_or(f64::NAN, |e| e.val_loss),
                };
                (TrialState::Pruned, TrialResult::Pruned(last), Some(*epoch as i64 + 1), None)
            }
            // The model a complete trial stands for is its best-epoch one, as downstream.
            _ if !cx.objective.is_validation_loss() => {
                (TrialState::Complete, TrialResult::Complete(evaluate(&trained.network, k, spec)?), None, None)
            }
            _ => (TrialState::Complete, TrialResult::Complete(m.best_val_loss), None, None),
        };
        let objective = match &result {
            TrialResult::Complete(v) | TrialResult::Pruned(v) => Some(*v),
            TrialResult::Failed(_) => None,
        };
        study.tell(*number, result).map_err(|e| crate::Error::Run(e.to_string()))?;
        outcomes.push(Outcome {
            number: *number,
            params,
            state,
            epochs,
            objective,
            pruned_at,
            error,
            reports: std::mem::take(&mut reports[k]),
        });
    }
    record(&mut store, &outcomes)?;
    Ok(())
}

/// The epochs after which ASHA judges a trial (its first report at or past each rung's milestone).
fn rung_epochs(tune: &TuneSpec) -> Vec<usize> {
    match &tune.scheduler {
        crate::spec::SchedulerSpec::Asha(a) => {
            crate::tune::Asha::new(a.grace_period, a.reduction_factor, tune.max_epochs)
                .map(|asha| asha.milestones().iter().map(|m| m.ceil() as usize).collect())
                .unwrap_or_default()
        }
        _ => Vec::new(),
    }
}

fn epoch_record(e: &crate::model::EpochRecord) -> EpochRecord {
    EpochRecord {
        epoch: e.epoch as i64,
        train_loss: e.train_loss,
        validation_loss: Some(e.val_loss),
        lr: e.lr,
        seconds: e.seconds,
    }
}

/// Rebuilds a study's trial from its database rows; its reports to the scheduler are its validation losses, or
/// (`from_reports`, for the IAE objectives) the values recorded in `tuning_reports`.
fn to_trial_record(t: &crate::store::RecordedTrial, from_reports: bool) -> Result<TrialRecord, crate::Error> {
    let r = &t.record;
    let params: BTreeMap<String, ParamValue> = serde_json::from_value(r.params.clone())
        .map_err(|e| crate::Error::Run(format!("read tuning trial {} of `{}`: {e}", r.number, r.level)))?;
    let intermediate = if from_reports {
        t.reports.iter().map(|p| Intermediate { step: p.step as usize, value: p.value.unwrap_or(f64::NAN) }).collect()
    } else {
        // Only the epochs the scheduler heard of: the one where a member's loss stopped being finite is kept in
        // its curve but was never reported, and replaying it would change the rungs the resumed study decides on.
        t.epochs
            .iter()
            .filter_map(|e| {
                let value = e.validation_loss.filter(|v| v.is_finite() && e.train_loss.is_finite())?;
                Some(Intermediate { step: e.epoch as usize + 1, value })
            })
            .collect()
    };
    let result = match r.state {
        TrialState::Running => None,
        TrialState::Complete => Some(TrialResult::Complete(r.objective.unwrap_or(f64::NAN))),
        TrialState::Pruned => Some(TrialResult::Pruned(r.objective.unwrap_or(f64::NAN))),
        TrialState::Failed => Some(TrialResult::Failed(r.error.clone().unwrap_or_default())),
    };
    Ok(TrialRecord { number: r.number as usize, params, intermediate, result })
}

/// What a train job left.
pub struct TrainOutcome {
    pub reused: bool,
    /// The train job's key.
    pub key: String,
    pub model_jobs: Vec<String>,
}

#[derive(Serialize)]
struct TrainKey<'a> {
    format: u32,
    experiment: &'a str,
    dataset: &'a str,
    level: &'a str,
    source: &'a str,
    train: &'a TrainSpec,
    seed: u64,
}

/// Trains one configuration's seeds and records every model.
fn train_job(
    cx: &Context,
    p: &Prepared,
    c: &Configuration,
    tuned: &BTreeMap<String, BTreeMap<String, ParamValue>>,
) -> Result<TrainOutcome, crate::Error> {
    let spec = cx.spec();
    let base = level_train(spec, c.value.as_ref())?;
    let params = match c.source {
        Source::Tuned => tuned.get(&c.level).cloned().ok_or_else(|| crate::Error::Run("its tuning failed".into()))?,
        Source::Uniform => match spec.study.as_ref().and_then(|s| s.uniform_from.as_ref().map(|f| (s, f))) {
            Some((study, from)) => {
                let from_level = format!("{}={from}", study.factor);
                let mut p = tuned
                    .get(&from_level)
                    .cloned()
                    .ok_or_else(|| crate::Error::Run(format!("tuning {from_level} failed")))?;
                // The uniform set never overrides the factor itself.
                p.remove(&study.factor);
                p
            }
            None => BTreeMap::new(),
        },
    };
    let train_spec = with_params(&base, &params).map_err(crate::Error::BadInput)?;
    let source = source_name(c.source);
    let key = format!(
        "train/{}",
        content_key(&TrainKey {
            format: JOB_FORMAT,
            experiment: &spec.name,
            dataset: &p.dataset.meta.key,
            level: &c.level,
            source,
            train: &train_spec,
            seed: spec.seed,
        })
    );
    let model_jobs: Vec<String> = (0..train_spec.seeds).map(|k| format!("{key}/seed-{k:02}")).collect();
    let mut store = cx.store()?;
    if cx.reusable(&mut store, &key, StageKind::Train)? {
        cx.progress.reused(1);
        return Ok(TrainOutcome { reused: true, key, model_jobs });
    }
    store.begin_job(&key, JobKind::Train, cx.run)?;
    let epochs = train_spec.epochs;
    let start = format!("{} seeds × {epochs} epochs", train_spec.seeds);
    let bar = cx.progress.job(format!("train {}/{source}", c.level), epochs as u64, &start);
    let result = {
        let mut observer = epoch_observer(&bar, epochs);
        train_configuration(spec, p, &train_spec, &cx.plan.results_dir, cx.plan.device, &mut observer)
    };
    let report: TrainingReport = super::control_jobs::or_fail(&mut store, &key, result)?;
    for job in &model_jobs {
        if store.job_state(job)? != Some(JobState::Done) {
            store.begin_job(job, JobKind::Train, cx.run)?;
        }
    }
    let hparams = serde_json::to_value(&train_spec).unwrap_or_default();
    let hsource = match c.source {
        Source::Tuned => HparamSource::Tuned,
        Source::Uniform => HparamSource::Uniform,
    };
    store.transaction(|tx| {
        for (o, job) in report.seeds.iter().zip(&model_jobs) {
            let checkpoint = std::fs::read(&o.checkpoint).unwrap_or_default();
            let (state, error) = match &o.end {
                MemberEnd::Diverged { epoch, reason } => {
                    (ModelState::Diverged, Some(format!("diverged at epoch {epoch}: {reason}")))
                }
                _ => (ModelState::Ok, None),
            };
            tx.put_model(
                job,
                &ModelRecord {
                    level: c.level.clone(),
                    hparam_source: hsource,
                    hparams: hparams.clone(),
                    seed: o.seed as i64,
                    dataset_key: Some(p.dataset.meta.key.clone()),
                    epochs: o.curve.len() as i64,
                    best_validation_loss: o.best_val_loss.is_finite().then_some(o.best_val_loss),
                    best_epoch: o.best_epoch.map(|e| e as i64),
                    checkpoint_path: Some(o.checkpoint.display().to_string()),
                    checkpoint_sha256: Some(sha256_hex(&checkpoint)),
                    state,
                    error,
                    seconds: Some(report.seconds),
                },
            )?;
            tx.put_training_epochs(job, &o.curve.iter().map(epoch_record).collect::<Vec<_>>())?;
            tx.finish_job(job, report.seconds)?;
        }
        tx.finish_job(&key, report.seconds)
    })?;
    bar.finish(format!("done in {:.1} s", report.seconds));
    Ok(TrainOutcome { reused: false, key, model_jobs })
}

#[derive(Serialize)]
struct ValidateKey<'a> {
    format: u32,
    train_job: &'a str,
    plant: &'a crate::spec::PlantSpec,
    data: &'a crate::spec::DataSpec,
    validate: &'a crate::spec::ValidateSpec,
    seed: u64,
}

/// Validates a configuration's models open-loop (paper Fig. 8) and records each model's IAE and rollout; true when
/// the job was already done. Recorded data has nothing to compare with, so it is skipped (None).
fn validate_job(cx: &Context, c: &Configuration, trained: &TrainOutcome) -> Result<Option<bool>, crate::Error> {
    let spec = cx.spec();
    if !matches!(spec.data, crate::spec::DataSpec::Simulate(_)) {
        return Ok(None);
    }
    let key = format!(
        "validate/{}",
        content_key(&ValidateKey {
            format: JOB_FORMAT,
            train_job: &trained.key,
            plant: &spec.plant,
            data: &spec.data,
            validate: &spec.validate,
            seed: spec.seed,
        })
    );
    let mut store = cx.store()?;
    if cx.reusable(&mut store, &key, StageKind::Validate)? {
        cx.progress.reused(1);
        return Ok(Some(true));
    }
    let mut models = Vec::new();
    for job in &trained.model_jobs {
        if let Some(path) = store.model(job)?.and_then(|m| m.checkpoint_path) {
            models.push((job.clone(), PathBuf::from(path)));
        }
    }
    store.begin_job(&key, JobKind::Validate, cx.run)?;
    let name = format!("validate {}/{}", c.level, source_name(c.source));
    let bar = cx.progress.job(name, 1, &format!("{} models over {} steps", models.len(), spec.validate.steps));
    let started = Instant::now();
    let paths: Vec<PathBuf> = models.iter().map(|m| m.1.clone()).collect();
    let result = super::training::validate_checkpoints(spec, &paths, cx.plan.device);
    let outcomes = super::control_jobs::or_fail(&mut store, &key, result)?.unwrap_or_default();
    let seconds = started.elapsed().as_secs_f64();
    store.transaction(|tx| {
        for ((model_job, _), ol) in models.iter().zip(&outcomes) {
            tx.put_open_loop(
                &key,
                &OpenLoopRecord {
                    model_job: model_job.clone(),
                    horizon_steps: spec.validate.steps as i64,
                    iae_per_state: ol.iae.clone(),
                    total_iae: ol.total,
                },
            )?;
            let name = crate::figures::trajectory::open_loop_prediction_of(model_job);
            tx.put_trajectory(&key, &crate::store::Trajectory { name, ..ol.prediction.clone() })?;
        }
        if let Some(ol) = outcomes.first() {
            tx.put_trajectory(&key, &ol.truth)?;
        }
        tx.finish_job(&key, seconds)
    })?;
    let best = outcomes.iter().map(|o| o.total).fold(f64::INFINITY, f64::min);
    bar.finish(format!("best open-loop IAE {best:.3}, in {seconds:.1} s"));
    Ok(Some(false))
}

/// The observer of a train job's epochs: shows the epoch and the members' mean validation loss on `bar`, and stops
/// every member once Ctrl-C asked for it.
fn epoch_observer(bar: &super::progress::JobBar, epochs: usize) -> impl FnMut(&EpochReport) -> Vec<bool> + '_ {
    let mut calls = 0;
    move |r: &EpochReport| {
        calls += 1;
        // Members train in groups on the CPU, each group through all epochs: the line gets longer for each.
        if calls > epochs && r.epoch == 0 {
            bar.extend(epochs as u64);
        }
        bar.set(calls as u64, epoch_line(r, epochs));
        vec![interrupt::requested(); r.records.len()]
    }
}

/// The progress line of an epoch: the mean validation loss of the members it reports, to four significant digits
/// (losses near 1e-5 are common and must not read as 0).
fn epoch_line(r: &EpochReport, epochs: usize) -> String {
    let live: Vec<(usize, f64)> =
        r.records.iter().enumerate().filter_map(|(k, e)| e.as_ref().map(|e| (k, e.val_loss))).collect();
    let finite: Vec<f64> = live.iter().map(|&(_, v)| v).filter(|v| v.is_finite()).collect();
    let mean = finite.iter().sum::<f64>() / finite.len().max(1) as f64;
    let members = match (live.first(), live.last()) {
        (Some(first), Some(last)) if live.len() < r.records.len() => format!(" seeds {}-{}", first.0, last.0),
        _ => String::new(),
    };
    format!("epoch {}/{epochs}{members} val {}", r.epoch + 1, crate::numbers::significant(mean, 4))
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

/// Renders the figures the spec lists, from the database alone (as `moldy figures` would).
fn figures_stage(plan: &Plan, db: &Path, failures: &mut Vec<String>) -> StageOutcome {
    use crate::figures::{render_figures, FigureKind};
    let which: Vec<FigureKind> = plan.spec.figures.iter().filter_map(|f| f.parse().ok()).collect();
    if which.is_empty() {
        return StageOutcome::Done("none listed under `figures:`".into());
    }
    let out = plan.results_dir.join("figures").join(&plan.spec.name);
    match render_figures(db, &plan.spec.name, &out, &which) {
        Ok(r) => {
            for n in &r.notes {
                log(format!("figures: {}: {}", n.figure, n.message));
            }
            StageOutcome::Done(format!("{} drawn, {} skipped, in {}", r.rendered.len(), r.skipped.len(), out.display()))
        }
        Err(e) => {
            failures.push(format!("figures: {e}"));
            StageOutcome::Failed(e.to_string())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{RecordedTrial, TrialId, TuningTrialRecord};

    #[test]
    fn the_progress_line_shows_small_losses_in_significant_digits() {
        use crate::model::{EpochRecord, Network};
        let net = Network::new(
            &[2, 4, 1],
            crate::spec::Activation::Relu,
            0.0,
            crate::spec::Init::XavierUniform,
            &[1, 2],
            tch::Device::Cpu,
        );
        let record = |val_loss| Some(EpochRecord { epoch: 4, train_loss: 1.0, val_loss, lr: 1e-3, seconds: 0.1 });
        let records = [record(1.2e-5), record(1.6e-5)];
        let line = epoch_line(&EpochReport { epoch: 4, records: &records, network: &net, first: 0 }, 10);
        assert_eq!(line, "epoch 5/10 val 1.400e-5");
    }

    #[test]
    fn a_resumed_trial_replays_only_the_epochs_it_reported() {
        let epoch = |epoch, train_loss, validation_loss| EpochRecord {
            epoch,
            train_loss,
            validation_loss,
            lr: 1e-3,
            seconds: 0.1,
        };
        let trial = RecordedTrial {
            id: TrialId(1),
            record: TuningTrialRecord {
                level: "loss=mse".into(),
                number: 0,
                params: serde_json::json!({}),
                state: TrialState::Failed,
                epochs: 4,
                pruned_at: None,
                objective: None,
                error: Some("diverged".into()),
                seconds: None,
            },
            // Epoch 2's validation loss and epoch 3's training loss diverged: the trainer reported neither.
            epochs: vec![
                epoch(0, 0.5, Some(0.4)),
                epoch(1, 0.3, Some(0.2)),
                epoch(2, 0.3, Some(f64::INFINITY)),
                epoch(3, f64::NAN, Some(0.2)),
            ],
            reports: vec![],
        };
        let record = to_trial_record(&trial, false).unwrap();
        let steps: Vec<(usize, f64)> = record.intermediate.iter().map(|i| (i.step, i.value)).collect();
        assert_eq!(steps, [(1, 0.4), (2, 0.2)]);
        assert!(matches!(record.result, Some(TrialResult::Failed(_))));
    }
}
