//! `moldy run --dry-run`: the jobs a run would do, which of them the database holds done, and the CPU-hours the
//! pending ones would take.
//!
//! Nothing is written: the dataset is read or built in memory (as a run does before it writes anything), the
//! database is opened read-only and only when it exists, and the per-unit costs are measured on in-memory data in a
//! few seconds: a short training of the spec's network shapes on a slice of its own dataset (the trainer the
//! pipeline runs), and a few NEMPC steps of its control settings on its plant. Where the database recorded timings
//! of this experiment with the same settings, those are used instead, and the output says which is which.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use crate::data::{Dataset, Pending, Prepared, Split};
use crate::model::{EpochReport, LearnedModel, MemberResult, Network};
use crate::pipeline::jobs::{configurations, level_train, source_name, Params};
use crate::pipeline::plan::{Plan, StageKind};
use crate::pipeline::stages;
use crate::pipeline::work::control_task::{control_seed, nempc_seeds, nempc_trials, Task};
use crate::spec::{
    ExecutorSpec, ExperimentSpec, ModelSelection, Objective, ParamSpec, SchedulerSpec, Source, TrainSpec, TuneSpec,
};
use crate::store::{JobState, Store, StoreError};
use crate::tune::{Asha, Decision, ParamValue, Scheduler};
use crate::util::numbers::significant;

/// Lines of the report are wrapped to this width.
const WIDTH: usize = 80;
/// The table's columns before the pending work: stage, jobs, done, pending, CPU-hours.
const TABLE_PREFIX: usize = 40;
/// A measured training sees this many batches per epoch: enough to time steps, not the spec's whole dataset.
const MEASURE_BATCHES: usize = 2;
/// Epochs of a measured training at most; the first is not timed (allocation, first-touch page faults).
const MEASURE_EPOCHS: usize = 4;
/// A measured training stops after its second epoch once it has taken this long.
const TRAIN_BUDGET_S: f64 = 0.4;
/// Trials in lock-step when NEMPC is measured (more are scaled from it).
const MEASURE_TRIALS: usize = 4;
/// Control steps of a measured NEMPC trial at most, and the seconds after which it stops (3 steps at least).
const MEASURE_STEPS: usize = 8;
const NEMPC_BUDGET_S: f64 = 1.0;
/// The PID baseline is tuned and run on a cut of this many steps of the task, then scaled.
const PID_STEPS: usize = 50;
/// Open-loop steps of the measured validation rollout at most.
const VALIDATE_STEPS: usize = 200;
/// Repetitions of the simulated ASHA study (each with its own trial qualities).
const ASHA_REPEATS: u64 = 16;

/// The dry run's report.
pub fn dry_run(plan: &Plan) -> Result<String, crate::Error> {
    // The same refusals as a run, before anything is read or measured.
    crate::pipeline::plan::check_results_dir(&plan.results_dir)?;
    Store::check_existing(&plan.database)?;
    let spec = &plan.spec;
    let started = Instant::now();
    let pending =
        crate::data::prepare_dataset(spec, &plan.spec_dir, &plan.results_dir, plan.redoes(StageKind::Dataset))?;
    let dataset_seconds = started.elapsed().as_secs_f64();
    let cached = matches!(pending, Pending::Cached(_));
    let dataset = pending.dataset();
    // Models to fine-tune from are checked as a run checks them (this only reads).
    let start =
        crate::pipeline::work::training::check_start_from(&spec.train, &plan.spec_dir, &plan.database, &dataset.meta)?;
    let recorded = read_database(plan, dataset, &start.sha256)?;
    let layout = Layout::new(plan, dataset, &recorded)?;
    let machine = Machine::of(plan);
    let measured_at = Instant::now();
    let costs = Costs::measure(plan, dataset, &layout, &recorded, &machine)?;
    let measure_seconds = measured_at.elapsed().as_secs_f64();
    Ok(render(plan, dataset, cached, dataset_seconds, &recorded, &layout, &costs, &machine, measure_seconds))
}

/// Where the jobs run: workers at once, and the threads each job computes on.
struct Machine {
    workers: usize,
    /// Threads of one job (Slurm: `cpus_per_task`); CPU-hours are worker-seconds times this.
    threads: usize,
    /// Threads the measurements here ran on (a Slurm job's, capped at this machine's cores).
    measured_threads: usize,
    cores: usize,
}

impl Machine {
    fn of(plan: &Plan) -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        match &plan.spec.resources.executor {
            ExecutorSpec::Slurm(s) => {
                let threads = s.cpus_per_task.max(1);
                Self { workers: plan.workers, threads, measured_threads: threads.min(cores), cores }
            }
            ExecutorSpec::Local(_) => {
                Self { workers: plan.workers, threads: plan.threads, measured_threads: plan.threads, cores }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// What the database holds.

/// A configuration as the database names it: (level, hyperparameter source).
type ConfigName = (String, String);

/// What the results database says about this experiment: which jobs are done, and the timings it recorded.
#[derive(Default)]
struct Recorded {
    /// One line on the database for the header.
    summary: String,
    dataset_done: bool,
    /// Keys of the baseline jobs done.
    baselines_done: BTreeSet<String>,
    /// Levels whose tuning job is done.
    tuned_levels: BTreeSet<String>,
    /// Configurations of this dataset with a done train job, validation at this spec's steps, and NEMPC trials with
    /// this spec's control settings.
    trained: BTreeSet<ConfigName>,
    validated: BTreeSet<ConfigName>,
    controlled: BTreeSet<ConfigName>,
    /// Each tuned level's chosen hyperparameters.
    chosen: BTreeMap<String, Params>,
    /// The latest recorded run of this experiment had another spec.
    other_spec: bool,
    /// Seconds per member-sample-epoch of recorded trainings, by network shape.
    train_costs: Vec<(Shape, f64)>,
    /// Mean seconds per trial-epoch of recorded tuning trials, and how many trials.
    tune_cost: Option<(f64, usize)>,
    /// Median solve seconds per control step per lock-step trial of recorded NEMPC trials with these settings, and
    /// how many trials.
    nempc_cost: Option<(f64, usize)>,
    /// Median solve seconds per step of the recorded analytical baseline with these settings.
    analytical_cost: Option<f64>,
}

/// Reads what the database holds of this experiment; a missing database means nothing is done.
fn read_database(plan: &Plan, dataset: &Dataset, start: &[String]) -> Result<Recorded, crate::Error> {
    let file = &plan.database;
    if !file.is_file() {
        let summary = format!("{} does not exist: no job is done", file.display());
        return Ok(Recorded { summary, ..Recorded::default() });
    }
    let store = match Store::open_read_only(file) {
        Ok(store) => store,
        Err(StoreError::TooOld { found, supported, .. }) => {
            let summary = format!(
                "{} has schema version {found} (this build: {supported}; a run migrates it first): not read, so \
                 no job counts as done",
                file.display()
            );
            return Ok(Recorded { summary, ..Recorded::default() });
        }
        Err(StoreError::Empty { .. }) => {
            let summary = format!("{} holds no results yet: no job is done", file.display());
            return Ok(Recorded { summary, ..Recorded::default() });
        }
        Err(e) => return Err(e.into()),
    };
    let spec = &plan.spec;
    let Some(id) = store.find_experiment(&spec.name)? else {
        let summary = format!("{} (read-only) has no experiment `{}`: no job is done", file.display(), spec.name);
        return Ok(Recorded { summary, ..Recorded::default() });
    };
    let done = |key: &str| -> Result<bool, crate::Error> { Ok(store.job_state(key)? == Some(JobState::Done)) };
    let mut r = Recorded {
        summary: format!("{} (opened read-only)", file.display()),
        dataset_done: done(&format!("dataset/{}", dataset.meta.key))?,
        ..Recorded::default()
    };
    for name in stages::control::baselines(spec) {
        let key = stages::control::baseline_key(spec, name);
        if done(&key)? {
            r.baselines_done.insert(key);
        }
    }
    // Done is what the stages' own keys say: a tuning level by its key, a configuration's jobs by the keys its
    // tuned hyperparameters (from the recorded study, as the tune stage rebuilds it) and its models give.
    let configs = configurations(spec);
    let from_reports =
        !crate::pipeline::work::objective::TrialObjective::new(spec, &plan.spec_dir)?.is_validation_loss();
    for (level, value) in stages::tune::tune_levels(spec, &configs) {
        let Some(tune) = spec.tune.as_ref() else { continue };
        let base = level_train(spec, value.as_ref())?;
        if !done(&stages::tune::tune_key(spec, tune, &dataset.meta.key, &level, &base))? {
            continue;
        }
        let trials = store.tuning_trials(&spec.name, &level)?;
        let study = stages::tune::recorded_study(spec, tune, &level, &trials, from_reports, file)?;
        if let Ok(params) = stages::tune::best_params(&study, &level) {
            r.chosen.insert(level.clone(), params);
        }
        r.tuned_levels.insert(level);
    }
    let steps = crate::pipeline::work::training::open_loop_steps(spec, dataset);
    for c in &configs {
        let name: ConfigName = (c.level.clone(), source_name(c.source).to_string());
        // A configuration whose tuning is not done has no key yet.
        let Ok((key, train)) = stages::train::train_key(spec, &dataset.meta.key, c, &r.chosen, start) else { continue };
        if !done(&key)? {
            continue;
        }
        r.trained.insert(name.clone());
        if done(&stages::validate::validate_key(spec, &key))? {
            r.validated.insert(name.clone());
        }
        let model_jobs = stages::train::model_jobs(&key, train.seeds);
        let models: Vec<String> =
            stages::control::chosen_models(spec, &store, &model_jobs, steps)?.into_iter().map(|m| m.0).collect();
        if done(&stages::control::control_key(spec, &models))? {
            r.controlled.insert(name);
        }
    }
    let nempc = serde_json::to_value(&spec.control.nempc).unwrap_or_default();
    // A trial's settings are the NEMPC settings plus how many trials shared its solves.
    let same_settings = |settings: &str| stages::control::lockstep_of(settings, &nempc);
    r.other_spec = store.latest_spec_hash(id)?.is_some_and(|h| h != crate::util::hash::content_key(&spec.computed()));

    // Timings. A train job's `seconds` (on each of its models) is the whole ensemble's training.
    for t in store.train_timings(id)? {
        let Ok(train) = serde_json::from_str::<TrainSpec>(&t.hparams) else { continue };
        if t.epochs > 0 && t.train_rows > 0 {
            r.train_costs.push((Shape::of(&train), t.seconds / (t.epochs * t.train_rows) as f64));
        }
    }
    let per_epoch: Vec<f64> = store
        .tuning_trial_timings(id)?
        .iter()
        .filter_map(|t| Some(t.seconds? / t.epochs as f64))
        .filter(|s| s.is_finite() && *s > 0.0)
        .collect();
    if !per_epoch.is_empty() {
        r.tune_cost = Some((crate::stats::mean(&per_epoch), per_epoch.len()));
    }
    let solves = |controller: &str| -> Result<Vec<f64>, crate::Error> {
        Ok(store
            .solve_timings(id, controller)?
            .iter()
            .filter_map(|t| Some(t.solve_p50 / same_settings(&t.settings)? as f64))
            .collect())
    };
    let nempc_solves = solves("nempc")?;
    r.nempc_cost = median(&nempc_solves).map(|m| (m, nempc_solves.len()));
    r.analytical_cost = median(&solves("analytical")?);
    Ok(r)
}

/// The median of the finite values; `None` without any.
fn median(values: &[f64]) -> Option<f64> {
    let finite: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    (!finite.is_empty()).then(|| crate::stats::median(&finite))
}

// ---------------------------------------------------------------------------------------------------------------
// The jobs.

/// The part of a network's shape that sets what an epoch or a rollout costs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
struct Shape {
    hidden: usize,
    /// Hidden layers after the first (`extra_hidden_layers`).
    extra: usize,
    batch: usize,
}

impl Shape {
    fn of(t: &TrainSpec) -> Self {
        Self { hidden: t.hidden_nodes, extra: t.extra_hidden_layers, batch: t.batch_size }
    }

    /// Multiply-adds of one member's forward pass of one sample.
    fn macs(&self, inputs: usize, outputs: usize) -> f64 {
        let h = self.hidden as f64;
        inputs as f64 * h + self.extra as f64 * h * h + h * outputs as f64
    }

    /// `12→256×2→8`, batch 512.
    fn describe(&self, inputs: usize, outputs: usize) -> String {
        let layers = if self.extra == 0 { String::new() } else { format!("×{}", self.extra + 1) };
        format!("{inputs}→{}{layers}→{outputs} batch {}", self.hidden, self.batch)
    }

    fn apply(&self, t: &TrainSpec) -> TrainSpec {
        TrainSpec { hidden_nodes: self.hidden, extra_hidden_layers: self.extra, batch_size: self.batch, ..t.clone() }
    }
}

/// A study level that needs tuning.
struct LevelJob {
    level: String,
    done: bool,
}

/// One configuration's train, validate and control jobs.
struct ConfigJob {
    /// Its training options as far as they are known before tuning ends.
    train: TrainSpec,
    /// False when its shape comes from a tuning study that has not chosen yet.
    shape_known: bool,
    trained: bool,
    validated: bool,
    controlled: bool,
    /// NEMPC trials in lock-step: its models, all or the top k.
    control_models: usize,
}

/// The jobs of the run, and which are done.
struct Layout {
    dataset_done: bool,
    train_rows: usize,
    validation_rows: usize,
    levels: Vec<LevelJob>,
    configs: Vec<ConfigJob>,
    /// Why there is no open-loop validation, when there is none.
    no_validation: Option<&'static str>,
    /// Why there is no control stage, when there is none.
    no_control: Option<String>,
    validate_steps: usize,
    control_steps: usize,
    /// (name, done) of each baseline.
    baselines: Vec<(&'static str, bool)>,
    /// The search space's shapes: every (hidden nodes, extra layers) value with its probability, for tuning's mean.
    space: Vec<(Shape, f64)>,
    /// The epochs a tuning trial trains, when the spec tunes (ASHA simulated once, for the table and its notes).
    tune_epochs: Option<TuneEpochs>,
}

impl Layout {
    fn new(plan: &Plan, dataset: &Dataset, recorded: &Recorded) -> Result<Self, crate::Error> {
        let spec = &plan.spec;
        let redo = |stage| plan.redoes(stage);
        // Every later key holds the dataset's: a dataset not yet recorded makes every tune, train, validate and
        // control job new.
        let dataset_done = recorded.dataset_done && !redo(StageKind::Dataset);
        let configs = configurations(spec);
        let levels: Vec<LevelJob> = stages::tune::tune_levels(spec, &configs)
            .into_iter()
            .map(|(level, _)| LevelJob {
                done: dataset_done && !redo(StageKind::Tune) && recorded.tuned_levels.contains(&level),
                level,
            })
            .collect();
        let space = spec.tune.as_ref().map_or_else(Vec::new, |t| space_shapes(t, &spec.train));
        let shape_searched = space.len() > 1;
        let no_validation = (!crate::pipeline::work::training::has_open_loop_truth(spec, dataset))
            .then_some(crate::pipeline::work::training::NO_OPEN_LOOP_TRUTH);
        let no_control = spec.plant.no_simulator();
        let mut jobs = Vec::new();
        for c in configs {
            let base = level_train(spec, c.value.as_ref())?;
            let tuned_from = match (c.source, &spec.study) {
                (Source::Tuned, _) => Some(c.level.clone()),
                (Source::Uniform, Some(study)) => study.uniform_from.as_ref().map(|f| format!("{}={f}", study.factor)),
                (Source::Uniform, None) => None,
            };
            // The train stage's own options: missing while the tuning they need has chosen nothing yet.
            let (train, shape_known) =
                match stages::train::train_key(spec, &dataset.meta.key, &c, &recorded.chosen, &[]) {
                    Ok((_, train)) => (train, true),
                    Err(crate::Error::Missing(_)) => (base, !shape_searched),
                    Err(e) => return Err(e),
                };
            let name = (c.level.clone(), source_name(c.source).to_string());
            let tune_done = tuned_from.as_ref().is_none_or(|l| levels.iter().any(|j| &j.level == l && j.done));
            let trained = dataset_done && tune_done && !redo(StageKind::Train) && recorded.trained.contains(&name);
            let validated = trained && !redo(StageKind::Validate) && recorded.validated.contains(&name);
            let controlled = trained && !redo(StageKind::Control) && recorded.controlled.contains(&name);
            let control_models = match &spec.control.models {
                ModelSelection::TopK(t) => t.k.min(train.seeds),
                ModelSelection::All(_) => train.seeds,
            };
            jobs.push(ConfigJob { train, shape_known, trained, validated, controlled, control_models });
        }
        let baselines = stages::control::baselines(spec)
            .into_iter()
            .map(|name| {
                let key = stages::control::baseline_key(spec, name);
                (name, !redo(StageKind::Control) && recorded.baselines_done.contains(&key))
            })
            .collect();
        Ok(Self {
            dataset_done,
            train_rows: dataset.train.inputs.rows,
            validation_rows: dataset.validation.inputs.rows,
            levels,
            configs: jobs,
            no_validation,
            no_control,
            validate_steps: crate::pipeline::work::training::open_loop_steps(spec, dataset),
            control_steps: spec.control.steps(),
            baselines,
            space,
            tune_epochs: spec.tune.as_ref().map(tune_epochs),
        })
    }

    fn pending_levels(&self) -> usize {
        self.levels.iter().filter(|l| !l.done).count()
    }

    /// Member-sample-epochs of the pending trainings.
    fn train_units(&self) -> f64 {
        let rows = self.train_rows as f64;
        self.configs.iter().filter(|c| !c.trained).map(|c| (c.train.seeds * c.train.epochs) as f64 * rows).sum()
    }

    /// Model-steps of the pending validations.
    fn validate_units(&self) -> f64 {
        if self.no_validation.is_some() {
            return 0.0;
        }
        let steps = self.validate_steps as f64;
        self.configs.iter().filter(|c| !c.validated).map(|c| c.train.seeds as f64 * steps).sum()
    }

    /// NEMPC trial-steps of the pending control jobs (baselines apart).
    fn control_units(&self) -> f64 {
        if self.no_control.is_some() {
            return 0.0;
        }
        let steps = self.control_steps as f64;
        self.configs.iter().filter(|c| !c.controlled).map(|c| c.control_models as f64 * steps).sum()
    }
}

/// The search space's (hidden nodes, extra layers) pairs with their probabilities, drawing each parameter uniformly
/// over its values (the train section's value when the space does not search it); the batch size stays the train
/// section's.
fn space_shapes(tune: &TuneSpec, train: &TrainSpec) -> Vec<(Shape, f64)> {
    let values = |name: &str, fallback: usize| -> Vec<usize> {
        let whole = |v: &ParamValue| v.as_f64().filter(|x| *x >= 0.0 && x.fract() == 0.0).map(|x| x as usize);
        let v: Vec<usize> = match tune.space.get(name) {
            Some(ParamSpec::Choice(c)) => c.values.iter().filter_map(whole).collect(),
            Some(ParamSpec::Int(i)) if i.low <= i.high && i.low >= 0 => (i.low as usize..=i.high as usize).collect(),
            Some(ParamSpec::Fixed(f)) => whole(&f.value).into_iter().collect(),
            _ => Vec::new(),
        };
        if v.is_empty() {
            vec![fallback]
        } else {
            v
        }
    };
    let hidden = values("hidden_nodes", train.hidden_nodes);
    let extra = values("extra_hidden_layers", train.extra_hidden_layers);
    let p = 1.0 / (hidden.len() * extra.len()) as f64;
    let mut shapes = Vec::new();
    for &h in &hidden {
        for &e in &extra {
            shapes.push((Shape { hidden: h, extra: e, batch: train.batch_size }, p));
        }
    }
    shapes
}

/// Expected epochs of a trial under successive halving: every trial trains to the first rung, and a fraction
/// η^-(k+1) of them goes on past rung k (so η^-k reach rung k), up to `max_epochs`.
fn halving_epochs(rungs: &[usize], eta: f64, max_epochs: usize) -> f64 {
    let Some(&first) = rungs.first() else { return max_epochs as f64 };
    let mut epochs = first as f64;
    for (k, &rung) in rungs.iter().enumerate() {
        let next = rungs.get(k + 1).copied().unwrap_or(max_epochs);
        epochs += eta.powi(-(k as i32 + 1)) * next.saturating_sub(rung) as f64;
    }
    epochs
}

/// Mean epochs per trial of `trials` trials run one after another through the real ASHA scheduler, each trial of
/// a quality drawn uniformly and its loss at every rung that quality (learning curves that never cross). Unlike
/// the asymptotic fraction, it counts that the first trials at a rung always go on.
fn simulated_epochs(grace: usize, eta: f64, max_epochs: usize, trials: usize) -> f64 {
    let rungs = crate::pipeline::work::trials::asha_rungs(grace, eta, max_epochs);
    if trials == 0 {
        return 0.0;
    }
    let mut total = 0usize;
    for repeat in 0..ASHA_REPEATS {
        let Ok(mut asha) = Asha::new(grace, eta, max_epochs) else { return max_epochs as f64 };
        let mut rng = crate::util::rng::Rng::new(0x0a5a).fork(repeat);
        for trial in 0..trials {
            let quality = rng.uniform();
            let stopped = rungs.iter().find(|&&step| asha.on_report(trial, step, quality) == Decision::Prune);
            total += stopped.copied().unwrap_or(max_epochs);
        }
    }
    total as f64 / (ASHA_REPEATS as usize * trials) as f64
}

/// What the tuning of one level costs in epochs per trial, and how that was worked out.
struct TuneEpochs {
    /// The epochs per trial the estimate uses.
    used: f64,
    /// The assumption, for the report.
    note: String,
    max_epochs: usize,
}

fn tune_epochs(tune: &TuneSpec) -> TuneEpochs {
    let max = tune.max_epochs;
    match &tune.scheduler {
        SchedulerSpec::Asha(a) => {
            let rungs = crate::pipeline::work::trials::asha_rungs(a.grace_period, a.reduction_factor, max);
            let halving = halving_epochs(&rungs, a.reduction_factor, max);
            let simulated = simulated_epochs(a.grace_period, a.reduction_factor, max, tune.trials);
            let list: Vec<String> = rungs.iter().map(usize::to_string).collect();
            let note = format!(
                "tune: ASHA grace {}, η {}, max {max} epochs, rungs at {}: successive halving (a fraction η^-k \
                 of trials reaching rung k) gives {} epochs per trial; the real scheduler over {} trials of i.i.d. \
                 quality (curves that never cross; the first trials at a rung always go on) gives {} (used); \
                 TPE's later, better trials go on more often than i.i.d. ones",
                a.grace_period,
                a.reduction_factor,
                if list.is_empty() { "none".to_string() } else { list.join(", ") },
                significant(halving, 3),
                tune.trials,
                significant(simulated, 3),
            );
            TuneEpochs { used: simulated, note, max_epochs: max }
        }
        SchedulerSpec::None(_) => TuneEpochs {
            used: max as f64,
            note: format!("tune: no scheduler, every trial trains its {max} epochs"),
            max_epochs: max,
        },
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The per-unit costs.

/// Where a cost came from.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Origin {
    Measured,
    Recorded,
}

impl Origin {
    fn word(self) -> &'static str {
        match self {
            Origin::Measured => "measured",
            Origin::Recorded => "recorded",
        }
    }
}

/// Worker-seconds per unit of each kind of work.
#[derive(Default)]
struct Costs {
    /// Per pending configuration (in `Layout::configs` order): seconds per member-sample-epoch and its origin.
    train: Vec<Option<(f64, Origin)>>,
    /// Seconds per trial-sample-epoch of tuning at the space's mean shape.
    tune: Option<(f64, Origin)>,
    /// Seconds per model-step of open-loop validation.
    validate: Option<f64>,
    /// Per configuration: seconds per control step of all its models in lock-step.
    nempc: Vec<Option<(f64, Origin)>>,
    /// Seconds of the whole PID baseline (tuning included), and of the analytical baseline per step.
    pid: Option<f64>,
    analytical: Option<(f64, Origin)>,
    /// What each measurement was, for the report.
    lines: Vec<String>,
    /// Assumptions the costs rest on.
    assumptions: Vec<String>,
}

/// A timed training: seconds per member-sample-epoch, and the trained network (for the control measurement).
struct Timed {
    per_unit: f64,
    network: Network,
    members: Vec<MemberResult>,
    train: TrainSpec,
    subset: Dataset,
}

impl Costs {
    fn measure(
        plan: &Plan,
        dataset: &Dataset,
        layout: &Layout,
        recorded: &Recorded,
        machine: &Machine,
    ) -> Result<Self, crate::Error> {
        let spec = &plan.spec;
        let device = plan.device;
        let previous_threads = tch::get_num_threads();
        tch::set_num_threads(machine.measured_threads as i32);
        let result = Self::measure_on(spec, &plan.spec_dir, dataset, layout, recorded, device);
        tch::set_num_threads(previous_threads);
        result.map(|mut c| {
            if machine.measured_threads != machine.threads {
                c.assumptions.push(format!(
                    "a Slurm job computes on {} threads; here {} were used (this machine's cores): nodes differ",
                    machine.threads, machine.measured_threads
                ));
            }
            c
        })
    }

    fn measure_on(
        spec: &ExperimentSpec,
        spec_dir: &std::path::Path,
        dataset: &Dataset,
        layout: &Layout,
        recorded: &Recorded,
        device: tch::Device,
    ) -> Result<Self, crate::Error> {
        let (inputs, outputs) = (dataset.normalizers.inputs.scale.len(), dataset.normalizers.targets.scale.len());
        let mut costs = Costs::default();
        let mut timed: BTreeMap<(Shape, usize), Timed> = BTreeMap::new();
        let mut time = |shape: Shape, base: &TrainSpec, members: usize| -> Result<f64, crate::Error> {
            if let Some(t) = timed.get(&(shape, members)) {
                return Ok(t.per_unit);
            }
            let t = time_training(dataset, &shape.apply(base), members, device)?;
            let per_unit = t.per_unit;
            timed.insert((shape, members), t);
            Ok(per_unit)
        };

        // Tuning, and trainings whose shape tuning has yet to choose: the space's mean network, the cost taken as
        // linear in multiply-adds between its smallest and largest shapes (both measured, one trial each).
        let unknown_shapes = layout.configs.iter().any(|c| !c.trained && !c.shape_known);
        let mean_macs: f64 = layout.space.iter().map(|(s, p)| p * s.macs(inputs, outputs)).sum();
        let tune_base = spec.train.clone();
        if let Some(tune) = spec.tune.as_ref().filter(|_| layout.pending_levels() > 0 || unknown_shapes) {
            let by_macs = |s: &Shape| s.macs(inputs, outputs);
            let smallest = layout.space.iter().map(|s| s.0).min_by(|a, b| by_macs(a).total_cmp(&by_macs(b)));
            let largest = layout.space.iter().map(|s| s.0).max_by(|a, b| by_macs(a).total_cmp(&by_macs(b)));
            let (Some(small), Some(large)) = (smallest, largest) else {
                return Err(crate::Error::BadInput("the tuning space gives no network shape".into()));
            };
            let c_small = time(small, &tune_base, 1)?;
            let (measured, line) = if small == large {
                (c_small, format!("{} s, {} (measured, 1 trial)", sci(c_small), small.describe(inputs, outputs)))
            } else {
                let c_large = time(large, &tune_base, 1)?;
                let (m0, m1) = (by_macs(&small), by_macs(&large));
                let at = c_small + (c_large - c_small) * (mean_macs - m0) / (m1 - m0);
                let line = format!(
                    "{} s at the space's mean of {} MACs per sample, linear between {} ({} s) and {} ({} s), \
                     both measured with 1 trial",
                    sci(at),
                    significant(mean_macs, 3),
                    small.describe(inputs, outputs),
                    sci(c_small),
                    large.describe(inputs, outputs),
                    sci(c_large),
                );
                (at, line)
            };
            // Recorded trials of this dataset average over the shapes TPE actually drew.
            let recorded_tune = recorded.tune_cost.filter(|_| layout.dataset_done && tune.batch == 1);
            costs.tune = Some(match recorded_tune {
                Some((per_epoch, n)) => {
                    let per_unit = per_epoch / layout.train_rows.max(1) as f64;
                    costs.lines.push(format!(
                        "tune: {} s per trial-sample-epoch, the mean of {n} recorded trials (used); here: {line}",
                        sci(per_unit)
                    ));
                    (per_unit, Origin::Recorded)
                }
                None => {
                    costs.lines.push(format!("tune: per trial-sample-epoch: {line}"));
                    (measured, Origin::Measured)
                }
            });
            costs.assumptions.push(
                "tune: each parameter drawn uniformly over its values (TPE draws so for its startup trials, then \
                 concentrates on good ones); one trial per ensemble"
                    .into(),
            );
            if tune.batch > 1 {
                costs.assumptions.push(format!(
                    "tune: batch {}: trials that differ only in learning_rate train as one ensemble, costed as \
                     if alone (conservative)",
                    tune.batch
                ));
            }
            if tune.space.contains_key("batch_size") {
                costs.assumptions.push(format!(
                    "tune: batch_size is searched; measured at the train section's {}",
                    spec.train.batch_size
                ));
            }
            if tune.objective != Objective::ValidationLoss {
                costs
                    .assumptions
                    .push("tune: the objective's rollouts or control trials at each rung are not counted".into());
            }
        }

        // Trainings: each pending configuration's own shape when it is known (measured with up to 4 members, or
        // recorded for the same shape), else tuning's mean.
        for c in &layout.configs {
            if c.trained {
                costs.train.push(None);
                continue;
            }
            if !c.shape_known {
                costs.train.push(costs.tune);
                continue;
            }
            let shape = Shape::of(&c.train);
            let recorded_cost =
                median(&recorded.train_costs.iter().filter(|(s, _)| *s == shape).map(|(_, v)| *v).collect::<Vec<_>>());
            let members = c.train.seeds.clamp(1, MEASURE_TRIALS);
            let measured = time(shape, &c.train, members)?;
            costs.train.push(Some(match recorded_cost {
                Some(v) => (v, Origin::Recorded),
                None => (measured, Origin::Measured),
            }));
        }
        let mut shapes_seen = BTreeSet::new();
        for (c, cost) in layout.configs.iter().zip(&costs.train) {
            let Some((v, origin)) = cost else { continue };
            let shape = Shape::of(&c.train);
            if !c.shape_known || !shapes_seen.insert(shape) {
                continue;
            }
            let members = c.train.seeds.clamp(1, MEASURE_TRIALS);
            // Already measured above: the cached value.
            let here = time(shape, &c.train, members)?;
            costs.lines.push(format!(
                "train: {} s per member-sample-epoch, {} ({}{})",
                sci(*v),
                shape.describe(inputs, outputs),
                origin.word(),
                match origin {
                    Origin::Recorded => format!("; here {} s with {members} members", sci(here)),
                    Origin::Measured => format!(", {members} members"),
                }
            ));
        }
        if let Some((v, origin)) = costs.tune.filter(|_| unknown_shapes) {
            costs.lines.push(format!(
                "train: {} s per member-sample-epoch where tuning has not chosen the shape yet: tuning's ({})",
                sci(v),
                origin.word()
            ));
        }
        if unknown_shapes {
            costs
                .assumptions
                .push("train: shapes that tuning has not chosen yet are costed at the space's mean, as tuning".into());
        }

        // The network the validation and control measurements run: the smallest known shape of a configuration
        // (else the train section's), trained for a few epochs on the slice.
        let validating = layout.validate_units() > 0.0;
        let controlling = layout.control_units() > 0.0;
        if validating || controlling {
            // The smallest, so that a big tuned network does not make the measurement long: the others are scaled
            // from it by their multiply-adds.
            let first = layout
                .configs
                .iter()
                .filter(|c| c.shape_known)
                .min_by(|a, b| {
                    let macs = |c: &ConfigJob| Shape::of(&c.train).macs(inputs, outputs);
                    macs(a).total_cmp(&macs(b))
                })
                .map_or(&spec.train, |c| &c.train);
            let shape = Shape::of(first);
            let members = first.seeds.clamp(1, MEASURE_TRIALS);
            time(shape, first, members)?;
            let t = &timed[&(shape, members)];
            let described = shape.describe(inputs, outputs);
            if validating {
                let v = time_validation(spec, t)?;
                costs.validate = Some(v);
                costs.lines.push(format!("validate: {} s per model-step, {described} (measured)", sci(v)));
            }
            if controlling {
                let task = Task::new(spec, spec_dir)?;
                let trials = layout
                    .configs
                    .iter()
                    .filter(|c| !c.controlled)
                    .map(|c| c.control_models)
                    .max()
                    .unwrap_or(1)
                    .clamp(1, MEASURE_TRIALS);
                let model = learned_model(spec, t, trials)?;
                let rollout = Box::new(crate::control::LearnedRollout::for_spec(model, spec.control.nempc.precision));
                let measured = time_nempc(spec, &task, rollout, trials)? / trials as f64;
                let base_macs = shape.macs(inputs, outputs);
                let n = &spec.control.nempc;
                let (per_trial, origin) = match recorded.nempc_cost {
                    Some((v, rows)) => {
                        costs.lines.push(format!(
                            "nempc: {} s per step per lock-step trial, the median of {rows} recorded trials with \
                             these settings (used); here {} s, P {} H {}, {described}",
                            sci(v),
                            sci(measured),
                            n.population,
                            n.horizon
                        ));
                        (v, Origin::Recorded)
                    }
                    None => {
                        costs.lines.push(format!(
                            "nempc: {} s per step per trial: {trials} trials in lock-step, P {} H {}, {described} \
                             (measured)",
                            sci(measured),
                            n.population,
                            n.horizon
                        ));
                        (measured, Origin::Measured)
                    }
                };
                for c in &layout.configs {
                    if c.controlled {
                        costs.nempc.push(None);
                        continue;
                    }
                    let macs = if c.shape_known { Shape::of(&c.train).macs(inputs, outputs) } else { mean_macs };
                    costs.nempc.push(Some((per_trial * macs / base_macs * c.control_models as f64, origin)));
                }
                costs.assumptions.push(format!(
                    "control: a configuration's models run in lock-step, one solve per step for all of them, costed \
                     as {trials} trials' time scaled linearly to its model count (conservative: lock-step shares \
                     fixed costs), and by multiply-adds for other shapes; no model diverges"
                ));
            }
        }
        if layout.no_control.is_none() {
            let pending = |name: &str| layout.baselines.iter().any(|(b, done)| *b == name && !done);
            if pending("pid") || pending("analytical") {
                let task = Task::new(spec, spec_dir)?;
                if pending("pid") {
                    let pid = time_pid(spec, &task)?;
                    costs.pid = Some(pid);
                    costs.lines.push(format!(
                        "pid: {} s for the whole baseline: {} on a {}-step cut of the task, scaled by its steps \
                         (measured)",
                        significant(pid, 3),
                        if spec.control.pid.tune { "gains tuned and run" } else { "run" },
                        PID_STEPS.min(spec.control.steps())
                    ));
                }
                if pending("analytical") {
                    let measured = analytical_step(spec, &task)?;
                    let (v, origin) = match recorded.analytical_cost {
                        Some(v) => (v, Origin::Recorded),
                        None => (measured, Origin::Measured),
                    };
                    costs.analytical = Some((v, origin));
                    costs.lines.push(format!(
                        "analytical: {} s per step: NEMPC on the true plant ({}{})",
                        sci(v),
                        origin.word(),
                        if origin == Origin::Recorded { format!("; here {} s", sci(measured)) } else { String::new() }
                    ));
                }
            }
        }
        Ok(costs)
    }
}

/// `count` training rows of `dataset` (at least one, at most all) and a validation slice in the dataset's
/// proportion, with the whole dataset's normalization.
fn slice(dataset: &Dataset, count: usize) -> Dataset {
    let train_rows = dataset.train.inputs.rows;
    let n = count.clamp(1, train_rows.max(1)).min(train_rows);
    let ratio = dataset.validation.inputs.rows as f64 / train_rows.max(1) as f64;
    let v = ((n as f64 * ratio).round() as usize).max(1).min(dataset.validation.inputs.rows);
    let first = |split: &Split, rows: usize| {
        let ix: Vec<usize> = (0..rows).collect();
        Split { inputs: split.inputs.select(&ix), targets: split.targets.select(&ix) }
    };
    Dataset {
        meta: dataset.meta.clone(),
        train: first(&dataset.train, n),
        validation: first(&dataset.validation, v),
        normalizers: dataset.normalizers.clone(),
        held_out: Vec::new(),
    }
}

/// Trains `members` members of `train` on a slice of `dataset` with the trainer tuning and training use, and
/// returns the seconds per member-sample-epoch (validation included, in the dataset's proportion), the median of
/// the epochs after the first.
fn time_training(
    dataset: &Dataset,
    train: &TrainSpec,
    members: usize,
    device: tch::Device,
) -> Result<Timed, crate::Error> {
    let subset = slice(dataset, train.batch_size.max(1) * MEASURE_BATCHES);
    let spec = TrainSpec { epochs: MEASURE_EPOCHS, seeds: members, start_from: None, ..train.clone() };
    let seeds: Vec<u64> = (0..members).map(|k| crate::pipeline::work::training::member_seed(0, k)).collect();
    let rates = vec![spec.learning_rate; members];
    let started = Instant::now();
    // Per epoch: the seconds of every group of members that ran it, summed, and how many groups did.
    let mut epochs: Vec<(f64, usize)> = Vec::new();
    let trained = {
        let mut observer = |r: &EpochReport| {
            if let Some(record) = r.records.iter().flatten().next() {
                if epochs.len() <= r.epoch {
                    epochs.resize(r.epoch + 1, (0.0, 0));
                }
                epochs[r.epoch].0 += record.seconds;
                epochs[r.epoch].1 += 1;
            }
            let enough = r.epoch >= 1 && started.elapsed().as_secs_f64() > TRAIN_BUDGET_S;
            vec![enough; r.records.len()]
        };
        crate::model::train_members(&subset, &spec, &seeds, &rates, device, &mut observer, crate::model::Engine::Auto)?
    };
    let groups = epochs.iter().map(|e| e.1).max().unwrap_or(0);
    let whole: Vec<f64> = epochs.iter().filter(|e| e.1 == groups).map(|e| e.0).collect();
    let seconds = median(whole.get(1..).filter(|w| !w.is_empty()).unwrap_or(&whole)).unwrap_or(0.0);
    let per_unit = seconds / (subset.train.inputs.rows.max(1) * members) as f64;
    Ok(Timed { per_unit, network: trained.network, members: trained.members, train: spec, subset })
}

/// `copies` members of the timed network as a learned model (members repeat when it has fewer).
fn learned_model(spec: &ExperimentSpec, t: &Timed, copies: usize) -> Result<LearnedModel, crate::Error> {
    let prepared = Prepared { dataset: t.subset.clone(), dir: PathBuf::new(), reused: false, rebuilt_because: None };
    let robot = spec.plant.robot();
    let each: Vec<usize> = (0..copies).map(|k| k % t.members.len().max(1)).collect();
    let network = t.network.select(&each);
    let cards = each
        .iter()
        .map(|&k| {
            crate::pipeline::work::training::card(spec, &prepared, &t.train, &network.sizes, &t.members[k], &robot)
        })
        .collect();
    Ok(LearnedModel::new(network, cards)?)
}

/// Seconds per model-step of an open-loop rollout of the timed network's members.
fn time_validation(spec: &ExperimentSpec, t: &Timed) -> Result<f64, crate::Error> {
    let members = t.members.len().max(1);
    let model = learned_model(spec, t, members)?;
    let (nx, nu) = (model.state_dim, model.input_dim);
    let steps = spec.validate.steps.clamp(1, VALIDATE_STEPS);
    // Any state and command will do for timing: the first training row's.
    let row: Vec<f64> = t.subset.train.inputs.row(0).iter().map(|&v| f64::from(v)).collect();
    let x0 = row[..nx].to_vec();
    let commands = row[nx..nx + nu].repeat(steps);
    let truth = x0.repeat(steps + 1);
    let started = Instant::now();
    std::hint::black_box(crate::model::open_loop(&model, &x0, &commands, &truth));
    Ok(started.elapsed().as_secs_f64() / (members * steps) as f64)
}

/// Seconds per control step of NEMPC with `model` (`trials` members in lock-step) on the experiment's task: the
/// median step after the first (which draws the first population), over a few steps.
fn time_nempc(
    spec: &ExperimentSpec,
    task: &Task,
    model: Box<dyn crate::control::RolloutModel>,
    trials: usize,
) -> Result<f64, crate::Error> {
    let mut short = spec.clone();
    let steps = spec.control.steps().clamp(1, MEASURE_STEPS);
    short.control.duration = steps as f64 / spec.control.rate;
    let seeds = nempc_seeds(spec, trials);
    let started = Instant::now();
    let mut marks = vec![started];
    let outcome = nempc_trials(&short, task, model, &seeds, &mut |_, _| {
        marks.push(Instant::now());
        // The first step warms up; one more is the least that times a step.
        if marks.len() > 2 && started.elapsed().as_secs_f64() > NEMPC_BUDGET_S {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    match outcome {
        Ok(_) | Err(crate::Error::Interrupted) => {}
        Err(e) => return Err(e),
    }
    let steps: Vec<f64> = marks.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect();
    Ok(median(steps.get(1..).filter(|s| !s.is_empty()).unwrap_or(&steps)).unwrap_or(0.0))
}

/// Seconds per control step of the analytical baseline (NEMPC on the true plant, one trial).
fn analytical_step(spec: &ExperimentSpec, task: &Task) -> Result<f64, crate::Error> {
    time_nempc(spec, task, Box::new(stages::control::analytical_model(spec)?), 1)
}

/// Seconds of the whole PID baseline: its gains tuned (when `control.pid.tune`) and a trial run on a cut of the
/// task, scaled by the task's steps.
fn time_pid(spec: &ExperimentSpec, task: &Task) -> Result<f64, crate::Error> {
    let steps = spec.control.steps();
    let cut = steps.clamp(1, PID_STEPS);
    let mut c = spec.control.clone();
    c.duration = cut as f64 / c.rate;
    let started = Instant::now();
    stages::control::pid_trial(task, &c, control_seed(spec))?;
    Ok(started.elapsed().as_secs_f64() * steps as f64 / cut as f64)
}

// ---------------------------------------------------------------------------------------------------------------
// The report.

/// One stage's line of the table.
struct Row {
    stage: &'static str,
    jobs: usize,
    done: usize,
    work: String,
    /// Worker-seconds of the pending jobs; None when not estimated.
    seconds: Option<f64>,
    /// The part of `seconds` the coordinator computes itself, on one thread (the dataset, the baselines).
    coordinator: f64,
    /// Wall-clock seconds of the stage on the workers.
    wall: f64,
}

/// A row's CPU-hours: a job's work runs on its `threads`, the coordinator's own on one. None when not estimated.
fn cpu_hours(r: &Row, threads: usize) -> Option<f64> {
    r.seconds.map(|s| (s - r.coordinator) * threads as f64 / 3600.0 + r.coordinator / 3600.0)
}

/// Wall-clock seconds of jobs taking `each` worker-seconds on `workers` workers: shared perfectly, but never less
/// than the longest job.
fn wall(each: &[f64], workers: usize) -> f64 {
    if each.is_empty() {
        return 0.0;
    }
    let total: f64 = each.iter().sum();
    let longest = each.iter().copied().fold(0.0, f64::max);
    (total / workers.clamp(1, each.len()) as f64).max(longest)
}

#[allow(clippy::too_many_arguments)]
fn render(
    plan: &Plan,
    dataset: &Dataset,
    cached: bool,
    dataset_seconds: f64,
    recorded: &Recorded,
    layout: &Layout,
    costs: &Costs,
    machine: &Machine,
    measure_seconds: f64,
) -> String {
    let spec = &plan.spec;
    let mut out = String::new();
    let mut line = |s: String| {
        for l in wrap(&s, WIDTH) {
            out.push_str(&l);
            out.push('\n');
        }
    };
    line(format!("dry run of experiment `{}`: nothing is run or written", spec.name));
    let device = crate::pipeline::device::describe(plan.device);
    line(match &spec.resources.executor {
        ExecutorSpec::Local(_) => {
            format!("executor: local, {} workers × {} thread(s) on {device}", machine.workers, machine.threads)
        }
        ExecutorSpec::Slurm(s) => format!(
            "executor: slurm, partition {}, --cpus-per-task {}, at most {} jobs at once, device {device}",
            if s.partition.is_empty() { "(the cluster's default)" } else { s.partition.as_str() },
            s.cpus_per_task,
            s.max_jobs
        ),
    });
    line(format!("cpu: {} ({} cores)", crate::util::machine::cpu_description(), machine.cores));
    line(format!("database: {}", recorded.summary));
    let m = &dataset.meta;
    line(format!(
        "dataset: {} train / {} validation samples, key {}, {}",
        m.train_rows,
        m.validation_rows,
        m.key,
        if cached {
            format!("cached at {}", crate::data::dataset_dir(&plan.results_dir, &m.key).display())
        } else {
            format!("built in memory in {:.2} s (not saved)", dataset_seconds)
        }
    ));
    line(format!(
        "numbers: per-unit costs measured here just now ({:.2} s, {} thread(s), {} build{}), or recorded by \
         earlier runs in the database where marked",
        measure_seconds,
        machine.measured_threads,
        if cfg!(debug_assertions) { "a debug" } else { "this release" },
        if cfg!(debug_assertions) { ": slower than release" } else { "" }
    ));
    out.push('\n');

    let rows = rows(spec, layout, costs, cached, dataset_seconds, machine);
    let _ = writeln!(out, "{:<9} {:>5} {:>5} {:>5} {:>10}  pending work", "stage", "jobs", "done", "pend", "CPU-h");
    let hours = |s: f64| s * machine.threads as f64 / 3600.0;
    let cpu_hours = |r: &Row| cpu_hours(r, machine.threads);
    // The work column wraps under itself, so that the table fits 80 columns.
    let margin = " ".repeat(TABLE_PREFIX);
    for r in &rows {
        let prefix = format!(
            "{:<9} {:>5} {:>5} {:>5} {:>10}  ",
            r.stage,
            r.jobs,
            r.done,
            r.jobs - r.done,
            cpu_hours(r).map_or("-".to_string(), hours_text)
        );
        for (k, l) in wrap(&r.work, WIDTH - TABLE_PREFIX).iter().enumerate() {
            let row = format!("{}{}", if k == 0 { &prefix } else { &margin }, l.trim_start());
            let _ = writeln!(out, "{}", row.trim_end());
        }
    }
    let (jobs, done) = rows.iter().fold((0, 0), |(j, d), r| (j + r.jobs, d + r.done));
    let total_hours: f64 = rows.iter().filter_map(cpu_hours).sum();
    let total_wall: f64 = rows.iter().map(|r| r.wall).sum();
    let _ = writeln!(out, "{:<9} {:>5} {:>5} {:>5} {:>10}", "total", jobs, done, jobs - done, hours_text(total_hours));
    out.push('\n');

    let mut line = |s: String| {
        for l in wrap(&s, WIDTH) {
            out.push_str(&l);
            out.push('\n');
        }
    };
    if !costs.lines.is_empty() {
        line(format!("per-unit costs (worker-seconds on {} thread(s)):", machine.measured_threads));
        for l in &costs.lines {
            line(format!("  {l}"));
        }
    }
    line("assumptions:".to_string());
    let mut assumptions =
        vec!["done: a job whose own key the database records done, as the run decides; the keys of a \
         configuration's training, validation and control hold its tuning's and training's results, so they count \
         as pending until those are done"
            .to_string()];
    if recorded.other_spec {
        assumptions.push(
            "the database's latest run of this experiment had another spec: only the jobs this spec shares with \
             it count as done"
                .into(),
        );
    }
    if let Some(first) = plan.force_from {
        assumptions.push(format!(
            "--force {first}: the done jobs of {first} and of every later stage count as pending (they are redone)"
        ));
    }
    if let (Some(tune), Some(e)) = (&spec.tune, &layout.tune_epochs) {
        assumptions.push(e.note.clone());
        if let Some((c, _)) = costs.tune {
            let bound: f64 = (layout.pending_levels() * tune.trials * e.max_epochs * layout.train_rows) as f64 * c;
            assumptions.push(format!(
                "tune: without pruning every trial trains {} epochs: {} CPU-h (upper bound)",
                e.max_epochs,
                hours_text(hours(bound))
            ));
        }
    }
    assumptions.extend(costs.assumptions.iter().cloned());
    if !spec.figures.is_empty() {
        assumptions.push("figures: drawn from the database on every run, in seconds: not estimated".into());
    }
    assumptions.push(format!(
        "wall-clock: a stage's jobs share the {} workers perfectly, never faster than its longest job; stages \
         run one after another, the baselines before the configurations' control jobs",
        machine.workers
    ));
    for a in assumptions {
        line(format!("  - {a}"));
    }
    out.push('\n');
    let mut closing = format!(
        "estimate: {} CPU-hours pending (≈ {} h on {} {})",
        hours_text(total_hours),
        hours_text(total_wall / 3600.0),
        machine.workers,
        if matches!(spec.resources.executor, ExecutorSpec::Slurm(_)) { "Slurm jobs at once" } else { "workers here" }
    );
    if let ExecutorSpec::Slurm(s) = &spec.resources.executor {
        let _ = write!(
            closing,
            "; slurm: ≈ {} sbatch jobs of --cpus-per-task {}",
            slurm_jobs(spec, layout),
            s.cpus_per_task
        );
    }
    for l in wrap(&closing, WIDTH) {
        out.push_str(&l);
        out.push('\n');
    }
    out
}

/// The sbatch jobs of the pending work: a tuning trial group each (one trial per group, or `batch` at best), and a
/// train, a validate and a control job per configuration; the dataset, the baselines and the figures run in the
/// coordinator.
fn slurm_jobs(spec: &ExperimentSpec, layout: &Layout) -> usize {
    let trials = spec.tune.as_ref().map_or(0, |t| t.trials.div_ceil(t.batch.max(1)));
    let validations =
        if layout.no_validation.is_some() { 0 } else { layout.configs.iter().filter(|c| !c.validated).count() };
    let controls =
        if layout.no_control.is_some() { 0 } else { layout.configs.iter().filter(|c| !c.controlled).count() };
    layout.pending_levels() * trials + layout.configs.iter().filter(|c| !c.trained).count() + validations + controls
}

/// The table's rows, one per stage.
fn rows(
    spec: &ExperimentSpec,
    layout: &Layout,
    costs: &Costs,
    cached: bool,
    dataset_seconds: f64,
    machine: &Machine,
) -> Vec<Row> {
    let w = machine.workers;
    let rows_n = layout.train_rows;
    let mut rows = Vec::new();

    let dataset_s = if layout.dataset_done || cached { 0.0 } else { dataset_seconds };
    rows.push(Row {
        stage: "dataset",
        jobs: 1,
        done: usize::from(layout.dataset_done),
        work: if layout.dataset_done {
            String::new()
        } else if cached {
            "found in the results directory: recorded only".into()
        } else {
            format!("{} samples, built as measured here", layout.train_rows + layout.validation_rows)
        },
        seconds: Some(dataset_s),
        coordinator: dataset_s,
        wall: dataset_s,
    });

    let pending_levels = layout.pending_levels();
    let (tune_work, tune_s, tune_wall) = match (&spec.tune, &layout.tune_epochs, costs.tune) {
        (Some(tune), Some(e), cost) if pending_levels > 0 => {
            let per_level = tune.trials as f64 * e.used * rows_n as f64;
            let work = format!(
                "{pending_levels} lv × {} trials × {} ep × {rows_n} smp = {}",
                tune.trials,
                significant(e.used, 3),
                significant(per_level * pending_levels as f64, 3)
            );
            let each = cost.map(|(c, _)| vec![per_level * c; pending_levels]);
            (work, each.as_ref().map(|e| e.iter().sum()), each.map_or(0.0, |e| wall(&e, w)))
        }
        _ => (String::new(), Some(0.0), 0.0),
    };
    rows.push(Row {
        stage: "tune",
        jobs: layout.levels.len(),
        done: layout.levels.len() - pending_levels,
        work: tune_work,
        seconds: tune_s,
        coordinator: 0.0,
        wall: tune_wall,
    });

    let pending: Vec<(&ConfigJob, Option<(f64, Origin)>)> =
        layout.configs.iter().zip(&costs.train).filter(|(c, _)| !c.trained).map(|(c, k)| (c, *k)).collect();
    let each: Vec<f64> = pending
        .iter()
        .filter_map(|(c, k)| k.map(|(v, _)| (c.train.seeds * c.train.epochs * rows_n) as f64 * v))
        .collect();
    let units = layout.train_units();
    let uniform = pending
        .windows(2)
        .all(|p| (p[0].0.train.seeds, p[0].0.train.epochs) == (p[1].0.train.seeds, p[1].0.train.epochs));
    rows.push(Row {
        stage: "train",
        jobs: layout.configs.len(),
        done: layout.configs.iter().filter(|c| c.trained).count(),
        work: match pending.first() {
            None => String::new(),
            Some((c, _)) if uniform => format!(
                "{} cfg × {} seeds × {} ep × {rows_n} smp = {}",
                pending.len(),
                c.train.seeds,
                c.train.epochs,
                significant(units, 3)
            ),
            Some(_) => format!("{} cfg: {} member-sample-epochs", pending.len(), significant(units, 3)),
        },
        seconds: (each.len() == pending.len()).then(|| each.iter().sum()),
        coordinator: 0.0,
        wall: wall(&each, w),
    });

    let (validate_jobs, validate_done) = if layout.no_validation.is_some() {
        (0, 0)
    } else {
        (layout.configs.len(), layout.configs.iter().filter(|c| c.validated).count())
    };
    let each: Vec<f64> = layout
        .configs
        .iter()
        .filter(|c| layout.no_validation.is_none() && !c.validated)
        .map(|c| c.train.seeds as f64 * layout.validate_steps as f64 * costs.validate.unwrap_or(0.0))
        .collect();
    let models: usize =
        layout.configs.iter().filter(|c| layout.no_validation.is_none() && !c.validated).map(|c| c.train.seeds).sum();
    rows.push(Row {
        stage: "validate",
        jobs: validate_jobs,
        done: validate_done,
        work: match layout.no_validation {
            Some(_) => "none: no open-loop truth for `data.source: file`".into(),
            None if models == 0 => String::new(),
            None => format!(
                "{models} models × {} steps = {}",
                layout.validate_steps,
                significant(layout.validate_units(), 3)
            ),
        },
        seconds: Some(each.iter().sum()),
        coordinator: 0.0,
        wall: wall(&each, w),
    });

    match &layout.no_control {
        Some(_) => rows.push(Row {
            stage: "control",
            jobs: 0,
            done: 0,
            work: "skipped: the plant has no simulator".into(),
            seconds: Some(0.0),
            coordinator: 0.0,
            wall: 0.0,
        }),
        None => {
            let steps = layout.control_steps as f64;
            let mut baselines_s = 0.0;
            let mut names = Vec::new();
            for (name, done) in &layout.baselines {
                if *done {
                    continue;
                }
                names.push(*name);
                baselines_s += match *name {
                    "pid" => costs.pid.unwrap_or(0.0),
                    _ => costs.analytical.map_or(0.0, |(v, _)| v * steps),
                };
            }
            let each: Vec<f64> = costs.nempc.iter().flatten().map(|(per_step, _)| per_step * steps).collect();
            let configs = layout.configs.iter().filter(|c| !c.controlled).count();
            let trials: usize = layout.configs.iter().filter(|c| !c.controlled).map(|c| c.control_models).sum();
            let mut work = if configs > 0 {
                format!("{configs} cfg, {trials} trials × {} steps", layout.control_steps)
            } else {
                String::new()
            };
            if !names.is_empty() {
                if !work.is_empty() {
                    work.push_str(" + ");
                }
                work.push_str(&names.join(", "));
            }
            let nempc_s: f64 = each.iter().sum();
            rows.push(Row {
                stage: "control",
                jobs: layout.configs.len() + layout.baselines.len(),
                done: layout.configs.iter().filter(|c| c.controlled).count()
                    + layout.baselines.iter().filter(|b| b.1).count(),
                work,
                seconds: Some(nempc_s + baselines_s),
                coordinator: baselines_s,
                wall: baselines_s + wall(&each, w),
            });
        }
    }
    rows.push(Row {
        stage: "figures",
        jobs: 1,
        done: 0,
        work: if spec.figures.is_empty() {
            "none listed under `figures:`".into()
        } else {
            format!("{} figures, redrawn on every run", spec.figures.len())
        },
        seconds: None,
        coordinator: 0.0,
        wall: 0.0,
    });
    rows
}

/// Hours for the table: three significant digits, whole numbers from 100 up.
fn hours_text(h: f64) -> String {
    // An empty sum of floats is -0.
    if h <= 0.0 {
        return "0".into();
    }
    if h >= 100.0 {
        format!("{h:.0}")
    } else {
        significant(h, 3)
    }
}

/// Seconds in scientific notation, three digits.
fn sci(s: f64) -> String {
    format!("{s:.2e}")
}

/// `text` broken at spaces into lines of at most `width` characters, later lines indented as the first is plus
/// four spaces (a word longer than a line stays whole).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let indent = text.len() - text.trim_start().len();
    let next_indent = " ".repeat(indent + 4);
    let mut lines = Vec::new();
    let mut current = " ".repeat(indent);
    let mut empty = true;
    for word in text.split_whitespace() {
        let len = current.chars().count() + usize::from(!empty) + word.chars().count();
        if !empty && len > width {
            lines.push(std::mem::replace(&mut current, next_indent.clone()));
            empty = true;
        }
        if !empty {
            current.push(' ');
        }
        current.push_str(word);
        empty = false;
    }
    lines.push(current);
    lines
}

#[cfg(test)]
mod tests {
    use super::*;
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
        assert_eq!(crate::pipeline::work::trials::asha_rungs(1, 3.0, 9), [1, 3]);
        let expected = 1.0 + (3.0 - 1.0) / 3.0 + (9.0 - 3.0) / 9.0;
        assert!((halving_epochs(&[1, 3], 3.0, 9) - expected).abs() < 1e-12);
        // No rung below max_epochs: no pruning.
        assert_eq!(halving_epochs(&crate::pipeline::work::trials::asha_rungs(10, 3.0, 10), 3.0, 10), 10.0);
        assert_eq!(crate::pipeline::work::trials::asha_rungs(1, 3.0, 500), [1, 3, 9, 27, 81, 243]);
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
        let layout = Layout::new(&plan, dataset, &Recorded::default()).unwrap();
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
        assert_eq!(layout.baselines, [("pid", false), ("analytical", false)]);
        // The tuned configurations' hidden nodes are searched (16, 32 or 64): unknown before tuning ends.
        let known: Vec<bool> = layout.configs.iter().map(|c| c.shape_known).collect();
        assert_eq!(known, [false, true, false, true]);
        let mean: f64 = layout.space.iter().map(|(s, p)| p * s.hidden as f64).sum();
        assert!((mean - (16.0 + 32.0 + 64.0) / 3.0).abs() < 1e-9);
        // Tuning: 5 trials of at most 6 epochs, rungs after 1 and 3 epochs.
        let tune = plan.spec.tune.as_ref().unwrap();
        assert_eq!(crate::pipeline::work::trials::asha_rungs(1, 3.0, tune.max_epochs), [1, 3]);
        let e = tune_epochs(tune);
        assert!(e.used >= halving_epochs(&[1, 3], 3.0, 6) && e.used <= 6.0, "{}", e.used);
        assert!((halving_epochs(&[1, 3], 3.0, 6) - (1.0 + 2.0 / 3.0 + 3.0 / 9.0)).abs() < 1e-12);
    }

    #[test]
    fn wall_clock_shares_workers_but_waits_for_the_longest_job() {
        assert_eq!(wall(&[], 4), 0.0);
        assert_eq!(wall(&[2.0, 2.0, 2.0, 2.0], 2), 4.0);
        assert_eq!(wall(&[10.0, 1.0], 8), 10.0);
        let lines = wrap(&format!("  - {}", "word ".repeat(60)), 40);
        assert!(lines.iter().all(|l| l.chars().count() <= 40), "{lines:?}");
        assert!(lines[1].starts_with("      word"));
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

    #[test]
    fn the_jobs_of_a_finished_run_are_done_and_forcing_a_stage_makes_them_pending() {
        let tmp = TempDir::new("estimate-done");
        let results = tmp.0.join("results");
        let report = crate::pipeline::run(&tiny_plan(TINY, results.clone())).unwrap();
        assert!(report.failures.is_empty(), "{:?}", report.failures);
        let db = results.join(Store::FILE_NAME);
        let bytes = std::fs::read(&db).unwrap();
        let listing = |dir: &std::path::Path| -> BTreeSet<PathBuf> {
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
        };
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
        let layout = Layout::new(&plan, dataset.dataset(), &Recorded::default()).unwrap();
        assert_eq!(layout.train_rows, 800);
        let costs = Costs {
            train: vec![Some((2e-6, Origin::Measured)); 2],
            tune: Some((1e-6, Origin::Measured)),
            validate: Some(1e-3),
            nempc: vec![Some((0.01, Origin::Measured)); 2],
            pid: Some(3.0),
            analytical: Some((0.002, Origin::Measured)),
            ..Costs::default()
        };
        let machine = Machine { workers: 2, threads: 4, measured_threads: 2, cores: 2 };
        let rows = rows(&plan.spec, &layout, &costs, false, 0.5, &machine);
        let row = |stage: &str| rows.iter().find(|r| r.stage == stage).unwrap();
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
        let mut total = 0.0;
        for (stage, seconds, coordinator, wall) in expected {
            let r = row(stage);
            assert!(close(r.seconds.unwrap(), seconds), "{stage}: {:?} s, expected {seconds}", r.seconds);
            assert!(
                close(r.coordinator, coordinator),
                "{stage}: coordinator {} s, expected {coordinator}",
                r.coordinator
            );
            assert!(close(r.wall, wall), "{stage}: wall {} s, expected {wall}", r.wall);
            let hours = (seconds - coordinator) * 4.0 / 3600.0 + coordinator / 3600.0;
            assert!(close(cpu_hours(r, machine.threads).unwrap(), hours), "{stage}");
            total += hours;
        }
        // Figures are not estimated; the other rows are all the total has.
        assert_eq!(cpu_hours(row("figures"), 4), None);
        let sum: f64 = rows.iter().filter_map(|r| cpu_hours(r, 4)).sum();
        assert!(close(sum, total), "{sum} against {total}");
        assert_eq!(rows.iter().map(|r| r.jobs).sum::<usize>(), 1 + 1 + 2 + 2 + 4 + 1);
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
}
