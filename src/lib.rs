//! moldy: learn a robot's dynamics with neural networks and prove the models in closed-loop NEMPC control.
//!
//! The crate is organised by pipeline stage (`docs/architecture.md` draws the data flow): `spec` (what the
//! experiment file says) → `pipeline` (plan and run, one file per stage under `pipeline/stages/`) → `plant`,
//! `data`, `model`, `tune`, `control` → `store`, `figures`. The `moldy` binary is a thin layer over this library.

pub mod bench;
pub mod cli;
pub mod cluster;
pub mod control;
pub mod data;
mod error;
pub mod live;
pub mod model;
pub mod pipeline;
pub mod plant;
pub mod spec;
pub mod tune;
pub mod util;

#[cfg(test)]
mod layering;
#[cfg(test)]
mod test_dir;

pub use error::{Boxed, Error, UsageError};
pub use moldy_kernels as kernels;
/// The results database, its statistics, the figures and the dashboard: a crate without libtorch, so that the
/// dashboard's own binary stays small (`moldy_results`).
pub use moldy_results::{figures, serve, stats, store};
