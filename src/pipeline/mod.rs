//! The orchestrator: a checked spec becomes a plan of stages, run in order and reported.

mod plan;
mod runner;
mod training;

pub use plan::{Plan, StageKind};
pub use runner::{run, RunReport, StageOutcome};
pub use training::{member_seed, train_configuration, SeedOutcome, TrainingReport};
