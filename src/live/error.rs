//! What can stop live control or the emulator before or while they run.

use moldy_links::LinkError;

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The link could not be opened (an address in use, a master that does not answer).
    #[error("open the link to the robot")]
    Link(#[source] LinkError),
    /// The link opened, but no state came within the connect timeout.
    #[error("no state from the robot over {link} within {seconds} s (is the robot, or `moldy emulate`, running?)")]
    NoState { link: String, seconds: f64 },
    /// The first states already break the rules: nothing was commanded.
    #[error("the robot's first state is unusable: {reason}")]
    BadFirstState { reason: String },
    /// The controller could not be built or failed to solve.
    #[error("the controller")]
    Control(#[source] crate::control::ControlError),
    /// Settings that cannot run (a PID on a robot it does not know, a schedule of the wrong width).
    #[error("{0}")]
    Setup(String),
    /// The controller's worker thread went away.
    #[error("the solver thread stopped: {0}")]
    Worker(String),
}

impl LiveError {
    /// Bad input: what the user gave (spec, addresses, the robot's messages) rather than a failure of moldy.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            LiveError::Link(_) | LiveError::NoState { .. } | LiveError::BadFirstState { .. } | LiveError::Setup(_)
        )
    }
}
