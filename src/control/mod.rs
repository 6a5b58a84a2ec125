//! Closed-loop control: the one `Controller` trait and its controllers (batched NEMPC, MPPI and CEM on a
//! `RolloutModel`, the differential PID baseline), references, the lock-step trial runner and IAE.

mod analytical;
mod cem;
mod controller;
mod error;
mod learned_rollout;
mod metrics;
mod mppi;
mod nempc;
mod pid;
mod planner;
mod planning;
mod reference;
mod rollout;
mod trial;

pub use analytical::AnalyticalModel;
pub use cem::Cem;
pub use controller::Controller;
pub use error::ControlError;
pub(crate) use learned_rollout::with_libtorch_on_one_thread;
pub use learned_rollout::{LearnedRollout, RolloutKernel};
pub use metrics::{iae, solve_stats, Iae, SolveStats};
pub use mppi::Mppi;
pub use nempc::{Nempc, StepStats};
pub use pid::{tune_pid, Gains, Pid, PidTuning};
pub use planner::{planner, Planner};
pub use reference::Reference;
pub use rollout::RolloutModel;
pub(crate) use trial::ClosedLoop;
pub use trial::{run_trials, states_of_interest, ClosedLoopResult, Trajectory, TrialStatus};
