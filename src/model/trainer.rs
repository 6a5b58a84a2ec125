//! Trains an ensemble: every member with its own initialization, data order, optimizer state, learning-rate
//! schedule, best-epoch checkpoint and divergence handling, all in one batched network on the chosen device.

use std::time::Instant;

use tch::{Device, Kind, Tensor};

use super::error::ModelError;
use super::loss::member_loss;
use super::network::{layer_sizes, DropoutDraw, Network};
use super::optimizer::{zero_grads, Optimizer};
use super::schedule::Schedule;
use super::shallow_kernel::{self, HostSplit, Scratch, ShallowKernel};
use crate::data::{Dataset, Normalizer, Split};
use crate::spec::TrainSpec;
use crate::util::rng::{streams, Rng};
use moldy_kernels::SimdPath;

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

/// The trained ensemble: each member's best-epoch weights, and what happened to it.
pub struct Trained {
    pub network: Network,
    pub members: Vec<MemberResult>,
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

/// Inputs and targets, normalized, as device tensors.
pub struct DeviceSplit {
    pub x: Tensor,
    pub y: Tensor,
    pub rows: usize,
}

impl DeviceSplit {
    pub fn new(split: &Split, inputs: &Normalizer, targets: &Normalizer, device: Device) -> Self {
        let (mut x, mut y) = (split.inputs.data.clone(), split.targets.data.clone());
        inputs.apply(&mut x);
        targets.apply(&mut y);
        let rows = split.inputs.rows;
        let t = |v: &[f32], cols: usize| Tensor::from_slice(v).view([rows as i64, cols as i64]).to_device(device);
        Self { x: t(&x, split.inputs.cols), y: t(&y, split.targets.cols), rows }
    }
}

/// Activation memory one group of members may use per layer: beyond the CPU's caches, a wider batch turns compute
/// into memory traffic (and, past glibc's 32 MB mmap threshold, into page faults on every step).
const GROUP_BYTES: usize = 8 << 20;

/// Trains one member per seed on `dataset` with the options of `spec`. After every epoch `observer` sees each active
/// member's record and returns which members to stop (true = stop), which is how ASHA prunes trials. Members are
/// trained in groups whose activations fit `GROUP_BYTES` on the CPU; members are independent, so the grouping
/// changes nothing but speed.
pub fn train(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<Trained, ModelError> {
    train_with(dataset, spec, seeds, device, observer, Engine::Auto)
}

/// What computes a training step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Engine {
    /// The CPU kernel where it applies (one hidden layer, no dropout, a SIMD path), else libtorch.
    Auto,
    /// libtorch with autograd, always (the baseline the benchmark compares with).
    Libtorch,
}

/// `train`, member k starting from member k (cycling) of `start` instead of a random initialization: fine-tuning.
/// `start` must have this spec's layer sizes and activation.
pub fn train_from(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    start: &Network,
) -> Result<Trained, ModelError> {
    let (inputs, outputs) = (dataset.normalizers.inputs.scale.len(), dataset.normalizers.targets.scale.len());
    let sizes = layer_sizes(inputs, spec.hidden_nodes, spec.extra_hidden_layers, outputs);
    if start.sizes != sizes || start.activation != spec.activation || start.members() == 0 {
        return Err(ModelError::Config {
            field: "train.start_from",
            reason: format!(
                "the models to start from are {:?} {:?}, this training is {sizes:?} {:?}",
                start.sizes, start.activation, spec.activation
            ),
        });
    }
    let each: Vec<usize> = (0..seeds.len()).map(|k| k % start.members()).collect();
    let start = start.select(&each).to_device(device);
    let rates = vec![spec.learning_rate; seeds.len()];
    train_members_from(dataset, spec, seeds, &rates, device, observer, Engine::Auto, Some(&start))
}

/// `train` with the engine chosen by the caller.
pub fn train_with(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    engine: Engine,
) -> Result<Trained, ModelError> {
    let rates = vec![spec.learning_rate; seeds.len()];
    train_members(dataset, spec, seeds, &rates, device, observer, engine)
}

/// `train_with` where member k starts from its own learning rate `learning_rates[k]` (`spec.learning_rate` is not
/// used): how tuning trials that share an architecture train as one ensemble. Member k equals a lone training with
/// `learning_rate: learning_rates[k]` and seed `seeds[k]`.
pub fn train_members(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    learning_rates: &[f64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    engine: Engine,
) -> Result<Trained, ModelError> {
    train_members_from(dataset, spec, seeds, learning_rates, device, observer, engine, None)
}

/// `train_members`, member k starting from member k of `start` when given.
#[allow(clippy::too_many_arguments)]
fn train_members_from(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    learning_rates: &[f64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    engine: Engine,
    start: Option<&Network>,
) -> Result<Trained, ModelError> {
    if learning_rates.len() != seeds.len() {
        return Err(ModelError::Config {
            field: "train.learning_rate",
            reason: format!("{} learning rates for {} members", learning_rates.len(), seeds.len()),
        });
    }
    let width = spec.hidden_nodes.max(1);
    let per_member = spec.batch_size.max(1) * width * 4;
    let group = if device == Device::Cpu {
        (GROUP_BYTES / per_member).clamp(1, seeds.len().max(1))
    } else {
        seeds.len().max(1)
    };
    let (inputs, outputs) = (dataset.normalizers.inputs.scale.len(), dataset.normalizers.targets.scale.len());
    let isa = if engine == Engine::Auto { shallow_kernel::usable(spec, device, inputs, outputs) } else { None };
    train_in_groups(dataset, spec, seeds, learning_rates, device, observer, group, isa, start)
}

#[allow(clippy::too_many_arguments)]
fn train_in_groups(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    rates: &[f64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    group: usize,
    isa: Option<SimdPath>,
    start: Option<&Network>,
) -> Result<Trained, ModelError> {
    if seeds.len() <= group {
        return train_group(dataset, spec, seeds, rates, device, observer, isa, start);
    }
    let mut parts = Vec::new();
    for (g, chunk) in seeds.chunks(group).enumerate() {
        let offset = g * group;
        // The observer sees member indices of the whole run.
        let mut relay = |r: &EpochReport| {
            let mut records = vec![None; seeds.len()];
            records[offset..offset + r.records.len()].clone_from_slice(r.records);
            let stop = observer(&EpochReport {
                epoch: r.epoch,
                records: &records,
                network: r.network,
                first: offset + r.first,
            });
            (0..r.records.len()).map(|k| stop.get(offset + k).copied().unwrap_or(false)).collect()
        };
        let chunk_rates = &rates[offset..offset + chunk.len()];
        let chunk_start = start.map(|s| s.narrow(offset, chunk.len()));
        parts.push(train_group(dataset, spec, chunk, chunk_rates, device, &mut relay, isa, chunk_start.as_ref())?);
    }
    let first = &parts[0].network;
    let (sizes, activation, dropout) = (first.sizes.clone(), first.activation, first.dropout);
    let cat = |pick: &dyn Fn(&Network) -> &Vec<Tensor>, i: usize| {
        Tensor::cat(&parts.iter().map(|p| pick(&p.network)[i].shallow_clone()).collect::<Vec<_>>(), 0)
    };
    let layers = sizes.len() - 1;
    let weights = (0..layers).map(|i| cat(&|n: &Network| &n.weights, i)).collect();
    let biases = (0..layers).map(|i| cat(&|n: &Network| &n.biases, i)).collect();
    let members = parts.into_iter().flat_map(|p| p.members).collect();
    Ok(Trained { network: Network::from_tensors(sizes, activation, dropout, weights, biases), members })
}

#[allow(clippy::too_many_arguments)]
fn train_group(
    dataset: &Dataset,
    spec: &TrainSpec,
    seeds: &[u64],
    rates: &[f64],
    device: Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    isa: Option<SimdPath>,
    start: Option<&Network>,
) -> Result<Trained, ModelError> {
    if seeds.is_empty() {
        return Err(ModelError::Config { field: "train.seeds", reason: "no members to train".into() });
    }
    let n = dataset.normalizers.inputs.scale.len();
    let out = dataset.normalizers.targets.scale.len();
    let train = DeviceSplit::new(&dataset.train, &dataset.normalizers.inputs, &dataset.normalizers.targets, device);
    let val = DeviceSplit::new(&dataset.validation, &dataset.normalizers.inputs, &dataset.normalizers.targets, device);
    if train.rows == 0 || val.rows == 0 {
        return Err(ModelError::Config {
            field: "data",
            reason: "training needs non-empty training and validation splits".into(),
        });
    }
    let weights = match &spec.loss_weights {
        Some(w) if w.len() != out => {
            return Err(ModelError::Config {
                field: "train.loss_weights",
                reason: format!("{} weights for {out} outputs", w.len()),
            })
        }
        Some(w) => Some(Tensor::from_slice(&w.iter().map(|&v| v as f32).collect::<Vec<_>>()).to_device(device)),
        None => None,
    };
    let e = seeds.len();
    let sizes = layer_sizes(n, spec.hidden_nodes, spec.extra_hidden_layers, out);
    let net = match start {
        // Own copies of the start's members, which this training then updates in place.
        Some(s) => {
            let own = |ts: &[Tensor]| ts.iter().map(|t| t.detach().copy().set_requires_grad(true)).collect();
            Network::from_tensors(sizes.clone(), spec.activation, spec.dropout, own(&s.weights), own(&s.biases))
        }
        None => Network::new(&sizes, spec.activation, spec.dropout, spec.init, seeds, device),
    };
    let params = net.parameters();
    let mut optimizer = Optimizer::new(spec.optimizer, spec.weight_decay, &params);
    let mut schedule = Schedule::new(&spec.lr_schedule, rates, spec.epochs);
    let mut shuffles: Vec<Rng> = seeds.iter().map(|&s| Rng::new(s).fork(streams::SHUFFLE)).collect();
    let (mut best_w, mut best_b) = net.snapshot();
    let mut members: Vec<MemberResult> = seeds
        .iter()
        .map(|&seed| MemberResult {
            seed,
            curve: Vec::new(),
            best_epoch: None,
            best_val_loss: f64::INFINITY,
            end: MemberEnd::Finished,
        })
        .collect();
    let mut active = vec![true; e];
    // At least one row per batch, whatever the spec says: each batch loop below (training, validation, the
    // kernel's evaluation) advances by it, and a batch of 0 would never end.
    let batch = spec.batch_size.min(train.rows).max(1);
    let threads = tch::get_num_threads();
    // One hidden layer on the CPU: the hand-written kernel (same gradients, a fraction of the memory traffic).
    let mut kernel = isa.map(|isa| {
        // The kernel runs its own threads; the few small libtorch ops left between its epochs gain nothing from
        // OpenMP, whose idle workers would spin on the cores the kernel needs.
        tch::set_num_threads(1);
        let host = (HostSplit::new(&train.x, &train.y), HostSplit::new(&val.x, &val.y));
        let grads: Vec<Tensor> = params.iter().map(|p| p.detach().zeros_like()).collect();
        // Handles on the parameters for the host-side optimizer step, which writes them in place.
        let own: Vec<Tensor> = params.iter().map(|p| p.shallow_clone()).collect();
        (ShallowKernel::new(isa, &sizes, spec), host, grads, Scratch::default(), own)
    });
    // Training batches so far: with each member's seed, what its dropout masks are drawn from.
    let mut step = 0u64;
    for epoch in 0..spec.epochs {
        let started = Instant::now();
        let order_host = epoch_order(&mut shuffles, train.rows);
        let order = match kernel {
            Some(_) => None,
            None => Some(Tensor::from_slice(&order_host).view([e as i64, train.rows as i64]).to_device(device)),
        };
        let mut loss_sum = Tensor::zeros([e as i64], (Kind::Float, device));
        let mut host_loss_sum = vec![0.0f64; e];
        // The libtorch path's rates as a tensor (the kernel's step reads them from the host).
        let lr_on_device = |lr: &[f64], active: &[bool]| order.is_some().then(|| lr_tensor(lr, active, device));
        let mut lr = lr_on_device(&schedule.lr, &active);
        let mut start = 0;
        while start < train.rows {
            let b = batch.min(train.rows - start);
            if let Some((k, (host_train, _), grads, scratch, own)) = kernel.as_mut() {
                let losses = k.train_batch(&net, grads, host_train, &order_host, start, b, &active, scratch);
                optimizer.step_host(own, grads, &lr_host(&schedule.lr, &active));
                for (s, l) in host_loss_sum.iter_mut().zip(losses) {
                    *s += l * b as f64;
                }
            } else if let Some(order) = &order {
                let ix = order.narrow(1, start as i64, b as i64).reshape([-1]);
                let xb = train.x.index_select(0, &ix).view([e as i64, b as i64, n as i64]);
                let yb = train.y.index_select(0, &ix).view([e as i64, b as i64, out as i64]);
                let prediction = net.forward(&xb, Some(DropoutDraw { seeds, step }));
                let loss = member_loss(spec.loss, &prediction, &yb, weights.as_ref());
                // A diverged member must not poison the sum the others' gradients come from.
                let finite = loss.isfinite();
                let total = loss.where_self(&finite, &loss.zeros_like()).sum(Kind::Float);
                zero_grads(&params);
                total.backward();
                let grads: Vec<Tensor> = params.iter().map(|p| p.grad()).collect();
                optimizer.step(&params, &grads, lr.as_ref().expect("the libtorch path has its rates"));
                loss_sum += loss.detach() * b as f64;
            }
            start += b;
            step += 1;
            if matches!(spec.lr_schedule, crate::spec::LrSchedule::Cyclic(_)) {
                schedule.after_batch();
                lr = lr_on_device(&schedule.lr, &active);
            }
        }
        let (train_loss, val_loss) = match kernel.as_mut() {
            Some((k, (_, host_val), _, scratch, _)) => (
                host_loss_sum.iter().map(|s| s / train.rows as f64).collect::<Vec<f64>>(),
                k.evaluate(&net, host_val, batch, scratch),
            ),
            None => {
                (to_host(&(loss_sum / train.rows as f64)), validation_loss(&net, &val, spec, weights.as_ref(), batch))
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        let mut records = vec![None; e];
        let mut improved = vec![false; e];
        for k in 0..e {
            if !active[k] {
                continue;
            }
            let rec =
                EpochRecord { epoch, train_loss: train_loss[k], val_loss: val_loss[k], lr: schedule.lr[k], seconds };
            members[k].curve.push(rec.clone());
            if !(rec.train_loss.is_finite() && rec.val_loss.is_finite()) {
                active[k] = false;
                let what = if rec.train_loss.is_finite() { "validation" } else { "training" };
                members[k].end = MemberEnd::Diverged {
                    epoch,
                    reason: format!(
                        "{what} loss became {}",
                        if rec.train_loss.is_finite() { rec.val_loss } else { rec.train_loss }
                    ),
                };
                continue;
            }
            if rec.val_loss < members[k].best_val_loss {
                members[k].best_val_loss = rec.val_loss;
                members[k].best_epoch = Some(epoch);
                improved[k] = true;
            }
            records[k] = Some(rec);
        }
        keep_best(&net, &mut best_w, &mut best_b, &improved, device);
        schedule.after_epoch(epoch, &val_loss);
        let stop = observer(&EpochReport { epoch, records: &records, network: &net, first: 0 });
        for k in 0..e {
            if active[k] && stop.get(k).copied().unwrap_or(false) {
                active[k] = false;
                members[k].end = MemberEnd::Stopped { epoch };
            }
        }
        if !active.iter().any(|&a| a) {
            break;
        }
    }
    if kernel.is_some() {
        tch::set_num_threads(threads);
    }
    let network = Network::from_tensors(sizes, spec.activation, spec.dropout, best_w, best_b);
    Ok(Trained { network, members })
}

/// Each member's own shuffle of the training rows, `[E, N]` indices into the shared data (offset per member is
/// not needed: every member indexes the same rows).
fn epoch_order(shuffles: &mut [Rng], rows: usize) -> Vec<i64> {
    let mut all = Vec::with_capacity(shuffles.len() * rows);
    let mut perm: Vec<i64> = Vec::with_capacity(rows);
    for rng in shuffles.iter_mut() {
        perm.clear();
        perm.extend(0..rows as i64);
        rng.shuffle(&mut perm);
        all.extend_from_slice(&perm);
    }
    all
}

fn lr_tensor(lr: &[f64], active: &[bool], device: Device) -> Tensor {
    Tensor::from_slice(&lr_host(lr, active)).to_device(device)
}

/// Each member's learning rate, 0 for a stopped member (which freezes it).
fn lr_host(lr: &[f64], active: &[bool]) -> Vec<f32> {
    lr.iter().zip(active).map(|(&l, &a)| if a { l as f32 } else { 0.0 }).collect()
}

fn to_host(t: &Tensor) -> Vec<f64> {
    Vec::<f32>::try_from(&t.to_device(Device::Cpu))
        .expect("a loss vector converts")
        .into_iter()
        .map(f64::from)
        .collect()
}

/// Batch-size-weighted mean of the per-batch losses over the validation split, per member (as Lightning logs it).
fn validation_loss(
    net: &Network,
    val: &DeviceSplit,
    spec: &TrainSpec,
    weights: Option<&Tensor>,
    batch: usize,
) -> Vec<f64> {
    let e = net.members() as i64;
    tch::no_grad(|| {
        let mut sum = Tensor::zeros([e], (Kind::Float, net.device()));
        let mut start = 0;
        while start < val.rows {
            let b = batch.min(val.rows - start);
            let xb = val.x.narrow(0, start as i64, b as i64).unsqueeze(0).expand([e, -1, -1], false);
            let yb = val.y.narrow(0, start as i64, b as i64).unsqueeze(0).expand([e, -1, -1], false);
            sum += member_loss(spec.loss, &net.forward(&xb, None), &yb, weights) * b as f64;
            start += b;
        }
        to_host(&(sum / val.rows as f64))
    })
}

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
    use crate::spec::{Activation, ExperimentSpec, LossMetric, OptimizerKind, SpecSource};
    use moldy_kernels::isa::testing::skipped;
    use std::path::Path;

    fn dataset(samples: usize) -> Dataset {
        let text =
            format!("name: t\nplant: {{kind: pendulum}}\ndata: {{source: simulate, samples: {samples}, dt: 0.02}}\n");
        let spec: ExperimentSpec = SpecSource::from_text(Path::new("t.yaml"), text).load().unwrap();
        let dir = crate::test_dir::TempDir::new("trainer");
        crate::data::prepare(&spec, Path::new("."), &dir.0).unwrap().dataset
    }

    fn spec(epochs: usize) -> TrainSpec {
        TrainSpec { hidden_nodes: 32, epochs, batch_size: 64, loss: LossMetric::SmoothL1, ..Default::default() }
    }

    fn flat(net: &Network, member: i64) -> Vec<f32> {
        net.weights
            .iter()
            .chain(&net.biases)
            .flat_map(|t| Vec::<f32>::try_from(&t.get(member).flatten(0, -1)).unwrap())
            .collect()
    }

    fn no_stop(_: &EpochReport) -> Vec<bool> {
        Vec::new()
    }

    #[test]
    fn fine_tuning_starts_every_member_from_the_given_models() {
        let d = dataset(400);
        let s = spec(1);
        let first = train(&d, &s, &[1, 2], Device::Cpu, &mut no_stop).unwrap();
        let weights = |n: &Network, k: usize| Vec::<f32>::try_from(&n.weights[0].get(k as i64).flatten(0, -1)).unwrap();
        // A learning rate too small to move anything: three members start (and stay) where the two models are,
        // member 2 cycling back to model 0.
        let still = TrainSpec { learning_rate: 1e-30, optimizer: OptimizerKind::Sgd, ..s.clone() };
        let tuned = train_from(&d, &still, &[7, 8, 9], Device::Cpu, &mut no_stop, &first.network).unwrap();
        assert_eq!(weights(&tuned.network, 0), weights(&first.network, 0));
        assert_eq!(weights(&tuned.network, 1), weights(&first.network, 1));
        assert_eq!(weights(&tuned.network, 2), weights(&first.network, 0));
        // With a real rate it learns on from there, not from a fresh initialization.
        let moved = train_from(&d, &s, &[7], Device::Cpu, &mut no_stop, &first.network).unwrap();
        let (w0, w1) = (weights(&first.network, 0), weights(&moved.network, 0));
        assert_ne!(w0, w1);
        let change: f32 = w0.iter().zip(&w1).map(|(a, b)| (a - b).abs()).sum::<f32>() / w0.len() as f32;
        let fresh = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        let apart: f32 =
            w0.iter().zip(&weights(&fresh.network, 0)).map(|(a, b)| (a - b).abs()).sum::<f32>() / w0.len() as f32;
        assert!(change < apart / 5.0, "fine-tuning moved the weights {change}, a fresh model is {apart} away");
        // Other sizes are refused.
        let wide = TrainSpec { hidden_nodes: 64, ..s };
        let Err(err) = train_from(&d, &wide, &[7], Device::Cpu, &mut no_stop, &first.network) else {
            panic!("other sizes must be refused")
        };
        let err = err.to_string();
        assert!(err.contains("train.start_from") && err.contains("[3, 64, 2]"), "{err}");
    }

    #[test]
    fn member_k_of_a_batched_run_matches_a_lone_run_with_seed_k() {
        let d = dataset(600);
        let s = spec(3);
        let batched = train(&d, &s, &[3, 4, 5], Device::Cpu, &mut no_stop).unwrap();
        let lone = train(&d, &s, &[4], Device::Cpu, &mut no_stop).unwrap();
        let (a, b) = (flat(&batched.network, 1), flat(&lone.network, 0));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "member 1 differs from the lone seed-4 run by {worst}");
        for (r1, r2) in batched.members[1].curve.iter().zip(&lone.members[0].curve) {
            assert!((r1.val_loss - r2.val_loss).abs() < 1e-6 * r2.val_loss.abs().max(1.0));
        }
        assert_ne!(flat(&batched.network, 0), flat(&batched.network, 1), "different seeds, different members");
    }

    #[test]
    fn dropout_masks_are_each_members_own_and_other_threads_do_not_change_them() {
        let d = dataset(600);
        let s = TrainSpec { dropout: 0.3, extra_hidden_layers: 1, ..spec(3) };
        let run = |seeds: &[u64]| train(&d, &s, seeds, Device::Cpu, &mut no_stop).unwrap();
        let batched = run(&[3, 4, 5]);
        let lone = run(&[4]);
        let (a, b) = (flat(&batched.network, 1), flat(&lone.network, 0));
        let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5, "member 1 differs from the lone seed-4 run by {worst}");
        // Two trainings at once draw their masks from the one libtorch generator; each still gets its own numbers.
        let (x, y) = std::thread::scope(|scope| {
            let x = scope.spawn(|| run(&[4]));
            let y = scope.spawn(|| run(&[3, 4, 5]));
            (x.join().unwrap(), y.join().unwrap())
        });
        assert_eq!(flat(&x.network, 0), b);
        assert_eq!(flat(&y.network, 1), a);
        // Dropout is on: the same seed without it trains another model.
        let plain = train(&d, &TrainSpec { dropout: 0.0, ..s.clone() }, &[4], Device::Cpu, &mut no_stop).unwrap();
        assert_ne!(flat(&plain.network, 0), b);
    }

    #[test]
    fn members_with_their_own_learning_rates_match_lone_runs_with_those_rates() {
        let d = dataset(600);
        let s = spec(3);
        let rates = [3e-3, 1e-3, 3e-4];
        for engine in [Engine::Auto, Engine::Libtorch] {
            let shared = train_members(&d, &s, &[7, 7, 8], &rates, Device::Cpu, &mut no_stop, engine).unwrap();
            for (k, (&seed, &lr)) in [7u64, 7, 8].iter().zip(&rates).enumerate() {
                let alone = TrainSpec { learning_rate: lr, ..s.clone() };
                let lone = train_with(&d, &alone, &[seed], Device::Cpu, &mut no_stop, engine).unwrap();
                let (a, b) = (flat(&shared.network, k as i64), flat(&lone.network, 0));
                let worst = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-5, "{engine:?} member {k} (lr {lr}) differs from its lone run by {worst}");
            }
            // The same seed with another rate is another model.
            assert_ne!(flat(&shared.network, 0), flat(&shared.network, 1));
        }
        assert!(train_members(&d, &s, &[1, 2], &[1e-3], Device::Cpu, &mut no_stop, Engine::Auto).is_err());
    }

    /// The engines this machine can train with: libtorch always, and the shallow kernel on every SIMD path this
    /// machine has (a loud skip of `test`'s kernel half where the switch is off).
    fn engines(test: &str) -> Vec<Option<SimdPath>> {
        if std::env::var("MOLDY_TRAIN_KERNEL").as_deref() == Ok("libtorch") {
            skipped(test, "MOLDY_TRAIN_KERNEL=libtorch turns the kernel off");
            return vec![None];
        }
        let kernel = shallow_kernel::usable(&spec(1), Device::Cpu, 3, 2);
        assert!(kernel.is_some(), "the kernel refused the shape");
        std::iter::once(None).chain(moldy_kernels::testing::paths(test).into_iter().map(Some)).collect()
    }

    #[test]
    fn training_in_groups_changes_nothing_but_speed() {
        let d = dataset(400);
        let s = spec(3);
        for isa in engines("trainer::training_in_groups_changes_nothing_but_speed (kernel half)") {
            let rates = [s.learning_rate; 3];
            let whole = train_in_groups(&d, &s, &[3, 4, 5], &rates, Device::Cpu, &mut no_stop, 3, isa, None).unwrap();
            let mut seen = Vec::new();
            let mut watch = |r: &EpochReport| {
                seen.push((r.epoch, r.records.iter().map(Option::is_some).collect::<Vec<_>>()));
                vec![false, false, r.epoch == 0]
            };
            let split = train_in_groups(&d, &s, &[3, 4, 5], &rates, Device::Cpu, &mut watch, 2, isa, None).unwrap();
            for k in 0..2 {
                assert_eq!(flat(&whole.network, k), flat(&split.network, k), "member {k}, kernel {}", isa.is_some());
            }
            // The observer saw whole-run indices: group 2 holds only member 2, which it stopped after epoch 0.
            assert_eq!(seen.last().unwrap(), &(0, vec![false, false, true]));
            assert_eq!(split.members[2].end, MemberEnd::Stopped { epoch: 0 });
            assert_eq!(split.members.len(), 3);
        }
    }

    #[test]
    fn the_shallow_kernel_trains_like_the_libtorch_path() {
        let d = dataset(500);
        let engines = engines("trainer::the_shallow_kernel_trains_like_the_libtorch_path");
        for isa in engines.into_iter().flatten() {
            the_kernel_trains_like_libtorch(&d, isa);
        }
    }

    fn the_kernel_trains_like_libtorch(d: &Dataset, isa: SimdPath) {
        for (loss, activation) in [(LossMetric::SmoothL1, Activation::Relu), (LossMetric::Cosine, Activation::Tanh)] {
            let s = TrainSpec { loss, activation, hidden_nodes: 40, ..spec(3) };
            let rates = [s.learning_rate; 2];
            let a = train_in_groups(d, &s, &[3, 4], &rates, Device::Cpu, &mut no_stop, 2, Some(isa), None).unwrap();
            let b = train_in_groups(d, &s, &[3, 4], &rates, Device::Cpu, &mut no_stop, 2, None, None).unwrap();
            for k in 0..2 {
                let (wa, wb) = (flat(&a.network, k), flat(&b.network, k));
                let worst = wa.iter().zip(&wb).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-3, "{isa} {loss:?}/{activation:?} member {k}: weights differ by {worst}");
                for (ra, rb) in a.members[k as usize].curve.iter().zip(&b.members[k as usize].curve) {
                    let tol = 1e-4 * rb.val_loss.abs().max(1.0);
                    assert!((ra.val_loss - rb.val_loss).abs() < tol, "{ra:?} vs {rb:?}");
                    assert!((ra.train_loss - rb.train_loss).abs() < tol, "{ra:?} vs {rb:?}");
                }
            }
        }
    }

    #[test]
    fn same_seed_gives_identical_weights_and_training_learns() {
        let d = dataset(600);
        let s = spec(15);
        let a = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        let b = train(&d, &s, &[7], Device::Cpu, &mut no_stop).unwrap();
        assert_eq!(flat(&a.network, 0), flat(&b.network, 0));
        let curve = &a.members[0].curve;
        assert_eq!(curve.len(), 15);
        let best = a.members[0].best_val_loss;
        assert!(best < 0.5 * curve[0].val_loss, "validation loss {} → {best}", curve[0].val_loss);
        // The kept weights are those of the best epoch.
        let e = a.members[0].best_epoch.unwrap();
        assert_eq!(curve[e].val_loss, best);
        assert!(curve.iter().all(|r| r.val_loss >= best));
    }

    #[test]
    fn divergence_is_recorded_and_the_observer_stops_members_one_by_one() {
        let d = dataset(300);
        let s = TrainSpec { optimizer: OptimizerKind::Sgd, learning_rate: 1e12, ..spec(5) };
        let t = train(&d, &s, &[1, 2], Device::Cpu, &mut no_stop).unwrap();
        for m in &t.members {
            assert!(matches!(m.end, MemberEnd::Diverged { .. }), "{:?}", m.end);
        }
        // The observer can stop one member; the other carries on to the end.
        let s = spec(4);
        let mut stop_first = |r: &EpochReport| vec![r.epoch == 1, false];
        let t = train(&d, &s, &[1, 2], Device::Cpu, &mut stop_first).unwrap();
        assert_eq!(t.members[0].end, MemberEnd::Stopped { epoch: 1 });
        assert_eq!(t.members[0].curve.len(), 2);
        assert_eq!(t.members[1].end, MemberEnd::Finished);
        assert_eq!(t.members[1].curve.len(), 4);
    }
}
