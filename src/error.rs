//! The library's top-level error: what went wrong, and which exit code that deserves (2 bad input, 1 failed
//! run, 130 interrupted).

use std::path::PathBuf;

use crate::data::DataError;
use crate::spec::SpecErrors;
use crate::store::StoreError;

/// An error a command ends with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The spec (file or `--set`) is wrong; nothing was run or written.
    #[error(transparent)]
    Spec(#[from] SpecErrors),
    /// A data file is wrong (bad input), or building a dataset failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The results database refused or failed.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Rendering figures failed.
    #[error(transparent)]
    Figures(#[from] crate::figures::FigureError),
    /// The dashboard could not listen or stop cleanly.
    #[error(transparent)]
    Serve(#[from] crate::serve::ServeError),
    /// `MOLDY_ISA` names no instruction-set level.
    #[error(transparent)]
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
    #[error("{action} {}", path.display())]
    BadPath {
        action: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file or directory could not be written.
    #[error("{action} {}", path.display())]
    Io {
        action: &'static str,
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The operating system refused a thread or a signal handler.
    #[error("{action}: {reason}")]
    System { action: &'static str, reason: String },
    /// Some trials of `moldy control` failed; `report` is the table of all of them.
    #[error("{report}{failed} trial(s) failed")]
    TrialsFailed { report: String, failed: usize },
    /// A command's flags, or a file it names, are wrong; nothing was run or written.
    #[error(transparent)]
    Usage(#[from] UsageError),
    /// What live control or the emulator was asked to drive cannot be driven (a `live::Refusal`, boxed since live
    /// control sits above this module); bad input, checked before the link opens.
    #[error(transparent)]
    Refused(Boxed),
    /// Slurm cannot take the run's jobs (no `sbatch`, no controller, options it refuses: bad input), or one of its
    /// commands failed.
    #[error("slurm")]
    Cluster(#[from] crate::cluster::ClusterError),
    /// A job's work, the Slurm executor or the device choice failed (a `pipeline::PipelineError`, boxed since the
    /// pipeline sits above this module); it keeps the exit code that error gives.
    #[error(transparent)]
    Pipeline(Boxed),
    /// Ctrl-C or SIGTERM stopped the work before it finished; nothing of it was recorded as done.
    #[error("finish: interrupted by Ctrl-C or SIGTERM")]
    Interrupted,
}

/// What a command's flags, or the files it names, got wrong (bad input, exit code 2). Each names the flag, file or
/// value.
#[derive(Debug, thiserror::Error)]
pub enum UsageError {
    /// `moldy init` never overwrites.
    #[error("write {}: the file exists, and `moldy init` never overwrites (choose another NAME or --out)", path.display())]
    Exists { path: PathBuf },
    /// The file the command writes could not be written where the user asked.
    #[error("write {}", path.display())]
    Write { path: PathBuf, source: std::io::Error },
    /// `--db` on a command that writes no database would be silently ignored.
    #[error("`moldy {command}` writes no results database, so `--db {}` would have no effect; leave it out", db.display())]
    NoDatabase { command: &'static str, db: PathBuf },
    /// A state given on the command line (`flag`'s `index`-th value, from 1) is not a finite number.
    #[error("{flag}: value {index} is {value}: a state must be a finite number")]
    NotFinite { flag: &'static str, index: usize, value: f64 },
    /// Another number of states than the plant has.
    #[error("use --x0: {given} values given, the {plant} plant has {} states ({})", states.len(), states.join(", "))]
    StateCount { given: usize, plant: String, states: Vec<String> },
    #[error("simulate with --dt {dt} and --substeps {substeps}: both must be positive")]
    Step { dt: f64, substeps: usize },
    /// A command file's `time` column, which gives the period, steps unevenly at row `line`.
    #[error(
        "{}: row {line}: the `time` column is not evenly spaced ({gap} s after {step} s steps); give the period with \
         --dt",
        file.display()
    )]
    UnevenTime { file: PathBuf, line: usize, gap: f64, step: f64 },
    /// A command file without a column for one of the plant's inputs.
    #[error(
        "read {}: no column `{column}` (the {plant} plant's inputs are {}; columns: {})",
        file.display(),
        inputs.join(", "),
        columns.join(", ")
    )]
    NoInputColumn { file: PathBuf, column: String, plant: String, inputs: Vec<String>, columns: Vec<String> },
    /// The spec's `schedule` section cannot make a schedule.
    #[error("{}: schedule: {reason}", spec.display())]
    Schedule { spec: PathBuf, reason: String },
    /// `moldy live` without anything to drive the robot with.
    #[error(
        "say what to drive: --configuration LEVEL/SOURCE or --model PATH (NEMPC), --pid, or --schedule FILE --out \
         FILE.mcap"
    )]
    NothingToDrive,
    #[error("query compare --alpha {alpha}: must be between 0 and 1")]
    Alpha { alpha: f64 },
    /// `moldy bench NAME` with a name that is none of `known`.
    #[error("run benchmark `{name}`: unknown (allowed: {})", known.join(", "))]
    UnknownBench { name: String, known: &'static [&'static str] },
    /// The length of each live benchmark row.
    #[error("--seconds {seconds}: must be a positive number")]
    Seconds { seconds: f64 },
}

/// An error of a layer above this module, boxed so that this module need not name its type, with the exit code that
/// type gives it. It says what the boxed error says, and its sources are the boxed error's.
#[derive(Debug)]
pub struct Boxed {
    exit_code: u8,
    error: Box<dyn std::error::Error + Send + Sync>,
}

impl Boxed {
    pub fn new(exit_code: u8, error: impl std::error::Error + Send + Sync + 'static) -> Boxed {
        Boxed { exit_code, error: Box::new(error) }
    }

    /// The boxed error, when it is a `T`.
    pub fn downcast_ref<T: std::error::Error + 'static>(&self) -> Option<&T> {
        self.error.downcast_ref()
    }
}

impl std::fmt::Display for Boxed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.error.fmt(f)
    }
}

impl std::error::Error for Boxed {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.error.source()
    }
}

/// `err` and its sources joined by ": " (the results crate's, which the dashboard uses too).
pub use moldy_results::util::chain;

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
            Error::Spec(_) | Error::Isa(_) | Error::ResultsDir { .. } | Error::Usage(_) | Error::BadPath { .. } => 2,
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
            | Error::TrialsFailed { .. }
            | Error::Cluster(_)
            | Error::Serve(_) => 1,
            Error::Pipeline(e) | Error::Refused(e) => e.exit_code,
            // 128 + SIGINT, as a shell reports a process that Ctrl-C stopped.
            Error::Interrupted => 130,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelError;

    /// Each link of `err`'s chain, and whether its message already says what its source says.
    fn repeats(err: &dyn std::error::Error) -> Option<String> {
        let mut link = err;
        while let Some(source) = link.source() {
            if link.to_string().contains(&source.to_string()) {
                return Some(format!("`{link}` repeats its source `{source}`"));
            }
            link = source;
        }
        None
    }

    /// (error, the line `moldy` prints for it after `error: `, its exit code). Every message says what failed and
    /// leaves why to its source, so the chain says each part once.
    #[test]
    fn each_error_prints_what_failed_then_why_once_with_its_exit_code() {
        let denied = || std::io::Error::from(std::io::ErrorKind::PermissionDenied);
        let why = denied().to_string();
        let full = || std::io::Error::from(std::io::ErrorKind::StorageFull);
        let locked = rusqlite::Error::SqliteFailure(rusqlite::ffi::Error::new(5), Some("database is locked".into()));
        let open = StoreError::Open { file: "r/moldy.sqlite".into(), source: crate::store::Sqlite(locked) };
        let cases: Vec<(Error, String, u8)> = vec![
            (
                UsageError::Exists { path: "e.yaml".into() }.into(),
                "write e.yaml: the file exists, and `moldy init` never overwrites (choose another NAME or --out)"
                    .into(),
                2,
            ),
            (UsageError::Write { path: "e.yaml".into(), source: denied() }.into(), format!("write e.yaml: {why}"), 2),
            (
                UsageError::StateCount { given: 1, plant: "grub".into(), states: vec!["a".into(), "b".into()] }.into(),
                "use --x0: 1 values given, the grub plant has 2 states (a, b)".into(),
                2,
            ),
            (
                UsageError::NoInputColumn {
                    file: "u.csv".into(),
                    column: "torque".into(),
                    plant: "pendulum".into(),
                    inputs: vec!["torque".into()],
                    columns: vec!["time".into(), "force".into()],
                }
                .into(),
                "read u.csv: no column `torque` (the pendulum plant's inputs are torque; columns: time, force)".into(),
                2,
            ),
            (
                UsageError::NotFinite { flag: "--x0", index: 2, value: f64::NAN }.into(),
                "--x0: value 2 is NaN: a state must be a finite number".into(),
                2,
            ),
            (UsageError::Alpha { alpha: 1.5 }.into(), "query compare --alpha 1.5: must be between 0 and 1".into(), 2),
            (open.into(), "open database r/moldy.sqlite: database is locked".into(), 1),
            (
                StoreError::Lock { lock: "r/moldy.lock".into(), source: denied() }.into(),
                format!("lock results directory with r/moldy.lock: {why}"),
                1,
            ),
            (
                crate::figures::FigureError::CreateDir { dir: "f".into(), source: full() }.into(),
                format!("create the figures directory f: {}", full()),
                1,
            ),
            (
                crate::cluster::ClusterError::Refused { message: "invalid partition".into() }.into(),
                "slurm: sbatch refused the job: invalid partition".into(),
                2,
            ),
            (Error::on_path("write", "/proc/x".as_ref(), denied()), format!("write /proc/x: {why}"), 2),
            (
                UsageError::UnknownBench { name: "gpu".into(), known: &["data", "train"] }.into(),
                "run benchmark `gpu`: unknown (allowed: data, train)".into(),
                2,
            ),
            (Error::Interrupted, "finish: interrupted by Ctrl-C or SIGTERM".into(), 130),
        ];
        for (error, printed, code) in cases {
            assert_eq!(chain(&error), printed);
            assert_eq!(error.exit_code(), code, "{printed}");
            assert_eq!(repeats(&error), None);
        }
    }

    /// The test above would pass for an error that says its source twice only if `repeats` could not see it.
    #[test]
    fn a_message_that_also_says_its_source_is_caught() {
        #[derive(Debug, thiserror::Error)]
        #[error("read f: {source}")]
        struct Twice {
            source: std::io::Error,
        }
        let twice = Twice { source: std::io::Error::from(std::io::ErrorKind::NotFound) };
        assert!(repeats(&twice).is_some());
    }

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
        assert_eq!(disk.to_string(), "write out/traj.csv", "the message says what failed, its source why");
        assert!(chain(&disk).starts_with("write out/traj.csv: "), "{}", chain(&disk));
        let bad: Error = ModelError::Checkpoint { file: "m.safetensors".into(), reason: "no such file".into() }.into();
        assert!(matches!(bad, Error::Model(ModelError::Checkpoint { .. })));
        assert_eq!(bad.exit_code(), 2, "a checkpoint that does not load is bad input");
        let failed: Error = ModelError::Write { file: "m.safetensors".into(), reason: "disk full".into() }.into();
        assert_eq!(failed.exit_code(), 1);
        let tune: Error = crate::tune::TuneError::GridExhausted { number: 4, size: 4 }.into();
        assert!(matches!(tune, Error::Tune(_)) && tune.exit_code() == 1);
    }
}
