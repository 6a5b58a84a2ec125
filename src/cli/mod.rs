//! The command-line layer: clap types and the small functions that turn a parsed command into library calls.

mod args;
mod commands;

pub use args::{Cli, Command, FiguresArgs, QueryArgs, ResultsArgs, RunArgs, SpecArgs};
pub use commands::{load_spec, report_error};
