//! Links between a live controller and its robot. The controller side takes the newest state and sends commands;
//! the robot side (the emulator, or a test's stand-in) does the opposite. Every link hands its messages to the
//! caller without blocking it for longer than asked: the control loop keeps its own clock.
//!
//! - [`udp`]: plain datagrams with a documented layout, for a robot with no middleware;
//! - `ros1`: native ROS 1 (a master, TCPROS), through the maintained `roslibrust_ros1`;
//! - `ros2`: native ROS 2, a DDS participant in the robot's domain through the maintained `rustdds`, with the
//!   messages' CDR encoding ([`cdr`]) our own.

use std::time::{Duration, Instant};

pub mod cdr;
pub mod layout;
#[cfg(feature = "ros1")]
pub mod ros1;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod udp;

pub use layout::{Arrays, MsgType, TopicLayout};

/// A state as it arrived: the robot's own time stamp and the values in the robot's state order.
#[derive(Debug, Clone, PartialEq)]
pub struct StateMsg {
    /// Counts messages as the link received them (a gap in `seq` of the robot's own counter is a dropped message).
    pub seq: u64,
    /// The robot's time stamp, s (the header stamp, the datagram's stamp, or the receive time where there is none).
    pub stamp: f64,
    /// When this process received it.
    pub received: Instant,
    pub values: Vec<f64>,
}

/// A command as the robot side received it.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandMsg {
    pub stamp: f64,
    pub received: Instant,
    pub values: Vec<f64>,
}

/// What can go wrong on a link.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The robot, master or port cannot be reached or bound: the run cannot start.
    #[error("cannot reach {what}: {reason}")]
    Unreachable { what: String, reason: String },
    /// A message that does not fit the declared layout (`where_` names the topic and field, or the datagram).
    #[error("{where_}: {reason}")]
    Malformed { where_: String, reason: String },
    /// The link went down after it was up.
    #[error("link lost ({what}): {reason}")]
    Lost { what: String, reason: String },
}

/// The controller's side of a link.
pub trait ControllerLink: Send {
    /// Names the link in messages and records (`udp 127.0.0.1:47000`, `ros1 /grub/state`).
    fn describe(&self) -> String;

    /// The newest state received since the last call, waiting up to `wait` for one when none is pending; older
    /// pending states are dropped. A message that does not fit the layout is an `Err(Malformed)`.
    fn next_state(&mut self, wait: Duration) -> Result<Option<StateMsg>, LinkError>;

    /// Sends a command (the robot's input order) stamped with `stamp`, s.
    fn send_command(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError>;
}

/// The robot's side of a link: the emulator, or a test's stand-in for a robot.
pub trait RobotLink: Send {
    fn describe(&self) -> String;

    /// The newest command received since the last call, if any (never blocks).
    fn latest_command(&mut self) -> Result<Option<CommandMsg>, LinkError>;

    /// Publishes a state stamped with `stamp`, s.
    fn send_state(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError>;
}

/// Seconds since the Unix epoch: the stamp of states and commands that carry no clock of their own.
pub fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// Sleeps until `deadline`: a coarse sleep, then a short spin, since the OS wakes threads late by up to about a
/// millisecond and a control loop's jitter is what it measures.
pub fn sleep_until(deadline: Instant) {
    const SPIN: Duration = Duration::from_micros(300);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return;
        }
        let left = deadline - now;
        if left > SPIN {
            std::thread::sleep(left - SPIN);
        } else {
            std::hint::spin_loop();
        }
    }
}
