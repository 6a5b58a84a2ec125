//! The orchestrator: a checked spec becomes a plan of stages, run in order and reported.

mod control_jobs;
mod log;
mod orchestrator;
mod params;
mod plan;
mod runner;
mod training;

pub use control_jobs::Task as ControlTask;
pub use log::log;
pub use orchestrator::{configurations, database_path, run, Configuration};
pub use params::{with_param, with_params};
pub use plan::{Plan, StageKind};
pub use runner::{RunReport, StageOutcome};
pub use training::{member_seed, train_configuration, OpenLoopOutcome, SeedOutcome, TrainingReport};
