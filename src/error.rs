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
    /// Some other input is wrong (a CLI value, a data file, a checkpoint); nothing was written.
    #[error("{0}")]
    BadInput(String),
    /// Something failed while running.
    #[error("{0}")]
    Run(String),
    /// Ctrl-C or SIGTERM stopped the work before it finished; nothing of it was recorded as done.
    #[error("finish: interrupted by Ctrl-C or SIGTERM")]
    Interrupted,
}

impl Error {
    /// Refuses a results path that exists and is not a directory (the user's input at fault), writing nothing.
    pub fn check_results_dir(dir: &std::path::Path) -> Result<(), Error> {
        if dir.exists() && !dir.is_dir() {
            return Err(Error::ResultsDir {
                dir: dir.to_path_buf(),
                reason: "it exists and is not a directory; name a directory with --results".into(),
            });
        }
        Ok(())
    }

    /// Creates the results directory `dir`: a path that is a file, or that cannot be created, is bad input.
    pub fn create_results_dir(dir: &std::path::Path) -> Result<(), Error> {
        Error::check_results_dir(dir)?;
        std::fs::create_dir_all(dir)
            .map_err(|e| Error::ResultsDir { dir: dir.to_path_buf(), reason: format!("cannot create it: {e}") })
    }

    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Spec(_) | Error::Isa(_) | Error::ResultsDir { .. } | Error::BadInput(_) => 2,
            Error::Data(e) if e.is_bad_input() => 2,
            Error::Data(_) => 1,
            Error::Store(e) if e.is_bad_input() => 2,
            Error::Store(_) => 1,
            Error::Figures(e) if e.is_bad_input() => 2,
            Error::Figures(_) => 1,
            Error::Run(_) => 1,
            // 128 + SIGINT, as a shell reports a process that Ctrl-C stopped.
            Error::Interrupted => 130,
        }
    }
}
