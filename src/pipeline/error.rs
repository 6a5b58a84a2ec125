//! `PipelineError`: what the pipeline's own code fails at (a job's work, the Slurm executor and its workers, the
//! device), as distinct from the stage libraries it calls, whose errors pass through typed. Each message says what
//! failed and carries what it is about (the job, the file, the value); a cause is its `source`, never repeated in
//! the message. The top [`crate::Error`] carries it (boxed, since the pipeline sits above that module) with the exit
//! code [`PipelineError::exit_code`] gives.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    // The spec or the command asks for what cannot be done: bad input, nothing of it ran.
    /// `cuda:N` names a device libtorch does not see.
    #[error("use device cuda:{index}: libtorch sees {count} CUDA device(s) (try --device cpu or auto)")]
    NoDevice { index: usize, count: usize },

    /// A stage needs to simulate a plant that has no simulator (a recorded robot); `reason` says why it has none.
    #[error("{needed_by}: {reason}")]
    NoSimulator { needed_by: &'static str, reason: String },

    /// The analytical baseline of a plant that has no simulator; `reason` says why it has none.
    #[error("{reason}")]
    NoBaseline { reason: String },

    /// Hyperparameters (a tuned or a study's value) that do not apply to the `train` section.
    #[error("{reason}")]
    Params { reason: String },

    /// The tuning study cannot be set up from the spec's `tune` section and the trials recorded so far.
    #[error(transparent)]
    Study(crate::tune::TuneError),

    /// The dry run cannot size the networks a study trains.
    #[error("the tuning space gives no network shape")]
    NoNetworkShape,

    /// `train.start_from` names an experiment, but there is no results database to find it in.
    #[error("train.start_from: there is no results database at {} to find experiment `{experiment}` in", db.display())]
    StartNoDatabase { experiment: String, db: PathBuf },

    /// `train.start_from` names a configuration of which the database holds no trained model.
    #[error(
        "train.start_from: experiment `{experiment}` has no trained models of level `{level}` ({source_kind}) in {}",
        db.display()
    )]
    StartNoModels { experiment: String, level: String, source_kind: crate::store::HparamSource, db: PathBuf },

    /// The tune stage's work without a `tune` section.
    #[error("tuning needs a `tune` section")]
    NoTuneSection,

    #[error("tune.objective: open_loop_iae needs simulated data")]
    OpenLoopNeedsSimulation,

    /// The spec's control section cannot be set up on this plant (states, reference, NEMPC options).
    #[error(transparent)]
    ControlSetup(crate::control::ControlError),

    /// The checkpoints a control job names do not load for the plant.
    #[error(transparent)]
    Checkpoints(crate::model::ModelError),

    /// `moldy worker DIR` on a directory the coordinator did not write.
    #[error("{}: no {file} (not a moldy job directory)", dir.display())]
    NotAJobDir { dir: PathBuf, file: &'static str },

    /// A job file written by another version of moldy.
    #[error(
        "{}: a job file of format {found}, and this moldy reads format {supported}: the coordinator and the \
         workers must run the same moldy",
        file.display()
    )]
    JobFormat { file: PathBuf, found: u32, supported: u32 },

    #[error("{}: not a moldy job file of this version", file.display())]
    JobFile { file: PathBuf, source: ciborium::de::Error<std::io::Error> },

    #[error("the job's spec")]
    JobSpec { source: serde_yaml::Error },

    #[error("the job's spec: {field}: {message}")]
    JobPlant { field: String, message: String },

    #[error(
        "slurm: the probe job {job} did not answer within {seconds} s (resources.executor.probe_timeout); is the \
         queue that long?"
    )]
    ProbeTimeout { job: String, seconds: f64 },

    /// The probe job ended without reading the token the coordinator wrote into the results directory.
    #[error(
        "slurm: the workers cannot see the results directory {} (or cannot run {}): the probe job {job} ended \
         {ended} without reading the token written there{}; put the results on a filesystem every node mounts \
         (--results)",
        results_dir.display(),
        exe.display(),
        output_said(output)
    )]
    ProbeUnseen { results_dir: PathBuf, exe: PathBuf, job: String, ended: Ended, output: String },

    // A run that failed: exit code 1.
    /// A Slurm job ended without a result as often as the retries allow.
    #[error(
        "slurm: Slurm job {job} ended {ended} without a result; {attempts} attempt(s), resources.executor.retries: \
         {retries}; its output is in {output_dir}"
    )]
    NoResult { job: String, ended: Ended, attempts: usize, retries: usize, output_dir: String },

    /// A file a worker's result names is not the file it wrote.
    #[error("slurm: Slurm job {job}: {} has sha256 {found}, the worker wrote {written}", file.display())]
    ArtifactChanged { job: String, file: PathBuf, found: String, written: String },

    /// A result file of another kind of work than the job's.
    #[error("slurm: a {wanted} job's result holds a {found} result")]
    ResultKind { wanted: &'static str, found: &'static str },

    #[error(
        "slurm: a resubmitted tuning job reported other values than its first attempt at report {report} (workers \
         on different CPUs?); its trials cannot be judged twice"
    )]
    ReportsDiffer { report: usize },

    /// The work of job `key` failed on its Slurm worker; `message` is that failure as the worker printed it.
    #[error("{message}")]
    Remote { key: String, message: String },

    /// An objective asked for what it does not compute.
    #[error("the validation loss comes from training, not from a rollout")]
    NotARollout,

    // A job found missing what an earlier job of the run should have produced: it is recorded as failed and the
    // run goes on (exit code 1).
    #[error("the dataset read before the run")]
    NoDataset,

    #[error("tuning {level}: every trial failed")]
    EveryTrialFailed { level: String },

    #[error("tuning {level} recorded no complete trial")]
    NoCompleteTrial { level: String },

    /// The tuning of the configuration's own level chose nothing.
    #[error("its tuning failed")]
    NotTuned,

    /// The tuning a uniform configuration takes its values from chose nothing.
    #[error("tuning {level} failed")]
    SourceNotTuned { level: String },

    #[error("no trained model to control (all diverged?)")]
    NoTrainedModel,
}

/// How a Slurm job ended: its state as a word (`failed`, `timed out`) and Slurm's reason, empty when it gave none.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ended {
    pub state: String,
    pub reason: String,
}

impl std::fmt::Display for Ended {
    /// `failed (NonZeroExitCode)`, or the state alone when Slurm gave no reason.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.reason.is_empty() {
            write!(f, "{}", self.state)
        } else {
            write!(f, "{} ({})", self.state, self.reason)
        }
    }
}

fn output_said(output: &str) -> String {
    if output.trim().is_empty() {
        String::new()
    } else {
        format!("; its output: {}", output.trim())
    }
}

impl PipelineError {
    /// 2 when the spec, the command or the files it names are at fault, 1 when the run failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            PipelineError::NoDevice { .. }
            | PipelineError::NoSimulator { .. }
            | PipelineError::NoTuneSection
            | PipelineError::StartNoDatabase { .. }
            | PipelineError::StartNoModels { .. }
            | PipelineError::NoBaseline { .. }
            | PipelineError::Params { .. }
            | PipelineError::Study(_)
            | PipelineError::NoNetworkShape
            | PipelineError::OpenLoopNeedsSimulation
            | PipelineError::ControlSetup(_)
            | PipelineError::Checkpoints(_)
            | PipelineError::NotAJobDir { .. }
            | PipelineError::JobFormat { .. }
            | PipelineError::JobFile { .. }
            | PipelineError::JobSpec { .. }
            | PipelineError::JobPlant { .. }
            | PipelineError::ProbeTimeout { .. }
            | PipelineError::ProbeUnseen { .. } => 2,
            PipelineError::NoResult { .. }
            | PipelineError::ArtifactChanged { .. }
            | PipelineError::ResultKind { .. }
            | PipelineError::ReportsDiffer { .. }
            | PipelineError::Remote { .. }
            | PipelineError::NotARollout
            | PipelineError::NoDataset
            | PipelineError::EveryTrialFailed { .. }
            | PipelineError::NoCompleteTrial { .. }
            | PipelineError::NotTuned
            | PipelineError::SourceNotTuned { .. }
            | PipelineError::NoTrainedModel => 1,
        }
    }

    /// Whether a job found missing what an earlier job should have produced (a failed tuning, every model
    /// diverged), rather than failing itself.
    pub fn is_missing(&self) -> bool {
        matches!(
            self,
            PipelineError::NoDataset
                | PipelineError::EveryTrialFailed { .. }
                | PipelineError::NoCompleteTrial { .. }
                | PipelineError::NotTuned
                | PipelineError::SourceNotTuned { .. }
                | PipelineError::NoTrainedModel
        )
    }

    /// The pipeline error `e` is, if it is one.
    pub fn of(e: &crate::Error) -> Option<&PipelineError> {
        match e {
            crate::Error::Pipeline(boxed) => boxed.downcast_ref(),
            _ => None,
        }
    }
}

impl From<PipelineError> for crate::Error {
    fn from(e: PipelineError) -> Self {
        crate::Error::Pipeline(crate::error::Boxed::new(e.exit_code(), e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ended(state: &str, reason: &str) -> Ended {
        Ended { state: state.into(), reason: reason.into() }
    }

    /// What each error prints, whole chain included, and its exit code: (error, the printed line, exit code).
    #[test]
    fn each_error_prints_its_chain_once_with_its_exit_code() {
        let yaml = serde_yaml::from_str::<u32>("[").unwrap_err();
        let yaml_text = yaml.to_string();
        let cases: Vec<(PipelineError, String, u8)> = vec![
            (
                PipelineError::NoDevice { index: 3, count: 1 },
                "use device cuda:3: libtorch sees 1 CUDA device(s) (try --device cpu or auto)".into(),
                2,
            ),
            (
                PipelineError::NoSimulator { needed_by: "control trials", reason: "a recorded robot".into() },
                "control trials: a recorded robot".into(),
                2,
            ),
            (
                PipelineError::ControlSetup(crate::control::ControlError::Pid { reason: "no gains".into() }),
                "build the PID: no gains".into(),
                2,
            ),
            (PipelineError::JobSpec { source: yaml }, format!("the job's spec: {yaml_text}"), 2),
            (
                PipelineError::JobFormat { file: "d/job.cbor".into(), found: 7, supported: 1 },
                "d/job.cbor: a job file of format 7, and this moldy reads format 1: the coordinator and the workers \
                 must run the same moldy"
                    .into(),
                2,
            ),
            (
                PipelineError::ProbeUnseen {
                    results_dir: "/scratch/r".into(),
                    exe: "/bin/moldy".into(),
                    job: "12".into(),
                    ended: ended("failed", "NonZeroExitCode"),
                    output: " no such file \n".into(),
                },
                "slurm: the workers cannot see the results directory /scratch/r (or cannot run /bin/moldy): the probe \
                 job 12 ended failed (NonZeroExitCode) without reading the token written there; its output: no such \
                 file; put the results on a filesystem every node mounts (--results)"
                    .into(),
                2,
            ),
            (
                PipelineError::NoResult {
                    job: "41".into(),
                    ended: ended("timed out", ""),
                    attempts: 3,
                    retries: 2,
                    output_dir: "r/slurm/k".into(),
                },
                "slurm: Slurm job 41 ended timed out without a result; 3 attempt(s), resources.executor.retries: 2; \
                 its output is in r/slurm/k"
                    .into(),
                1,
            ),
            (
                PipelineError::Remote { key: "train/ab".into(), message: "write checkpoint m: disk full".into() },
                "write checkpoint m: disk full".into(),
                1,
            ),
        ];
        let missing = vec![
            (PipelineError::EveryTrialFailed { level: "mse".into() }, "tuning mse: every trial failed".into(), 1),
            (PipelineError::SourceNotTuned { level: "loss=mse".into() }, "tuning loss=mse failed".into(), 1),
            (PipelineError::NoTrainedModel, "no trained model to control (all diverged?)".into(), 1),
        ];
        for (error, printed, code) in cases.into_iter().chain(missing) {
            let top = crate::Error::from(error);
            assert_eq!(top.exit_code(), code, "{printed}");
            assert_eq!(crate::error::chain(&top), printed);
        }
    }

    /// The dry run tells a job that waits for an earlier one's result from one that fails.
    #[test]
    fn a_missing_result_is_told_from_a_failure() {
        let waits = crate::Error::from(PipelineError::NotTuned);
        let fails = crate::Error::from(PipelineError::NoNetworkShape);
        assert!(PipelineError::of(&waits).is_some_and(PipelineError::is_missing));
        assert!(PipelineError::of(&fails).is_some_and(|e| !e.is_missing()));
        assert_eq!(fails.exit_code(), 2);
        assert!(PipelineError::of(&crate::Error::Interrupted).is_none());
    }

    /// A cause is the source, not part of the message: a caller can reach it by type.
    #[test]
    fn the_cause_of_a_job_file_that_does_not_read_is_its_source() {
        let cbor = ciborium::from_reader::<u32, _>(&b"\xff"[..]).unwrap_err();
        let top = crate::Error::from(PipelineError::JobFile { file: "d/job.cbor".into(), source: cbor });
        assert_eq!(top.to_string(), "d/job.cbor: not a moldy job file of this version");
        let cause = std::error::Error::source(&top).expect("the decoding error is the source");
        assert!(cause.downcast_ref::<ciborium::de::Error<std::io::Error>>().is_some(), "{cause}");
        let crate::Error::Pipeline(boxed) = &top else { panic!("not a pipeline error: {top:?}") };
        assert!(matches!(boxed.downcast_ref::<PipelineError>(), Some(PipelineError::JobFile { .. })));
    }
}
