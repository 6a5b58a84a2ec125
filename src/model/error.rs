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
    /// The checkpoint's model card disagrees with itself, its tensors or the plant it is used with.
    #[error("load checkpoint {}: {problem}", file.display())]
    Card { file: PathBuf, problem: super::card::CardError },
}

impl ModelError {
    /// A bad checkpoint or configuration is the user's input; exit code 2.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, ModelError::Write { .. })
    }
}
