//! Errors of the model stage, naming the spec key, checkpoint file or member involved.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("configure training: `{field}`: {reason}")]
    Config { field: &'static str, reason: String },
    #[error("write checkpoint {file}: {reason}")]
    Write { file: PathBuf, reason: String },
    #[error("load checkpoint {file}: {reason}")]
    Checkpoint { file: PathBuf, reason: String },
}

impl ModelError {
    /// A bad checkpoint or configuration is the user's input; exit code 2.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, ModelError::Write { .. })
    }
}
