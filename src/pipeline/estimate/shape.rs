//! The part of a network's shape that sets what its training epochs and rollouts cost, and the multiply-adds that
//! scale one shape's measured cost to another's. The dry run's other modules all speak of networks this way.

use crate::spec::TrainSpec;

/// The part of a network's shape that sets what an epoch or a rollout costs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) struct Shape {
    pub(super) hidden: usize,
    /// Hidden layers after the first (`extra_hidden_layers`).
    pub(super) extra: usize,
    pub(super) batch: usize,
}

impl Shape {
    pub(super) fn of(t: &TrainSpec) -> Self {
        Self { hidden: t.hidden_nodes, extra: t.extra_hidden_layers, batch: t.batch_size }
    }

    /// Multiply-adds of one member's forward pass of one sample.
    pub(super) fn macs(&self, dims: Dims) -> f64 {
        let h = self.hidden as f64;
        dims.inputs as f64 * h + self.extra as f64 * h * h + h * dims.outputs as f64
    }

    pub(super) fn apply(&self, t: &TrainSpec) -> TrainSpec {
        TrainSpec { hidden_nodes: self.hidden, extra_hidden_layers: self.extra, batch_size: self.batch, ..t.clone() }
    }
}

/// A network's inputs and outputs (the dataset's), which every shape of the run shares.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Dims {
    pub(super) inputs: usize,
    pub(super) outputs: usize,
}
