//! Live control of a robot: the fixed-rate loop with its deadlines and watchdog (`session`), the controllers it
//! drives, the links it opens from the spec, the records it leaves, and the emulator that stands in for a robot.

mod controllers;
mod emulator;
mod error;
mod link;
mod record;
mod run;
mod session;

pub use controllers::{nempc as nempc_controller, pid as pid_controller, schedule as schedule_controller};
pub use emulator::{run_emulator, EmulatorReport};
pub use error::LiveError;
pub use link::{controller_link, robot_link};
pub use record::{closed_loop_result, timing_table, write_mcap};
pub use run::{emulate, jitter, live, summary, Drive, LiveReport, LiveRequest, Spread};
pub use session::{
    run_session, ControllerFactory, LiveController, LiveSession, LiveTask, Period, Solution, StopReason,
};
