//! A job as it travels: the work a stage hands an executor (`Work`, with a tuning group's `TrialsWork`), what the
//! job code returns (`Done`), the scheduler's questions and answers (`Report`, `Judge`), and the CBOR files a Slurm
//! job and its coordinator exchange (`JobFile`, `ResultFile`, reports and decisions). CBOR keeps every f64 bit for
//! bit, the NaN and infinite losses of diverged trials included.

use std::path::{Path, PathBuf};

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::control::ClosedLoopResult;
use crate::model::{EpochRecord, MemberEnd};
use crate::pipeline::error::PipelineError;
use crate::spec::{DeviceChoice, ExperimentSpec, TrainSpec};
use crate::store::TuningReport;
use crate::util::hash::{sha256_file, write_atomic};

/// Bumped when the job or result files change meaning: a worker of another format refuses the job.
pub const FILE_FORMAT: u32 = 1;

/// What one remote job computes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub enum Work {
    /// A configuration's seeds (`train_configuration`).
    Train { train: TrainSpec, start: crate::pipeline::work::training::Start },
    /// Tuning trials trained as one ensemble.
    Trials(TrialsWork),
    /// Open-loop validation of these checkpoints.
    Validate { checkpoints: Vec<PathBuf> },
    /// A planner's trials in lock-step, one per checkpoint, with these seeds (NEMPC in job files written before
    /// MPPI and CEM came).
    Control {
        checkpoints: Vec<PathBuf>,
        seeds: Vec<u64>,
        #[serde(default)]
        controller: crate::spec::ControllerChoice,
    },
}

impl Work {
    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Work::Train { .. } => "train",
            Work::Trials(_) => "tune",
            Work::Validate { .. } => "validate",
            Work::Control { .. } => "control",
        }
    }
}

/// Tuning trials of one architecture: each member's trial number and training spec, seed and learning rate.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrialsWork {
    pub level: String,
    pub members: Vec<(usize, TrainSpec)>,
    pub seeds: Vec<u64>,
    pub rates: Vec<f64>,
}

/// One trial's report to the study's scheduler: the objective after `step` epochs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub number: usize,
    pub step: usize,
    pub value: f64,
}

/// Answers a batch of reports with whether each trial is stopped (pruned).
pub type Judge<'a> = dyn FnMut(&[Report]) -> Result<Vec<bool>, crate::Error> + 'a;

/// The judge of work that makes no reports.
pub fn no_reports(reports: &[Report]) -> Result<Vec<bool>, crate::Error> {
    Ok(vec![false; reports.len()])
}

/// How one tuning trial's training went.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct MemberDone {
    pub curve: Vec<EpochRecord>,
    pub end: MemberEnd,
    /// The scheduler stopped it.
    pub pruned: bool,
    /// The objective values it reported (IAE objectives only).
    pub reports: Vec<TuningReport>,
    /// A complete trial's objective when it is not the validation loss (evaluated on its best-epoch model).
    pub objective: Option<f64>,
    pub best_val_loss: f64,
    /// What trained it (`model::TrainingPath`'s words); absent from the result file of a worker older than the
    /// column.
    #[serde(default)]
    pub path: Option<String>,
}

/// What a remote job computed.
#[derive(Debug, Serialize, Deserialize)]
pub enum Done {
    Train(crate::pipeline::work::training::TrainingReport),
    Trials(Vec<MemberDone>),
    Validate(Option<Vec<crate::pipeline::work::training::OpenLoopOutcome>>),
    Control(Vec<ClosedLoopResult>),
}

impl Done {
    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Done::Train(_) => "train",
            Done::Trials(_) => "tune",
            Done::Validate(_) => "validate",
            Done::Control(_) => "control",
        }
    }

    fn mismatch(&self, wanted: &'static str) -> crate::Error {
        PipelineError::ResultKind { wanted, found: self.kind() }.into()
    }

    pub fn train(self) -> Result<crate::pipeline::work::training::TrainingReport, crate::Error> {
        match self {
            Done::Train(r) => Ok(r),
            other => Err(other.mismatch("train")),
        }
    }

    pub fn trials(self) -> Result<Vec<MemberDone>, crate::Error> {
        match self {
            Done::Trials(r) => Ok(r),
            other => Err(other.mismatch("tune")),
        }
    }

    pub fn validate(self) -> Result<Option<Vec<crate::pipeline::work::training::OpenLoopOutcome>>, crate::Error> {
        match self {
            Done::Validate(r) => Ok(r),
            other => Err(other.mismatch("validate")),
        }
    }

    pub fn control(self) -> Result<Vec<ClosedLoopResult>, crate::Error> {
        match self {
            Done::Control(r) => Ok(r),
            other => Err(other.mismatch("control")),
        }
    }

    /// The files the job wrote, which the coordinator checks by sha256.
    fn artifacts(&self) -> Vec<PathBuf> {
        match self {
            Done::Train(r) => r.seeds.iter().map(|s| s.checkpoint.clone()).collect(),
            _ => Vec::new(),
        }
    }
}

/// `job.cbor`: everything a worker needs, the spec included (as resolved, `--set` overrides applied).
#[derive(Debug, Serialize, Deserialize)]
pub struct JobFile {
    pub format: u32,
    pub spec: String,
    pub spec_dir: PathBuf,
    pub results_dir: PathBuf,
    pub device: DeviceChoice,
    /// libtorch threads of the job (its `cpus_per_task`).
    pub threads: usize,
    pub work: Work,
}

impl JobFile {
    /// The run's spec, with the files its plant names loaded from the spec's directory (a MuJoCo model, which
    /// must be the one the coordinator loaded).
    pub fn spec(&self) -> Result<ExperimentSpec, crate::Error> {
        let mut spec: ExperimentSpec =
            serde_yaml::from_str(&self.spec).map_err(|source| PipelineError::JobSpec { source })?;
        if let Some(p) = spec.plant.load(&self.spec_dir).into_iter().next() {
            return Err(PipelineError::JobPlant { field: p.field, message: p.message }.into());
        }
        Ok(spec)
    }
}

/// `result.cbor`: the outcome (or the job's own error, which is not retried: it would fail again) and the sha256
/// of every artifact.
#[derive(Debug, Serialize, Deserialize)]
pub struct ResultFile {
    pub outcome: Result<Done, String>,
    pub artifacts: Vec<(PathBuf, String)>,
    pub seconds: f64,
}

impl ResultFile {
    /// The result of `outcome`, with the sha256 of the files it names.
    pub fn new(outcome: Result<Done, crate::Error>, seconds: f64) -> Result<Self, crate::Error> {
        let mut artifacts = Vec::new();
        if let Ok(done) = &outcome {
            for path in done.artifacts() {
                let sha = sha256_file(&path).map_err(|source| crate::Error::Io {
                    action: "read",
                    path: path.clone(),
                    source,
                })?;
                artifacts.push((path, sha));
            }
        }
        Ok(Self { outcome: outcome.map_err(|e| crate::error::chain(&e)), artifacts, seconds })
    }
}

/// File names inside a job's directory.
pub const JOB_FILE: &str = "job.cbor";
pub const RESULT_FILE: &str = "result.cbor";
pub const REPORTS: &str = "reports";
pub const DECISIONS: &str = "decisions";
/// The probe's files: the coordinator's token and the worker's answer (the token's sha256).
pub const PROBE_TOKEN: &str = "token";
pub const PROBE_ANSWER: &str = "answer";

/// The `N`th report or decision file of a job.
pub fn exchange_file(dir: &Path, what: &str, n: usize) -> PathBuf {
    dir.join(what).join(format!("{n:06}.cbor"))
}

pub fn write_cbor<T: Serialize>(path: &Path, value: &T) -> Result<(), crate::Error> {
    write_file(path, &to_cbor(value)?)
}

pub(crate) fn to_cbor<T: Serialize>(value: &T) -> Result<Vec<u8>, crate::Error> {
    let mut bytes = Vec::new();
    ciborium::into_writer(value, &mut bytes)
        .map_err(|e| crate::Error::System { action: "encode a job file", reason: e.to_string() })?;
    Ok(bytes)
}

/// Writes `bytes` to `path` atomically, making its directory first; a failure names the directory or the file.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), crate::Error> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|source| crate::Error::Io {
            action: "create",
            path: dir.into(),
            source,
        })?;
    }
    write_atomic(path, bytes).map_err(|source| crate::Error::Io { action: "write", path: path.into(), source })
}

/// Reads a CBOR file; `None` while it does not exist (it is written by a rename, so it is whole once it does).
pub fn read_cbor<T: DeserializeOwned>(path: &Path) -> Result<Option<T>, crate::Error> {
    match std::fs::read(path) {
        Ok(bytes) => ciborium::from_reader(bytes.as_slice())
            .map(Some)
            .map_err(|source| PipelineError::JobFile { file: path.into(), source }.into()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(source) => Err(crate::Error::Io { action: "read", path: path.into(), source }),
    }
}
