//! The CPU kernels' side of a group's training: host copies of the parameters, of their gradients and of the
//! optimizer's state, updated batch by batch without libtorch. The network's tensors are written from the host
//! copies once an epoch, before anything reads them (the best-epoch snapshot, the observer), so no view of a
//! tensor's memory is ever made and the network's other handles see whole updates only.

use tch::Tensor;

use super::cpu_kernel::{Batch, CpuKernel, HostParams, HostSplit, Scratch};
use super::optimizer::HostOptimizer;
use crate::model::network::{DropoutDraw, Network};
use crate::spec::TrainSpec;
use moldy_kernels::SimdPath;

pub(super) struct KernelPath {
    kernel: CpuKernel,
    train: HostSplit,
    validation: HostSplit,
    params: HostParams,
    grads: HostParams,
    optimizer: HostOptimizer,
    scratch: Scratch,
    /// libtorch's thread count before the kernel took the cores, which `finish` restores.
    threads: i32,
}

impl KernelPath {
    /// The kernel on `isa` for `net` (on the CPU), with host copies of the normalized training and
    /// validation splits (`(x, y)` tensors).
    pub fn new(
        isa: SimdPath,
        net: &Network,
        spec: &TrainSpec,
        train: (&Tensor, &Tensor),
        val: (&Tensor, &Tensor),
    ) -> Self {
        let threads = tch::get_num_threads();
        // The kernel runs its own threads; the few small libtorch ops left between its epochs gain nothing from
        // OpenMP, whose idle workers would spin on the cores the kernel needs.
        tch::set_num_threads(1);
        let (train, validation) = (HostSplit::new(train.0, train.1), HostSplit::new(val.0, val.1));
        let params = HostParams::of(net);
        let grads = params.zeros_like();
        let optimizer = HostOptimizer::new(spec.optimizer, spec.weight_decay, &params.values);
        let kernel = CpuKernel::new(isa, &net.sizes, spec);
        Self { kernel, train, validation, params, grads, optimizer, scratch: Scratch::default(), threads }
    }

    pub fn train_rows(&self) -> usize {
        self.train.rows
    }

    /// One batch of every active member, with the dropout masks `dropout` draws: the gradients, then one optimizer
    /// step at learning rates `lr` (0 for an inactive member). Returns each member's batch loss.
    pub fn train_batch(&mut self, batch: Batch, active: &[bool], dropout: DropoutDraw, lr: &[f32]) -> Vec<f64> {
        let (params, grads, data) = (&self.params, &mut self.grads, &self.train);
        let losses = self.kernel.train_batch(params, grads, data, batch, active, dropout, &mut self.scratch);
        self.optimizer.step(&mut self.params.values, &self.grads.values, lr);
        losses
    }

    /// Each member's validation loss at its current weights, in batches of `batch` rows.
    pub fn validation_loss(&mut self, batch: usize) -> Vec<f64> {
        self.kernel.evaluate(&self.params, &self.validation, batch, &mut self.scratch)
    }

    /// Writes the current weights into `net`'s tensors, for whatever reads them next.
    pub fn write_to(&self, net: &mut Network) {
        self.params.write_to(net);
    }

    /// Gives libtorch its threads back.
    pub fn finish(self) {
        tch::set_num_threads(self.threads);
    }
}
