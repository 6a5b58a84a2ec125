//! `StoreError`: everything the results database and the results-directory lock can fail at. Each message is a
//! lowercase fragment that reads after "failed to" and names the database file (or lock file) and the job, table or
//! key involved. A message says what failed; why it failed (an I/O or SQLite error) is its `source`, printed after it
//! by whoever prints the chain, never by the message itself.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("create directory {dir}")]
    CreateDir { dir: PathBuf, source: std::io::Error },

    #[error("open database {file}")]
    Open { file: PathBuf, source: Sqlite },

    #[error("open database {file}: no such file (a `moldy run` with this results directory creates it)")]
    Missing { file: PathBuf },

    #[error("open database {file}: it is not a moldy results database ({reason})")]
    NotMoldy { file: PathBuf, reason: String },

    #[error("open database {file}: it is {what}, not a database file; name a file with --db")]
    NotAFile { file: PathBuf, what: &'static str },

    #[error("open database {file}: it holds no moldy results (an empty file; a `moldy run` with it records some)")]
    Empty { file: PathBuf },

    #[error("open database {file}: it has schema version {found}, newer than this moldy's {supported}; upgrade moldy")]
    TooNew { file: PathBuf, found: i64, supported: i64 },

    #[error(
        "open database {file} read-only: it has schema version {found}, older than this moldy's {supported}; \
         a `moldy run` with this results directory migrates it"
    )]
    TooOld { file: PathBuf, found: i64, supported: i64 },

    #[error("migrate database {file} to schema version {version}")]
    Migrate { file: PathBuf, version: i64, source: Sqlite },

    /// A statement failed; `action` says what it was doing, e.g. "record model of job `k`".
    #[error("{action} in database {file}")]
    Sql { file: PathBuf, action: String, source: Sqlite },

    #[error("{action} in database {file}: the database was opened read-only")]
    ReadOnly { file: PathBuf, action: &'static str },

    /// `moldy query sql` refused the text before running it.
    #[error("run query on database {file}: {reason}")]
    Query { file: PathBuf, reason: String },

    #[error("query experiment `{name}` in database {file}: no such experiment (recorded: {known})")]
    UnknownExperiment { file: PathBuf, name: String, known: String },

    /// A report of the latest experiment, from a database that holds none.
    #[error("query database {file}: no experiment has been run yet")]
    NoExperiment { file: PathBuf },

    #[error("begin job `{key}` in database {file}: it is already done, and done jobs are never redone")]
    JobDone { file: PathBuf, key: String },

    #[error("begin job `{key}` as a {requested} job in database {file}: it is recorded as a {recorded} job")]
    JobKind { file: PathBuf, key: String, recorded: String, requested: String },

    /// The operation needs a running job; `found` is the job's state, or "not recorded".
    #[error("{action} job `{key}` in database {file}: the job is {found}, not running")]
    NotRunning { file: PathBuf, action: &'static str, key: String, found: String },

    #[error("{action} in database {file}: run {run} is not recorded")]
    NoSuchRun { file: PathBuf, action: &'static str, run: i64 },

    #[error("{action} in database {file}: no model is recorded for train job `{model_job}`")]
    NoSuchModel { file: PathBuf, action: String, model_job: String },

    #[error("{action} trajectory `{name}` of job `{job}` in database {file}: {reason}")]
    Trajectory { file: PathBuf, action: &'static str, job: String, name: String, reason: String },

    /// A stored value does not decode (hand-edited or corrupt database).
    #[error("read table `{table}` in database {file}: {reason}")]
    Decode { file: PathBuf, table: &'static str, reason: String },

    #[error(
        "lock results directory: {lock} is held by {holder}; wait for that `moldy run` to end, or give this one \
         another --results directory"
    )]
    Locked { lock: PathBuf, holder: String },

    #[error("lock results directory with {lock}")]
    Lock { lock: PathBuf, source: std::io::Error },
}

/// A failed SQLite call, as the source of a [`StoreError`]: rusqlite's error, which already says SQLite's message
/// (or, where SQLite gave none, its result code). rusqlite's own source, the bare result code ("Error code 1: SQL
/// logic error" after "no such table: x"), adds nothing to that, so the chain ends here.
#[derive(Debug)]
pub struct Sqlite(pub rusqlite::Error);

impl std::fmt::Display for Sqlite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl std::error::Error for Sqlite {}

impl StoreError {
    /// The user's input is at fault (a newer or foreign database, a bad query, a held lock): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            StoreError::TooNew { .. }
                | StoreError::NotMoldy { .. }
                | StoreError::Missing { .. }
                | StoreError::NotAFile { .. }
                | StoreError::Empty { .. }
                | StoreError::UnknownExperiment { .. }
                | StoreError::NoExperiment { .. }
                | StoreError::Query { .. }
                | StoreError::Locked { .. }
        )
    }

    /// Maps a failed statement to `Sql`, for `map_err`: `stmt.execute(..).map_err(StoreError::sql(file, "…"))`.
    pub(super) fn sql(file: &Path, action: impl Into<String>) -> impl FnOnce(rusqlite::Error) -> StoreError {
        let (file, action) = (file.to_path_buf(), action.into());
        move |source| StoreError::Sql { file, action, source: Sqlite(source) }
    }
}
