//! The orchestrator: a checked spec becomes a plan of stages, run in order and reported.
//!
//! - `orchestrate/`: open a run, check its inputs, call the stages in order, report.
//! - `plan`, `runner`, `jobs`, `device`: the checked plan, the stages' outcomes and the run's report, the jobs'
//!   bookkeeping (configurations, reuse by content key, failures filed and the run going on), the libtorch device.
//! - `console/`: log lines, progress, Ctrl-C and SIGTERM.
//! - `stages/`: dataset, tune, train, validate, control, figures: one entry point each.
//! - `work/`: the job code the stages and the Slurm worker share (a configuration's training, a tuning trial's
//!   objective, the NEMPC trials of a model).
//! - `exec/`: where jobs run: local threads, or Slurm (the coordinator's side and the worker's side, over the
//!   `cluster` client); results come back as files and only the coordinator writes the database.
//! - `estimate`: `moldy run --dry-run`, the cost model.

mod console;
pub mod device;
mod error;
mod estimate;
mod exec;
mod jobs;
mod keys;
mod orchestrate;
mod plan;
mod runner;
mod stages;
mod trial_record;
mod work;

pub use console::interrupt::requested as interrupt_requested;
pub use console::interrupt::{catch_interrupts, EXIT_CODE as INTERRUPTED_EXIT_CODE};
pub use console::log::log;
pub use error::{Ended, PipelineError};
pub use estimate::dry_run;
pub use exec::executor::check_executor;
pub use exec::worker::{probe as answer_probe, work as run_worker};
pub use jobs::{configurations, Configuration};
pub use orchestrate::inputs::check_inputs;
pub use orchestrate::orchestrator::{database_path, new_run, run};
pub use plan::{check_results_dir, Plan, StageKind};
pub use runner::{Interruption, LibtorchFallback, RunReport, StageOutcome};
pub use trial_record::{learned_kind, planner_settings, record_trial, FinishedTrial};
pub use work::control_task::{analytical_seed, planner_seeds, planner_trials, Task as ControlTask};
pub use work::training::{
    check_start_from, member_seed, train_configuration, OpenLoopOutcome, SeedOutcome, Start, TrainingReport,
};
