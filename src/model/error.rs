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
    /// A model fine-tuning starts from (`train.start_from`) was trained on other signals, another target or
    /// normalization (`against` "dataset"), or with other layer sizes or another activation (`against` "training").
    #[error(
        "train.start_from: {} was trained with {what} {theirs}, this {against} has {ours}; fine-tuning needs the same",
        file.display()
    )]
    StartMismatch { file: PathBuf, what: &'static str, theirs: String, against: &'static str, ours: String },
    /// The directory `train.start_from.checkpoint` names cannot be listed (the cause is part of the message, not a
    /// source, so that it prints once).
    #[error("train.start_from: {}: {cause}", path.display())]
    StartUnreadable { path: PathBuf, cause: std::io::Error },
    #[error("train.start_from: {} holds no .safetensors checkpoint", path.display())]
    StartEmpty { path: PathBuf },
    #[error("train.start_from: {} is not a checkpoint file or directory", path.display())]
    StartMissing { path: PathBuf },
}

impl ModelError {
    /// A bad checkpoint or configuration is the user's input; exit code 2.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, ModelError::Write { .. })
    }
}
