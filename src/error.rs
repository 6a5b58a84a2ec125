//! The library's top-level error: what went wrong, and which exit code that deserves (2 bad input, 1 failed
//! run, 130 interrupted).

use crate::data::DataError;
use crate::spec::SpecErrors;
use crate::store::StoreError;

/// An error a command ends with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The spec (file or `--set`) is wrong; nothing was run or written.
    #[error("{0}")]
    Spec(#[from] SpecErrors),
    /// A data file is wrong (bad input), or building a dataset failed.
    #[error("{0}")]
    Data(#[from] DataError),
    /// The results database refused or failed.
    #[error("{0}")]
    Store(#[from] StoreError),
    /// Rendering figures failed.
    #[error("{0}")]
    Figures(#[from] crate::figures::FigureError),
    /// `MOLDY_ISA` names no instruction-set level.
    #[error("{0}")]
    Isa(#[from] moldy_kernels::isa::UnknownLevel),
    /// The results directory is a file, or cannot be created; nothing was written.
    #[error("use results directory {}: {reason}", dir.display())]
    ResultsDir { dir: std::path::PathBuf, reason: String },
    /// Training, saving or loading a model failed (bad input when the model's own checks say so: a checkpoint that
    /// does not fit, an option that does not apply).
    #[error(transparent)]
    Model(#[from] crate::model::ModelError),
    /// The tuning study refused a call (a trial told twice, an exhausted grid).
    #[error(transparent)]
    Tune(#[from] crate::tune::TuneError),
    /// A closed-loop trial could not run.
    #[error(transparent)]
    Control(#[from] crate::control::ControlError),
    /// Live control or the emulator could not start, or their link failed (`source` is a `live::LiveError`; boxed,
    /// since live control sits above this module).
    #[error("live control")]
    Live {
        bad_input: bool,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A path the user named cannot be used as asked (a directory where a file goes, a parent that does not exist,
    /// a read-only or pseudo file system, a name too long); nothing was written.
    #[error("{action} {}: {source}", path.display())]
    BadPath {
        action: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file or directory could not be written.
    #[error("{action} {}: {source}", path.display())]
    Io {
        action: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The operating system refused a thread or a signal handler.
    #[error("{action}: {reason}")]
    System { action: &'static str, reason: String },
    /// A job found missing what an earlier job of the run should have produced (its tuning failed, every model
    /// diverged); it is recorded as failed and the run goes on.
    #[error("{0}")]
    Missing(String),
    /// Some trials of `moldy control` failed; `report` is the table of all of them.
    #[error("{report}{failed} trial(s) failed")]
    TrialsFailed { report: String, failed: usize },
    /// Some other input is wrong (a CLI value, a data file, a checkpoint); nothing was written.
    #[error("{0}")]
    BadInput(String),
    /// Slurm cannot take the run's jobs (no `sbatch`, no controller, options it refuses: bad input), or one of its
    /// commands failed.
    #[error("slurm: {0}")]
    Cluster(#[from] crate::cluster::ClusterError),
    /// A Slurm job ended without a result after its retries, or its result does not check out.
    #[error("slurm: {0}")]
    Slurm(String),
    /// A Slurm job's own error, as its worker reported it.
    #[error("{0}")]
    Remote(String),
    /// Ctrl-C or SIGTERM stopped the work before it finished; nothing of it was recorded as done.
    #[error("finish: interrupted by Ctrl-C or SIGTERM")]
    Interrupted,
}

impl Error {
    /// The error of `action` on the user's `path`: [`Error::BadPath`] when the path is at fault, else [`Error::Io`].
    pub fn on_path(action: &'static str, path: &std::path::Path, source: std::io::Error) -> Error {
        let path = path.to_path_buf();
        if crate::util::hash::path_at_fault(&source) {
            Error::BadPath { action, path, source }
        } else {
            Error::Io { action, path, source }
        }
    }

    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Spec(_) | Error::Isa(_) | Error::ResultsDir { .. } | Error::BadInput(_) | Error::BadPath { .. } => 2,
            Error::Cluster(e) if e.is_bad_input() => 2,
            Error::Data(e) if e.is_bad_input() => 2,
            Error::Data(_) => 1,
            Error::Store(e) if e.is_bad_input() => 2,
            Error::Store(_) => 1,
            Error::Figures(e) if e.is_bad_input() => 2,
            Error::Live { bad_input: true, .. } => 2,
            Error::Live { .. } => 1,
            Error::Figures(_) => 1,
            Error::Model(e) if e.is_bad_input() => 2,
            Error::Model(_)
            | Error::Tune(_)
            | Error::Control(_)
            | Error::Io { .. }
            | Error::System { .. }
            | Error::Missing(_)
            | Error::TrialsFailed { .. }
            | Error::Cluster(_)
            | Error::Slurm(_)
            | Error::Remote(_) => 1,
            // 128 + SIGINT, as a shell reports a process that Ctrl-C stopped.
            Error::Interrupted => 130,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelError;

    #[test]
    fn a_caller_tells_a_model_failure_from_a_full_disk_by_type_and_source() {
        let disk = Error::Io {
            action: "write",
            path: "out/traj.csv".into(),
            source: std::io::Error::from(std::io::ErrorKind::StorageFull),
        };
        assert_eq!(disk.exit_code(), 1);
        let cause = std::error::Error::source(&disk).and_then(|s| s.downcast_ref::<std::io::Error>());
        assert_eq!(cause.map(std::io::Error::kind), Some(std::io::ErrorKind::StorageFull));
        assert!(disk.to_string().starts_with("write out/traj.csv: "), "{disk}");
        let bad: Error = ModelError::Checkpoint { file: "m.safetensors".into(), reason: "no such file".into() }.into();
        assert!(matches!(bad, Error::Model(ModelError::Checkpoint { .. })));
        assert_eq!(bad.exit_code(), 2, "a checkpoint that does not load is bad input");
        let failed: Error = ModelError::Write { file: "m.safetensors".into(), reason: "disk full".into() }.into();
        assert_eq!(failed.exit_code(), 1);
        let tune: Error = crate::tune::TuneError::GridExhausted { number: 4, size: 4 }.into();
        assert!(matches!(tune, Error::Tune(_)) && tune.exit_code() == 1);
    }
}
