//! What every pipeline stage shares: the run's context, the outputs one stage hands the next, how a job's
//! failure or interruption is filed, whether a done job is reused, and the configurations of a study.

use std::collections::BTreeMap;
use std::path::PathBuf;

use crate::data::Prepared;
use crate::pipeline::console::interrupt;
use crate::pipeline::console::progress::Progress;
use crate::pipeline::plan::{Plan, StageKind};
use crate::pipeline::runner::{Interruption, LibtorchFallback};
use crate::pipeline::work::objective::TrialObjective;
use crate::spec::{with_param, ExperimentSpec, Source, TrainSpec};
use crate::store::{EpochRow, JobState, RunId, Store};
use crate::tune::ParamValue;

/// Hyperparameters by name.
pub(super) type Params = BTreeMap<String, ParamValue>;

/// One configuration to train: a study level with a hyperparameter source.
#[derive(Debug, Clone)]
pub struct Configuration {
    /// `factor=value`, e.g. `loss=mse` (`default` without a study).
    pub level: String,
    pub value: Option<ParamValue>,
    pub source: Source,
}

/// Everything a job sees.
pub(super) struct Context<'a> {
    pub(super) plan: &'a Plan,
    pub(super) db: PathBuf,
    pub(super) run: RunId,
    pub(super) progress: Progress,
    /// What tuning trials minimize.
    pub(super) objective: TrialObjective,
    /// The worker threads the stages run their jobs on.
    pub(super) pool: rayon::ThreadPool,
    /// The models every training starts from (`train.start_from`), resolved and checked before the run began.
    pub(super) start: crate::pipeline::work::training::Start,
    /// Where the jobs are computed.
    pub(super) executor: crate::pipeline::exec::executor::Executor,
    /// The networks this run's jobs trained on libtorch on the CPU, for the summary's warning.
    pub(super) fallbacks: std::sync::Mutex<Vec<LibtorchFallback>>,
}

impl Context<'_> {
    pub(super) fn spec(&self) -> &ExperimentSpec {
        &self.plan.spec
    }
    pub(super) fn store(&self) -> Result<Store, crate::Error> {
        Ok(Store::open(&self.db)?)
    }
    /// Whether job `key` of `stage` is done and reusable; a done job of a forced stage is reset to run again.
    pub(super) fn reusable(&self, store: &mut Store, key: &str, stage: StageKind) -> Result<bool, crate::Error> {
        reusable(store, key, self.plan.redoes(stage))
    }
    /// Notes `models` models and `tuning_trials` trials of `train` on `p`'s data that `path` (a
    /// `model::TrainingPath`'s words, as the job reported them) says libtorch trained on the CPU; others pass.
    pub(super) fn note_path(
        &self,
        path: Option<&str>,
        train: &TrainSpec,
        p: &Prepared,
        (models, tuning_trials): (usize, usize),
    ) {
        let on_cpu = crate::model::TrainingPath::Libtorch { device: tch::Device::Cpu }.to_string();
        if path != Some(on_cpu.as_str()) {
            return;
        }
        let normalizers = &p.dataset.normalizers;
        let (inputs, outputs) = (normalizers.inputs.scale.len(), normalizers.targets.scale.len());
        let sizes = crate::model::layer_sizes(inputs, train.hidden_nodes, train.extra_hidden_layers, outputs);
        let fallback = LibtorchFallback { sizes, dropout: train.dropout, models, tuning_trials };
        self.fallbacks.lock().unwrap_or_else(std::sync::PoisonError::into_inner).push(fallback);
    }
}

/// What a train job left.
pub struct TrainOutcome {
    pub reused: bool,
    /// The train job's key.
    pub key: String,
    pub model_jobs: Vec<String>,
    /// Multiply-adds of one sample's pass through one of its networks (`network_macs`): what the control stage
    /// weighs its job by.
    pub macs: f64,
}

/// Multiply-adds of one sample's forward pass through a network of `t`'s shape on `p`'s data, plus a fixed
/// share for the work around it that does not grow with the network (batches, the optimizer, the plant, the
/// controller's selection): what the stages weigh a configuration's job by, to start the costliest first.
pub(super) fn network_macs(t: &TrainSpec, p: &Prepared) -> f64 {
    /// About what the study's smallest networks cost beside their multiply-adds, in training and in control.
    const FIXED_SHARE: f64 = 2000.0;
    let normalizers = &p.dataset.normalizers;
    let (inputs, outputs) = (normalizers.inputs.scale.len() as f64, normalizers.targets.scale.len() as f64);
    let h = t.hidden_nodes as f64;
    inputs * h + t.extra_hidden_layers as f64 * h * h + h * outputs + FIXED_SHARE
}

/// What the stages so far produced, for the stages after them.
#[derive(Default)]
pub(super) struct Outputs {
    /// The study's configurations (levels × sources).
    pub(super) configs: Vec<Configuration>,
    /// The dataset as read before anything was written (bad input is refused then), for the dataset stage to save.
    pub(super) pending: Option<crate::data::Pending>,
    /// The dataset, once the dataset stage built or reused it.
    pub(super) prepared: Option<Prepared>,
    /// Each tuned level's chosen hyperparameters.
    pub(super) tuned: BTreeMap<String, Params>,
    /// Each configuration's training, or why it gave no models.
    pub(super) trained: Vec<(Configuration, Result<TrainOutcome, Stop>)>,
}

impl Outputs {
    /// The dataset; every stage after the first runs only once it exists.
    pub(super) fn prepared(&self) -> &Prepared {
        self.prepared.as_ref().expect("the dataset stage runs first and ends the run when it fails")
    }
}

/// Why a job gave no result.
#[derive(Clone)]
pub(super) enum Stop {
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
            e => Stop::Failed(crate::error::chain(&e)),
        }
    }
}

impl Stop {
    /// How a stage summary names it.
    pub(super) fn word(&self) -> &'static str {
        match self {
            Stop::NotStarted => "not started",
            Stop::Interrupted => "interrupted",
            Stop::Failed(_) => "failed",
        }
    }
}

/// What went wrong in a run, job by job.
#[derive(Default)]
pub(super) struct Trouble {
    pub(super) failures: Vec<String>,
    pub(super) interruption: Interruption,
}

impl Trouble {
    pub(super) fn file(&mut self, job: String, stop: Stop) {
        match stop {
            Stop::NotStarted => self.interruption.not_started += 1,
            Stop::Interrupted => self.interruption.stopped.push(job),
            Stop::Failed(e) => self.failures.push(format!("{job}: {e}")),
        }
    }
}

/// Runs `job` unless Ctrl-C came first: no job starts after it.
pub(super) fn unless_interrupted<T>(job: impl FnOnce() -> Result<T, crate::Error>) -> Result<T, Stop> {
    if interrupt::requested() {
        return Err(Stop::NotStarted);
    }
    job().map_err(Stop::from)
}

/// The levels × sources of the spec's study (one `default` configuration without a study).
pub fn configurations(spec: &ExperimentSpec) -> Vec<Configuration> {
    match &spec.study {
        // A controller study trains one configuration, `train` as written, and controls it with each level.
        Some(study) if study.compares_controllers() => {
            vec![Configuration { level: "default".into(), value: None, source: Source::Uniform }]
        }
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

pub(super) fn source_name(s: Source) -> &'static str {
    match s {
        Source::Tuned => "tuned",
        Source::Uniform => "uniform",
    }
}

pub(super) fn render_params(p: &BTreeMap<String, ParamValue>) -> String {
    p.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(", ")
}

/// The `train` options of a level before tuning: the spec's, with the study factor set to the level's value.
pub(super) fn level_train(spec: &ExperimentSpec, value: Option<&ParamValue>) -> Result<TrainSpec, crate::Error> {
    match (&spec.study, value) {
        (Some(study), Some(v)) => with_param(&spec.train, &study.factor, v)
            .map_err(|reason| crate::pipeline::PipelineError::Params { reason }.into()),
        _ => Ok(spec.train.clone()),
    }
}

pub(super) fn epoch_record(e: &crate::model::EpochRecord) -> EpochRow {
    EpochRow {
        epoch: e.epoch as i64,
        train_loss: e.train_loss,
        validation_loss: Some(e.val_loss),
        lr: e.lr,
        seconds: e.seconds,
    }
}

/// Passes `result` on, first recording job `key` as failed when it is an error. An interrupted job is left
/// running: the run marks what it stopped `interrupted` at its end (`Store::mark_interrupted`).
pub(super) fn or_fail<T>(store: &mut Store, key: &str, result: Result<T, crate::Error>) -> Result<T, crate::Error> {
    match &result {
        Err(crate::Error::Interrupted) | Ok(_) => {}
        Err(e) => store.fail_job(key, &crate::error::chain(e))?,
    }
    result
}

/// Whether job `key` is done and its results may be reused. With `redo` (its stage is forced) a done job is reset
/// instead, its results and those computed from them deleted, so that it runs again.
pub(super) fn reusable(store: &mut Store, key: &str, redo: bool) -> Result<bool, crate::Error> {
    match store.job_state(key)? {
        Some(JobState::Done) if redo => {
            store.reset_job(key)?;
            Ok(false)
        }
        state => Ok(state == Some(JobState::Done)),
    }
}
