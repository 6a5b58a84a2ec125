//! The results database (SQLite): schema, migrations, and the queries behind `moldy query`.
//!
//! `Store` is one connection (open one per thread); results are written through `Store::transaction`'s `Tx`, one
//! transaction per job. `RunLock` keeps a second `moldy run` off the same results directory. Every table and column
//! is described in `docs/results-schema.md`.

mod compare;
mod database;
mod error;
mod jobs;
mod lock;
mod lookup;
mod queries;
mod records;
mod rows;
mod schema;
mod slurm;
mod table;
mod timings;
mod transaction;

pub use compare::ControlGroup;
/// A run of plain fields, for the tests of the modules above that record one.
#[cfg(test)]
pub(crate) use database::tests::plain_run;
pub use database::Store;
pub use error::{Sqlite, StoreError};
pub use lock::{host_name, RunLock};
pub use records::{
    ControlTrialRecord, ControllerKind, DatasetRecord, EpochRow, HparamSource, JobKind, JobState, ModelRecord,
    ModelState, NewRun, OpenLoopRecord, OutcomeState, RecordedTrial, RunId, RunState, SolveTimes, TrajectoryTable,
    TrialId, TrialState, TuningCurve, TuningReport, TuningTrialRecord,
};
pub use schema::SCHEMA_VERSION;
pub use slurm::SlurmJobRow;
pub use table::{Cell, Digits, Format, ReportTable};
pub use timings::{SolveTiming, TrainTiming, TrialTiming};
pub use transaction::Tx;
