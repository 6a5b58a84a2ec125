//! `TuneError`: what the ask/tell tuning API can fail at.

/// What went wrong in the tune stage; each message reads after "failed to".
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuneError {
    #[error("define parameter `{name}`: `{field}` {message}")]
    InvalidParam { name: String, field: &'static str, message: String },
    #[error("define parameter `{name}`: the name is used twice")]
    DuplicateParam { name: String },
    #[error("configure the {what}: {message}")]
    InvalidConfig { what: &'static str, message: String },
    #[error("find trial {number}: it was never asked")]
    UnknownTrial { number: usize },
    #[error("{action} trial {number}: it is already finished")]
    TrialFinished { action: &'static str, number: usize },
    #[error("report step {step} of trial {number}: step {last} was already reported and steps must increase")]
    StepOrder { number: usize, step: usize, last: usize },
    #[error("read parameter `{name}` of trial {number}: the trial has no such parameter")]
    MissingParam { number: usize, name: String },
    #[error("read parameter `{name}` of trial {number} as {expected}: its value is `{found}`")]
    WrongType { number: usize, name: String, expected: &'static str, found: String },
    #[error("suggest trial {number}: all {size} grid points are used (a grid visits each point once)")]
    GridExhausted { number: usize, size: usize },
    #[error("build the grid: its {size} points are more than the {limit} it enumerates (use tpe or random)")]
    GridTooLarge { size: u128, limit: usize },
    #[error("resume the study from trial {number}: {message}")]
    Resume { number: usize, message: String },
}
