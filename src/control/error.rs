//! Errors of the control stage; each message reads after "failed to" and names the key, file, trial or step.

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error("resolve `control.states`: `{name}` is not a state of the {plant} plant (states: {allowed})")]
    UnknownState { name: String, plant: String, allowed: String },
    #[error("build the reference: `{field}`: {reason}")]
    Reference { field: String, reason: String },
    #[error("read reference file {file}: {reason}")]
    ReferenceFile { file: PathBuf, reason: String },
    #[error("read reference file {file}: row {row}, column `{column}`: {reason}")]
    ReferenceCell { file: PathBuf, row: usize, column: String, reason: String },
    #[error("set up the closed loop: {0}")]
    Setup(String),
    #[error("build the NEMPC controller: `{field}`: {reason}")]
    Nempc { field: String, reason: String },
    #[error("build the {controller} controller: `{field}`: {reason}")]
    Planner { controller: &'static str, field: String, reason: String },
    #[error("build the PID: {reason}")]
    Pid { reason: String },
    #[error("tune the PID gains: {reason}")]
    Tune { reason: String },
    #[error("compute the {controller} command at step {step}: {reason}")]
    Controller { controller: String, step: usize, reason: String },
    #[error("run trials with {controller}: it returned {got} command values at step {step}, expected {expected} (trials × inputs)")]
    BatchShape { controller: String, step: usize, got: usize, expected: usize },
    #[error("run the trials past step {step} of {steps}: stopped by the caller")]
    Stopped { step: usize, steps: usize },
}
