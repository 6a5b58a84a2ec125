//! What can stop live control or the emulator before or while they run.

use std::path::PathBuf;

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

/// What `moldy live` or `moldy emulate` refuses before the link opens: bad input, exit 2, nothing written.
#[derive(Debug, thiserror::Error)]
pub enum Refusal {
    #[error("--configuration `{name}`: give it as level/source, e.g. `mse/tuned`")]
    ConfigurationForm { name: String },
    #[error("--configuration `{name}`: {reason}")]
    ConfigurationSource { name: String, reason: String },
    #[error("experiment `{experiment}` has no usable model of configuration `{name}` in {}", db.display())]
    NoModel { experiment: String, name: String, db: PathBuf },
    #[error("--model {}", path.display())]
    ModelFile { path: PathBuf, source: std::io::Error },
    #[error(
        "{} is not a model of experiment `{experiment}` in {}: live trials are recorded with their model, so run one \
         the study trained (or use --configuration)",
        path.display(),
        db.display()
    )]
    NotAModelOf { path: PathBuf, experiment: String, db: PathBuf },
    #[error("a planner (NEMPC, MPPI or CEM) needs exactly one of --configuration and --model")]
    PlannerModel,
    /// The checkpoint does not fit the robot (its signals, its count), or does not load.
    #[error(transparent)]
    Model(crate::model::ModelError),
    /// The control section does not fit the robot (its states of interest, its reference, the PID, a schedule).
    #[error(transparent)]
    Control(crate::control::ControlError),
    #[error("the PID drives the grub's and the pendulum's joints; `{robot}` is neither")]
    PidRobot { robot: String },
    #[error("{}: no column `{name}` (the robot's inputs: {inputs})", file.display())]
    ScheduleColumn { file: PathBuf, name: String, inputs: String },
    #[error(
        "{}: rows are {step} s apart, live control runs at {rate} Hz ({period} s): write the schedule with \
         `schedule.period: {period}`",
        file.display()
    )]
    SchedulePeriod { file: PathBuf, step: f64, rate: f64, period: f64 },
    #[error("--out {}: it is a directory; name the session's MCAP file", out.display())]
    OutIsDirectory { out: PathBuf },
    /// Where the session's `records` go cannot take them.
    #[error("{path}: {why}; {records} goes there")]
    Records { path: String, why: String, records: &'static str },
    #[error("moldy emulate: {reason}")]
    NoSimulator { reason: String },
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
