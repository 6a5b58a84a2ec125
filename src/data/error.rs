//! Errors of the data stage, each naming the file and, where it applies, the row and column.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("read data file {file}: {reason}")]
    Read { file: PathBuf, reason: String },
    #[error("{file}: the file holds no data rows")]
    Empty { file: PathBuf },
    #[error("{file}: {reason}")]
    Format { file: PathBuf, reason: String },
    #[error("{file}: row {row}: expected {expected} columns, found {found}")]
    Ragged { file: PathBuf, row: usize, expected: usize, found: usize },
    #[error("{file}: row {row}, column `{column}`: {reason}")]
    Cell { file: PathBuf, row: usize, column: String, reason: String },
    #[error("{file}: column `{column}` named by `{field}` is not in the file (columns: {available})")]
    MissingColumn { file: PathBuf, column: String, field: &'static str, available: String },
    #[error("{file}: `{field}`: {reason}")]
    Mismatch { file: PathBuf, field: &'static str, reason: String },
    #[error("{what}: {reason}")]
    Generate { what: String, reason: String },
    #[error(transparent)]
    Bag(#[from] moldy_recordings::bag::BagError),
    #[error("{file}: {reason}")]
    Session { file: PathBuf, reason: String },
    #[error("data.files: `{pattern}` {reason}")]
    Glob { pattern: String, reason: String },
    #[error("write dataset {dir}: {reason}")]
    Write { dir: PathBuf, reason: String },
    #[error("load cached dataset {dir}: {reason}")]
    Corrupt { dir: PathBuf, reason: String },
}

impl DataError {
    /// Bad input deserves exit code 2; failures of our own (writes, generation) deserve 1.
    pub fn is_bad_input(&self) -> bool {
        !matches!(self, DataError::Generate { .. } | DataError::Write { .. } | DataError::Corrupt { .. })
    }
}
