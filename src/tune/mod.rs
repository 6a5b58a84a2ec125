//! Hyperparameter optimization: search spaces, TPE / random / grid samplers and the ASHA scheduler, behind a public
//! ask/tell API (`Study`) usable without the rest of the pipeline.

mod asha;
mod error;
mod grid;
mod sampler;
mod space;
mod study;
mod tpe;
mod trial;

pub use asha::{Asha, Decision, NoScheduler, Scheduler};
pub use error::TuneError;
pub use grid::GridSampler;
pub use sampler::{RandomSampler, SampleContext, Sampler};
pub use space::{Param, ParamValue, SearchSpace, SearchSpaceBuilder};
pub use study::Study;
pub use tpe::{TpeConfig, TpeSampler};
pub use trial::{Direction, Intermediate, Trial, TrialRecord, TrialResult, TrialState};
