//! The stages of `moldy run`, in order, each a file with one entry point `run(cx, store, outputs, trouble)`:
//! what it did as a `StageOutcome`, with its failed jobs filed in `trouble` (the run goes on without them).

pub(crate) mod control;
pub(super) mod dataset;
pub(super) mod figures;
pub(super) mod train;
pub(super) mod tune;
pub(super) mod validate;
