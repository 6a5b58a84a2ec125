//! Running a study: the orchestrator opens a run, checks every input before anything is written (`inputs`), calls
//! the stages in order and reports (`orchestrator`).

pub mod inputs;
pub mod orchestrator;
