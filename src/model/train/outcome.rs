//! What a training reports: each epoch's record, how each member ended, the trained ensemble and the path that
//! trained it, what the observer sees after an epoch, and the per-member bookkeeping that produces them (curves,
//! best epochs, divergence, stops).

use std::fmt;

use moldy_kernels::SimdPath;
use tch::{Device, Kind, Tensor};

use crate::model::network::Network;
use crate::spec::TrainSpec;

/// One epoch of one member.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpochRecord {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub lr: f64,
    pub seconds: f64,
}

/// How a member's training ended.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum MemberEnd {
    /// Ran all epochs.
    Finished,
    /// Its loss went NaN or infinite at this epoch; its best earlier weights are kept.
    Diverged { epoch: usize, reason: String },
    /// Stopped by the observer (e.g. pruned by ASHA) after this epoch.
    Stopped { epoch: usize },
}

#[derive(Debug, Clone)]
pub struct MemberResult {
    pub seed: u64,
    pub curve: Vec<EpochRecord>,
    /// Epoch (0-based) of the lowest validation loss, None when no epoch gave a finite one.
    pub best_epoch: Option<usize>,
    pub best_val_loss: f64,
    pub end: MemberEnd,
}

/// What computed a training's steps: moldy's CPU kernel on a SIMD path, or libtorch's autograd on a device.
#[derive(Debug, Clone, Copy)]
pub enum TrainingPath {
    Kernel(SimdPath),
    Libtorch { device: Device },
}

impl TrainingPath {
    /// The kernel on `isa` where the engine chose one, else libtorch on `device`.
    pub fn of(isa: Option<SimdPath>, device: Device) -> Self {
        match isa {
            Some(isa) => TrainingPath::Kernel(isa),
            None => TrainingPath::Libtorch { device },
        }
    }

    /// Whether libtorch trained on the CPU: there moldy's kernels are the fast path and libtorch the fallback for
    /// what they do not cover (on a GPU libtorch is the intended path).
    pub fn libtorch_on_cpu(self) -> bool {
        matches!(self, TrainingPath::Libtorch { device: Device::Cpu })
    }
}

/// How reports and the results database name it: `avx2 kernel`, `libtorch`, `libtorch (cuda:0)`.
impl fmt::Display for TrainingPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TrainingPath::Kernel(isa) => write!(f, "{} kernel", isa.name()),
            TrainingPath::Libtorch { device: Device::Cpu } => f.write_str("libtorch"),
            TrainingPath::Libtorch { device: Device::Cuda(n) } => write!(f, "libtorch (cuda:{n})"),
            TrainingPath::Libtorch { device } => write!(f, "libtorch ({})", format!("{device:?}").to_lowercase()),
        }
    }
}

/// The trained ensemble: each member's best-epoch weights, what happened to it, and the path that trained it.
pub struct Trained {
    pub network: Network,
    pub members: Vec<MemberResult>,
    pub path: TrainingPath,
}

/// What the observer sees after each epoch.
pub struct EpochReport<'a> {
    pub epoch: usize,
    pub records: &'a [Option<EpochRecord>],
    /// The current (not the best) weights of the members trained together with this report's: member `first + k`
    /// of the run is member `k` of this network.
    pub network: &'a Network,
    pub first: usize,
}

/// The losses and the time of one epoch of every member of a group.
pub(super) struct EpochLosses {
    pub epoch: usize,
    pub train: Vec<f64>,
    pub validation: Vec<f64>,
    pub seconds: f64,
}

/// Every member's curve, end and best-epoch weights while a group trains, and which members still train.
pub(super) struct Ledger {
    members: Vec<MemberResult>,
    active: Vec<bool>,
    best_w: Vec<Tensor>,
    best_b: Vec<Tensor>,
}

impl Ledger {
    /// One member per seed, all active, the best weights so far those `net` starts with.
    pub fn new(seeds: &[u64], net: &Network) -> Self {
        let members = seeds
            .iter()
            .map(|&seed| MemberResult {
                seed,
                curve: Vec::new(),
                best_epoch: None,
                best_val_loss: f64::INFINITY,
                end: MemberEnd::Finished,
            })
            .collect();
        let (best_w, best_b) = net.snapshot();
        Self { members, active: vec![true; seeds.len()], best_w, best_b }
    }

    /// Which members still train (a stopped or diverged one is frozen).
    pub fn active(&self) -> &[bool] {
        &self.active
    }

    /// Records an epoch of every active member at learning rates `lr`: a non-finite loss ends its member as
    /// diverged, a lower validation loss makes `net`'s weights its best. Returns the records the observer sees
    /// (None for a member that did not train this epoch or diverged in it).
    pub fn record(&mut self, losses: &EpochLosses, lr: &[f64], net: &Network) -> Vec<Option<EpochRecord>> {
        let e = self.members.len();
        let epoch = losses.epoch;
        let mut records = vec![None; e];
        let mut improved = vec![false; e];
        for k in 0..e {
            if !self.active[k] {
                continue;
            }
            let rec = EpochRecord {
                epoch,
                train_loss: losses.train[k],
                val_loss: losses.validation[k],
                lr: lr[k],
                seconds: losses.seconds,
            };
            let member = &mut self.members[k];
            member.curve.push(rec.clone());
            if !(rec.train_loss.is_finite() && rec.val_loss.is_finite()) {
                self.active[k] = false;
                member.end = diverged(&rec);
                continue;
            }
            if rec.val_loss < member.best_val_loss {
                member.best_val_loss = rec.val_loss;
                member.best_epoch = Some(epoch);
                improved[k] = true;
            }
            records[k] = Some(rec);
        }
        keep_best(net, &mut self.best_w, &mut self.best_b, &improved, net.device());
        records
    }

    /// Stops the active members the observer asked to stop after `epoch`; false when none is left training.
    pub fn stop(&mut self, epoch: usize, stop: &[bool]) -> bool {
        for k in 0..self.members.len() {
            if self.active[k] && stop.get(k).copied().unwrap_or(false) {
                self.active[k] = false;
                self.members[k].end = MemberEnd::Stopped { epoch };
            }
        }
        self.active.iter().any(|&a| a)
    }

    /// The ensemble of every member's best weights, with what happened to each. The ledger does not know the
    /// engine: it says libtorch on the network's device, and the request that chose the path sets it
    /// (`request::in_groups`).
    pub fn finish(self, sizes: Vec<usize>, spec: &TrainSpec) -> Trained {
        let network = Network::from_tensors(sizes, spec.activation, spec.dropout, self.best_w, self.best_b);
        let path = TrainingPath::Libtorch { device: network.device() };
        Trained { network, members: self.members, path }
    }
}

/// The end of a member whose loss `rec` is not finite.
fn diverged(rec: &EpochRecord) -> MemberEnd {
    let what = if rec.train_loss.is_finite() { "validation" } else { "training" };
    MemberEnd::Diverged {
        epoch: rec.epoch,
        reason: format!(
            "{what} loss became {}",
            if rec.train_loss.is_finite() { rec.val_loss } else { rec.train_loss }
        ),
    }
}

/// The improved members' current weights become their best.
fn keep_best(net: &Network, best_w: &mut [Tensor], best_b: &mut [Tensor], improved: &[bool], device: Device) {
    if !improved.iter().any(|&i| i) {
        return;
    }
    let mask = Tensor::from_slice(&improved.iter().map(|&i| i as u8).collect::<Vec<_>>())
        .to_kind(Kind::Bool)
        .view([-1, 1, 1])
        .to_device(device);
    tch::no_grad(|| {
        for (best, cur) in best_w.iter_mut().zip(&net.weights).chain(best_b.iter_mut().zip(&net.biases)) {
            *best = cur.detach().where_self(&mask, best);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_reads_as_its_engine_and_only_libtorch_on_the_cpu_is_a_fallback() {
        let best = SimdPath::best();
        let kernel = TrainingPath::of(Some(best), Device::Cpu);
        assert_eq!(kernel.to_string(), format!("{} kernel", best.name()));
        assert!(!kernel.libtorch_on_cpu());
        let cpu = TrainingPath::of(None, Device::Cpu);
        assert_eq!(cpu.to_string(), "libtorch");
        assert!(cpu.libtorch_on_cpu());
        let gpu = TrainingPath::of(None, Device::Cuda(1));
        assert_eq!(gpu.to_string(), "libtorch (cuda:1)");
        assert!(!gpu.libtorch_on_cpu(), "libtorch is the intended path on a GPU");
    }
}
