//! The orchestrator: a checked spec becomes a plan of stages, run in order and reported.

mod control_task;
mod estimate;
mod executor;
mod inputs;
mod interrupt;
mod jobs;
mod log;
mod objective;
mod orchestrator;
mod plan;
mod progress;
mod runner;
mod stages;
mod training;
mod worker;

pub use control_task::{nempc_seeds, nempc_trials, Task as ControlTask};
pub use estimate::dry_run;
pub use executor::check_executor;
pub use inputs::check_inputs;
pub use interrupt::requested as interrupt_requested;
pub use interrupt::{catch_interrupts, EXIT_CODE as INTERRUPTED_EXIT_CODE};
pub use jobs::{configurations, Configuration};
pub use log::log;
pub use orchestrator::{database_path, new_run, run};
pub use plan::{check_results_dir, Plan, StageKind};
pub use runner::{Interruption, RunReport, StageOutcome};
pub use stages::control::record_trial;
pub use training::{
    check_start_from, member_seed, train_configuration, OpenLoopOutcome, SeedOutcome, Start, TrainingReport,
};
pub use worker::{probe as answer_probe, work as run_worker};
