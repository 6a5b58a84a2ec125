//! moldy's results, without libtorch: the results database (`store`), the statistics its reports and figures use
//! (`stats`), the paper's figures drawn from the database alone (`figures`) and the read-only web dashboard over it
//! (`serve`, the `moldy-dashboard` binary that `moldy serve` runs). Everything that only reads results lives here,
//! so that reading them never loads libtorch or CUDA: a process that links libtorch holds some hundreds of MB
//! before it does anything. The `moldy` crate re-exports these modules under the same names.
//!
//! Layers, from the bottom: `util` → `stats` → `store` → `figures` → `cli`, `serve`.

pub mod cli;
pub mod figures;
pub mod serve;
pub mod stats;
pub mod store;
#[cfg(any(test, feature = "testkit"))]
#[doc(hidden)]
pub mod test_dir;
pub mod util;
