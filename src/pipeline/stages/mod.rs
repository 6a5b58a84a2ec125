//! The stages of `moldy run`, in order, each a file with one entry point `run(cx, store, outputs, trouble)`:
//! what it did as a `StageOutcome`, with its failed jobs filed in `trouble` (the run goes on without them). Their
//! job keys are `pipeline::keys`'; the job code they share with the Slurm worker is `pipeline::work`'s.

use rayon::prelude::*;

use crate::pipeline::jobs::{unless_interrupted, Context, Stop};

pub(super) mod control;
pub(super) mod dataset;
pub(super) mod figures;
pub(super) mod train;
pub(super) mod tune;
pub(super) mod validate;

/// Runs `job` on each of `items` on the run's worker pool, each unless Ctrl-C came first (no job starts after it):
/// what every stage with parallel jobs does first. The results keep the items' order.
fn in_parallel<I: Sync, T: Send>(
    cx: &Context,
    items: &[I],
    job: impl Fn(&I) -> Result<T, crate::Error> + Sync,
) -> Vec<Result<T, Stop>> {
    cx.pool.install(|| items.par_iter().map(|item| unless_interrupted(|| job(item))).collect())
}
