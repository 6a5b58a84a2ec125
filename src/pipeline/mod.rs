//! The orchestrator: a checked spec becomes a plan of stages, run in order and reported.

mod control_jobs;
mod interrupt;
mod log;
mod objective;
mod orchestrator;
mod params;
mod plan;
mod progress;
mod runner;
mod training;

pub use control_jobs::{nempc_seeds, nempc_trials, Task as ControlTask};
pub use interrupt::{catch_interrupts, EXIT_CODE as INTERRUPTED_EXIT_CODE};
pub use log::log;
pub use orchestrator::{configurations, database_path, run, Configuration};
pub use params::{with_param, with_params};
pub use plan::{Plan, StageKind};
pub use runner::{Interruption, RunReport, StageOutcome};
pub use training::{member_seed, train_configuration, OpenLoopOutcome, SeedOutcome, TrainingReport};
