//! The command-line layer: clap types and the small functions that turn a parsed command into library calls.

mod args;
mod commands;
mod control;
pub mod doctor;
mod flags;
mod init;
mod live;
mod query;
mod schedule;
mod serve;
mod simulate;

pub use args::{
    BenchArgs, Cli, Command, DataArgs, EmulateArgs, FiguresArgs, InitArgs, LiveArgs, Query, QueryArgs, ResultsArgs,
    RunArgs, ScheduleArgs, ServeArgs, SimulateArgs, SpecArgs, StatusArgs, StudyArgs, WorkerArgs,
};
pub use commands::{load_spec, report_error};
pub use control::control;
pub use init::init;
pub use live::{emulate, live};
pub use query::{figures, query, status};
pub use schedule::schedule;
pub use serve::serve;
pub use simulate::simulate;
