//! The command-line layer: clap types and the small functions that turn a parsed command into library calls.

mod args;
mod commands;
mod simulate;

pub use args::{
    BenchArgs, Cli, Command, DataArgs, FiguresArgs, QueryArgs, ResultsArgs, RunArgs, SimulateArgs, SpecArgs,
};
pub use commands::{load_spec, report_error};
pub use simulate::simulate;
