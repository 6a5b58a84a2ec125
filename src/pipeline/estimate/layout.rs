//! The jobs a run of the plan would do, which of them are done, and where they run: what is known before anything is
//! timed. Done is what the database says (`recorded`), less what `--force` redoes; a configuration's shape is
//! known when its tuning has chosen it (or the space does not search it).

use crate::data::Dataset;
use crate::pipeline::jobs::{configurations, level_train, source_name};
use crate::pipeline::keys;
use crate::pipeline::plan::{Plan, StageKind};
use crate::pipeline::work::{training, trials};
use crate::spec::{ExecutorSpec, ModelSelection, ParamSpec, SchedulerSpec, Source, TrainSpec, TuneSpec};
use crate::tune::{Asha, Decision, ParamValue, Scheduler};

use super::recorded::{ConfigName, Recorded};
use super::shape::{Dims, Shape};

/// Repetitions of the simulated ASHA study (each with its own trial qualities).
const ASHA_REPEATS: u64 = 16;

/// Where the jobs run: workers at once, and the threads each job computes on.
#[derive(Debug, Clone, Copy)]
pub(super) struct Machine {
    pub(super) workers: usize,
    /// Threads of one job (Slurm: `cpus_per_task`); CPU-hours are worker-seconds times this.
    pub(super) threads: usize,
    /// Threads the measurements here ran on (a Slurm job's, capped at this machine's cores).
    pub(super) measured_threads: usize,
    pub(super) cores: usize,
}

impl Machine {
    pub(super) fn of(plan: &Plan) -> Self {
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

/// A study level that needs tuning.
pub(super) struct LevelJob {
    pub(super) level: String,
    pub(super) done: bool,
}

/// One configuration's train, validate and control jobs.
pub(super) struct ConfigJob {
    /// Its training options as far as they are known before tuning ends.
    pub(super) train: TrainSpec,
    /// False when its shape comes from a tuning study that has not chosen yet.
    pub(super) shape_known: bool,
    pub(super) trained: bool,
    pub(super) validated: bool,
    pub(super) controlled: bool,
    /// NEMPC trials in lock-step: its models, all or the top k.
    pub(super) control_models: usize,
}

/// The jobs of the run, and which are done.
pub(super) struct JobLayout {
    pub(super) dataset_done: bool,
    pub(super) train_rows: usize,
    pub(super) validation_rows: usize,
    pub(super) dims: Dims,
    pub(super) levels: Vec<LevelJob>,
    pub(super) configs: Vec<ConfigJob>,
    /// The data source (`data.source`) that gives no open-loop truth to validate against, when none does.
    pub(super) no_validation: Option<&'static str>,
    /// Why there is no control stage, when there is none.
    pub(super) no_control: Option<String>,
    pub(super) validate_steps: usize,
    pub(super) control_steps: usize,
    /// (name, done) of each baseline.
    pub(super) baselines: Vec<(keys::BaselineJob, bool)>,
    /// The search space's shapes: every (hidden nodes, extra layers) value with its probability, for tuning's mean.
    pub(super) space: Vec<(Shape, f64)>,
    /// The epochs a tuning trial trains, when the spec tunes (ASHA simulated once, for the table and its notes).
    pub(super) tune_epochs: Option<TuneEpochs>,
}

impl JobLayout {
    pub(super) fn new(plan: &Plan, dataset: &Dataset, recorded: &Recorded) -> Result<Self, crate::Error> {
        let spec = &plan.spec;
        // Every later key holds the dataset's: a dataset not yet recorded makes every tune, train, validate and
        // control job new.
        let dataset_done = recorded.dataset_done && !plan.redoes(StageKind::Dataset);
        let levels: Vec<LevelJob> = keys::tune_levels(spec, &configurations(spec))
            .into_iter()
            .map(|(level, _)| LevelJob {
                done: dataset_done && !plan.redoes(StageKind::Tune) && recorded.tuned_levels.contains(&level),
                level,
            })
            .collect();
        let space = spec.tune.as_ref().map_or_else(Vec::new, |t| space_shapes(t, &spec.train));
        let configs = config_jobs(plan, dataset, recorded, &levels, space.len() > 1, dataset_done)?;
        let baselines = keys::baselines(spec)
            .into_iter()
            .map(|job| {
                let key = keys::baseline_key(spec, job);
                (job, !plan.redoes(StageKind::Control) && recorded.baselines_done.contains(&key))
            })
            .collect();
        let normalizers = &dataset.normalizers;
        Ok(Self {
            dataset_done,
            train_rows: dataset.train.inputs.rows,
            validation_rows: dataset.validation.inputs.rows,
            dims: Dims { inputs: normalizers.inputs.scale.len(), outputs: normalizers.targets.scale.len() },
            levels,
            configs,
            no_validation: (!training::has_open_loop_truth(spec, dataset)).then_some(match spec.data {
                crate::spec::DataSpec::File(_) => "file",
                crate::spec::DataSpec::Recordings(_) => "recordings",
                crate::spec::DataSpec::Simulate(_) => "simulate",
            }),
            no_control: spec.plant.no_simulator(),
            validate_steps: training::open_loop_steps(spec, dataset),
            control_steps: spec.control.steps(),
            baselines,
            space,
            tune_epochs: spec.tune.as_ref().map(tune_epochs),
        })
    }

    pub(super) fn pending_levels(&self) -> usize {
        self.levels.iter().filter(|l| !l.done).count()
    }

    /// Trial-sample-epochs of the pending tuning studies (the trials' expected epochs under the scheduler).
    pub(super) fn tune_units(&self, spec: &crate::spec::ExperimentSpec) -> f64 {
        match (&spec.tune, &self.tune_epochs) {
            (Some(tune), Some(e)) => {
                tune.trials as f64 * e.used * self.train_rows as f64 * self.pending_levels() as f64
            }
            _ => 0.0,
        }
    }

    /// Member-sample-epochs of the pending trainings.
    pub(super) fn train_units(&self) -> f64 {
        let rows = self.train_rows as f64;
        self.configs.iter().filter(|c| !c.trained).map(|c| (c.train.seeds * c.train.epochs) as f64 * rows).sum()
    }

    /// Model-steps of the pending validations.
    pub(super) fn validate_units(&self) -> f64 {
        if self.no_validation.is_some() {
            return 0.0;
        }
        let steps = self.validate_steps as f64;
        self.configs.iter().filter(|c| !c.validated).map(|c| c.train.seeds as f64 * steps).sum()
    }

    /// The sbatch jobs of the pending work: a tuning trial group each (one trial per group, or `batch` at best), and
    /// a train, a validate and a control job per configuration; the dataset, the baselines and the figures run in
    /// the coordinator.
    pub(super) fn sbatch_jobs(&self, spec: &crate::spec::ExperimentSpec) -> usize {
        let trials = spec.tune.as_ref().map_or(0, |t| t.trials.div_ceil(t.batch.max(1)));
        let validations =
            if self.no_validation.is_some() { 0 } else { self.configs.iter().filter(|c| !c.validated).count() };
        let controls =
            if self.no_control.is_some() { 0 } else { self.configs.iter().filter(|c| !c.controlled).count() };
        self.pending_levels() * trials + self.configs.iter().filter(|c| !c.trained).count() + validations + controls
    }

    /// NEMPC trial-steps of the pending control jobs (baselines apart).
    pub(super) fn control_units(&self) -> f64 {
        if self.no_control.is_some() {
            return 0.0;
        }
        let steps = self.control_steps as f64;
        self.configs.iter().filter(|c| !c.controlled).map(|c| c.control_models as f64 * steps).sum()
    }
}

/// Each configuration's jobs, in the study's order: done as recorded, unless a stage they follow is pending or
/// forced.
fn config_jobs(
    plan: &Plan,
    dataset: &Dataset,
    recorded: &Recorded,
    levels: &[LevelJob],
    shape_searched: bool,
    dataset_done: bool,
) -> Result<Vec<ConfigJob>, crate::Error> {
    let spec = &plan.spec;
    let redo = |stage| plan.redoes(stage);
    let mut jobs = Vec::new();
    for c in configurations(spec) {
        let base = level_train(spec, c.value.as_ref())?;
        let tuned_from = match (c.source, &spec.study) {
            (Source::Tuned, _) => Some(c.level.clone()),
            (Source::Uniform, Some(study)) => study.uniform_from.as_ref().map(|f| format!("{}={f}", study.factor)),
            (Source::Uniform, None) => None,
        };
        // The train stage's own options: missing while the tuning they need has chosen nothing yet.
        let (train, shape_known) = match keys::train_key(spec, &dataset.meta.key, &c, &recorded.chosen, &[]) {
            Ok((_, train)) => (train, true),
            Err(e) if crate::pipeline::PipelineError::of(&e).is_some_and(|e| e.is_missing()) => (base, !shape_searched),
            Err(e) => return Err(e),
        };
        let name: ConfigName = (c.level.clone(), source_name(c.source).to_string());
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
    Ok(jobs)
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
pub(super) fn halving_epochs(rungs: &[usize], eta: f64, max_epochs: usize) -> f64 {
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
pub(super) fn simulated_epochs(grace: usize, eta: f64, max_epochs: usize, trials: usize) -> f64 {
    let rungs = trials::asha_rungs(grace, eta, max_epochs);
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
#[derive(Debug, Clone, PartialEq)]
pub(super) struct TuneEpochs {
    /// The epochs per trial the estimate uses.
    pub(super) used: f64,
    pub(super) max_epochs: usize,
    pub(super) pruning: Pruning,
}

/// How tuning trials stop early, as far as the estimate counts it.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Pruning {
    /// No scheduler: every trial trains its `max_epochs`.
    None,
    /// ASHA: `used` is the real scheduler simulated over the spec's `trials`; `halving` the asymptotic fraction.
    Asha { grace: usize, eta: f64, rungs: Vec<usize>, halving: f64, trials: usize },
}

pub(super) fn tune_epochs(tune: &TuneSpec) -> TuneEpochs {
    let max = tune.max_epochs;
    match &tune.scheduler {
        SchedulerSpec::Asha(a) => {
            let rungs = trials::asha_rungs(a.grace_period, a.reduction_factor, max);
            let halving = halving_epochs(&rungs, a.reduction_factor, max);
            let simulated = simulated_epochs(a.grace_period, a.reduction_factor, max, tune.trials);
            let pruning =
                Pruning::Asha { grace: a.grace_period, eta: a.reduction_factor, rungs, halving, trials: tune.trials };
            TuneEpochs { used: simulated, max_epochs: max, pruning }
        }
        SchedulerSpec::None(_) => TuneEpochs { used: max as f64, max_epochs: max, pruning: Pruning::None },
    }
}
