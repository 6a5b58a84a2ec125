//! Spec errors: each names the file with line and column (or the `--set` argument), the field path, and what is wrong.

use std::fmt;
use std::path::PathBuf;

use super::position::Location;

/// Where a bad value came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Origin {
    File {
        file: PathBuf,
        location: Location,
    },
    /// A `--set PATH=VALUE` argument, as the user typed it.
    Override(String),
    /// A command-line flag that sets a spec key (`--duration -5` sets `emulator.duration`), as given.
    Flag(String),
}

impl fmt::Display for Origin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Origin::File { file, location } => write!(f, "{}:{}:{}", file.display(), location.line, location.column),
            Origin::Override(raw) => write!(f, "--set {raw}"),
            Origin::Flag(shown) => write!(f, "{shown}"),
        }
    }
}

/// One problem with a spec.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SpecError {
    #[error("read spec file {file}: {reason}")]
    Read { file: PathBuf, reason: String },
    #[error("{origin}: {}{message}", field_prefix(.field))]
    Invalid { origin: Origin, field: String, message: String },
    #[error("parse --set {raw}: {message}")]
    BadOverride { raw: String, message: String },
}

fn field_prefix(field: &str) -> String {
    if field.is_empty() {
        String::new()
    } else {
        format!("{field}: ")
    }
}

impl SpecError {
    /// The field path this error is about, empty for file-level problems.
    pub fn field(&self) -> &str {
        match self {
            SpecError::Invalid { field, .. } => field,
            _ => "",
        }
    }
}

/// All problems found in one spec, reported together like a compiler does.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SpecErrors(pub Vec<SpecError>);

impl fmt::Display for SpecErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for SpecErrors {}

impl From<SpecError> for SpecErrors {
    fn from(e: SpecError) -> Self {
        SpecErrors(vec![e])
    }
}
