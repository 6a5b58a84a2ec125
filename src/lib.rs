//! moldy: learn a robot's dynamics with neural networks and prove the models in closed-loop NEMPC control.
//!
//! The crate is organised by pipeline stage (`docs/architecture.md` draws the data flow): `spec` (what the
//! experiment file says) → `pipeline` (plan and run, one file per stage under `pipeline/stages/`) → `plant`,
//! `data`, `model`, `tune`, `control` → `store`, `figures`. The `moldy` binary is a thin layer over this library.

pub mod allocator;
pub mod bench;
pub mod cli;
pub mod cluster;
pub mod control;
pub mod data;
pub mod device;
pub mod doctor;
mod error;
pub mod figures;
pub mod hash;
pub mod live;
pub mod model;
pub mod numbers;
pub mod pipeline;
pub mod plant;
pub mod rng;
pub mod spec;
pub mod stats;
pub mod store;
pub mod tune;

#[cfg(test)]
mod layering;
#[cfg(test)]
mod test_dir;

pub use error::Error;
pub use moldy_kernels as kernels;
