//! Closed-loop control: batched NEMPC, the differential PID baseline, references, the lock-step trial runner and
//! IAE.

mod error;
mod metrics;
mod pid;
mod reference;
mod trial;

pub use error::ControlError;
pub use metrics::{iae, solve_stats, Iae, SolveStats};
pub use pid::{tune_pid, Gains, Pid, PidTuning};
pub use reference::Reference;
pub use trial::{run_trials, states_of_interest, Controller, Trajectory, TrialResult, TrialStatus};
