//! `FigureError`: what rendering the figures can fail at. A missing piece of the results (no PID trial, no tuning)
//! is not an error: it is left out of the figure and named in the report's notes. Each message reads after "failed
//! to", like the store's.

use std::path::PathBuf;

use crate::store::StoreError;

#[derive(Debug, thiserror::Error)]
pub enum FigureError {
    /// Opening or reading the results database failed (an unknown experiment is reported here too).
    #[error(transparent)]
    Store(#[from] StoreError),

    #[error(transparent)]
    UnknownFigure(#[from] super::kind::UnknownFigure),

    #[error("create the figures directory {dir}")]
    CreateDir { dir: PathBuf, source: std::io::Error },

    #[error("draw figure `{figure}` into {file}: {reason}")]
    Draw { figure: &'static str, file: PathBuf, reason: String },

    #[error("write figure file {file}")]
    Write { file: PathBuf, source: std::io::Error },

    #[error("load the bundled font DejaVu Sans: {0}")]
    Font(String),

    /// A row read back from the database does not have the shape the schema documents.
    #[error("read the results of experiment `{experiment}` for the figures: {reason}")]
    Results { experiment: String, reason: String },
}

impl FigureError {
    /// Whether the user asked for something that does not exist (exit code 2) rather than rendering having failed.
    pub fn is_bad_input(&self) -> bool {
        match self {
            FigureError::Store(e) => e.is_bad_input(),
            FigureError::UnknownFigure(_) => true,
            // `--out` names a file, or a place where no directory can be made.
            FigureError::CreateDir { source, .. } | FigureError::Write { source, .. } => {
                crate::util::hash::path_at_fault(source)
            }
            _ => false,
        }
    }
}
