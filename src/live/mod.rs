//! Live control of a robot: a trial from end to end (`session`), its control period as a state machine
//! (`period`) with the solver thread it awaits (`worker`), the watchdog and the command shaping it applies, the
//! controllers it drives, the links it opens from the spec, the records it leaves, and the emulator that stands in
//! for a robot.

mod controllers;
mod emulator;
mod error;
mod link;
mod period;
mod record;
mod run;
mod session;
mod shaper;
mod stop;
#[cfg(test)]
mod testing;
mod watchdog;
mod worker;

pub use crate::stats::Spread;
pub use controllers::{pid as pid_controller, planner as planner_controller, schedule as schedule_controller};
pub use emulator::{run_emulator, EmulatorReport};
pub use error::{LiveError, Refusal};
pub use link::{controller_link, robot_link};
pub use period::Period;
pub use record::{closed_loop_result, timing_table, write_mcap};
pub use run::{emulate, jitter, live, summary, Drive, LiveReport, LiveRequest};
pub use session::{run_session, LiveSession, LiveTask};
pub use stop::StopReason;
pub use worker::{ControllerFactory, LiveController};
