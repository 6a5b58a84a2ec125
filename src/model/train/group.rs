//! One group of members trained together in one batched network: the data on the device, the initial network, and
//! the epoch loop (shuffle, train every batch on libtorch or on the CPU kernels, validate, record, ask the
//! observer), each a step of its own.

use std::time::Instant;

use tch::{Device, Kind, Tensor};

use super::cpu_kernel::Batch;
use super::kernel_path::KernelPath;
use super::loss::member_loss;
use super::optimizer::{zero_grads, Optimizer};
use super::outcome::{EpochLosses, EpochReport, Ledger, Trained};
use super::schedule::Schedule;
use crate::data::{Dataset, Normalizer, Split};
use crate::model::error::ModelError;
use crate::model::network::{layer_sizes, DropoutDraw, Network};
use crate::spec::{LrSchedule, TrainSpec};
use crate::util::rng::{streams, Rng};
use moldy_kernels::SimdPath;

/// The members one batched network trains: member k has seed `seeds[k]` and learning rate `rates[k]`, and starts
/// from member k of `start` when given (else from its seed's initialization); `isa` is the CPU kernels' path,
/// `None` for libtorch.
#[derive(Clone, Copy)]
pub(super) struct Members<'a> {
    pub dataset: &'a Dataset,
    pub spec: &'a TrainSpec,
    pub seeds: &'a [u64],
    pub rates: &'a [f64],
    pub device: Device,
    pub isa: Option<SimdPath>,
    pub start: Option<&'a Network>,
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

/// A group's data on its device: both splits, and the loss's per-output weights.
struct GroupData {
    train: DeviceSplit,
    val: DeviceSplit,
    weights: Option<Tensor>,
}

impl GroupData {
    /// Refuses an empty group, an empty split and loss weights that do not match the outputs.
    fn new(m: &Members) -> Result<Self, ModelError> {
        if m.seeds.is_empty() {
            return Err(ModelError::Config { field: "train.seeds", reason: "no members to train".into() });
        }
        let (d, device) = (m.dataset, m.device);
        let out = d.normalizers.targets.scale.len();
        let train = DeviceSplit::new(&d.train, &d.normalizers.inputs, &d.normalizers.targets, device);
        let val = DeviceSplit::new(&d.validation, &d.normalizers.inputs, &d.normalizers.targets, device);
        if train.rows == 0 || val.rows == 0 {
            return Err(ModelError::Config {
                field: "data",
                reason: "training needs non-empty training and validation splits".into(),
            });
        }
        let weights = match &m.spec.loss_weights {
            Some(w) if w.len() != out => {
                return Err(ModelError::Config {
                    field: "train.loss_weights",
                    reason: format!("{} weights for {out} outputs", w.len()),
                })
            }
            Some(w) => Some(Tensor::from_slice(&w.iter().map(|&v| v as f32).collect::<Vec<_>>()).to_device(device)),
            None => None,
        };
        Ok(Self { train, val, weights })
    }
}

/// The layer widths of `m`'s network.
fn sizes(m: &Members) -> Vec<usize> {
    let (n, out) = (m.dataset.normalizers.inputs.scale.len(), m.dataset.normalizers.targets.scale.len());
    layer_sizes(n, m.spec.hidden_nodes, m.spec.extra_hidden_layers, out)
}

/// The network a group starts from: its own copies of the start's members (which training then updates in place),
/// or each seed's initialization.
fn initial_network(m: &Members, sizes: &[usize]) -> Network {
    let spec = m.spec;
    match m.start {
        Some(s) => {
            let own = |ts: &[Tensor]| ts.iter().map(|t| t.detach().copy().set_requires_grad(true)).collect();
            Network::from_tensors(sizes.to_vec(), spec.activation, spec.dropout, own(&s.weights), own(&s.biases))
        }
        None => Network::new(sizes, spec.activation, spec.dropout, spec.init, m.seeds, m.device),
    }
}

/// What computes a group's batches: libtorch's autograd with its optimizer, or the shallow kernel on the host.
enum Stepper {
    Libtorch(Optimizer),
    /// Boxed: its state is several times the size of the libtorch optimizer's handles.
    Kernel(Box<KernelPath>),
}

/// What every batch of one epoch shares.
struct Epoch<'a> {
    /// Each member's shuffle of the training rows, `[E, rows]`.
    order: &'a [i64],
    active: &'a [bool],
    batch: usize,
}

/// Trains the members of `m` for `spec.epochs` epochs (fewer when the observer stops them all or all diverge), and
/// returns each member's best-epoch weights.
pub(super) fn train_group(
    m: &Members,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<Trained, ModelError> {
    let data = GroupData::new(m)?;
    let spec = m.spec;
    let sizes = sizes(m);
    let mut net = initial_network(m, &sizes);
    let mut schedule = Schedule::new(&spec.lr_schedule, m.rates, spec.epochs);
    let mut shuffles: Vec<Rng> = m.seeds.iter().map(|&s| Rng::new(s).fork(streams::SHUFFLE)).collect();
    let mut ledger = Ledger::new(m.seeds, &net);
    // At least one row per batch, whatever the spec says: each batch loop below (training, validation, the
    // kernel's evaluation) advances by it, and a batch of 0 would never end.
    let batch = spec.batch_size.min(data.train.rows).max(1);
    // On the CPU: moldy's kernels (same gradients, a fraction of the memory traffic).
    let mut stepper = match m.isa {
        Some(isa) => {
            let path = KernelPath::new(isa, &net, spec, (&data.train.x, &data.train.y), (&data.val.x, &data.val.y));
            Stepper::Kernel(Box::new(path))
        }
        None => Stepper::Libtorch(Optimizer::new(spec.optimizer, spec.weight_decay, &net.parameters())),
    };
    // Training batches so far: with each member's seed, what its dropout masks are drawn from.
    let mut step = 0u64;
    for epoch in 0..spec.epochs {
        let started = Instant::now();
        let order = epoch_order(&mut shuffles, data.train.rows);
        let plan = Epoch { order: &order, active: ledger.active(), batch };
        let (train, validation) = match &mut stepper {
            Stepper::Kernel(k) => {
                let train = kernel_epoch(k, &plan, m, &mut schedule, &mut step);
                let validation = k.validation_loss(batch);
                // What reads the network next (the best-epoch snapshot, the observer) reads its tensors.
                k.write_to(&mut net);
                (train, validation)
            }
            Stepper::Libtorch(optimizer) => {
                let train = libtorch_epoch(optimizer, &net, m, &data, &plan, &mut schedule, &mut step);
                (train, validation_loss(&net, &data.val, spec, data.weights.as_ref(), batch))
            }
        };
        let losses = EpochLosses { epoch, train, validation, seconds: started.elapsed().as_secs_f64() };
        let records = ledger.record(&losses, &schedule.lr, &net);
        schedule.after_epoch(epoch, &losses.validation);
        let stop = observer(&EpochReport { epoch, records: &records, network: &net, first: 0 });
        if !ledger.stop(epoch, &stop) {
            break;
        }
    }
    if let Stepper::Kernel(k) = stepper {
        k.finish();
    }
    Ok(ledger.finish(sizes, spec))
}

/// The batches of an epoch over `rows` rows: each one's first row and length.
fn batches(rows: usize, batch: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..rows).step_by(batch).map(move |start| (start, batch.min(rows - start)))
}

/// After each training batch: one more step, and the cyclic schedule's move. True when the rates changed.
fn after_batch(spec: &TrainSpec, schedule: &mut Schedule, step: &mut u64) -> bool {
    *step += 1;
    let cyclic = matches!(spec.lr_schedule, LrSchedule::Cyclic(_));
    if cyclic {
        schedule.after_batch();
    }
    cyclic
}

/// One epoch on the CPU kernels; each member's batch-size-weighted mean training loss.
fn kernel_epoch(k: &mut KernelPath, plan: &Epoch, m: &Members, schedule: &mut Schedule, step: &mut u64) -> Vec<f64> {
    let rows = k.train_rows();
    let mut loss_sum = vec![0.0f64; plan.active.len()];
    for (start, b) in batches(rows, plan.batch) {
        let batch = Batch { order: plan.order, start, len: b };
        let dropout = DropoutDraw { seeds: m.seeds, step: *step };
        let losses = k.train_batch(batch, plan.active, dropout, &lr_host(&schedule.lr, plan.active));
        for (s, l) in loss_sum.iter_mut().zip(losses) {
            *s += l * b as f64;
        }
        after_batch(m.spec, schedule, step);
    }
    loss_sum.iter().map(|s| s / rows as f64).collect()
}

/// One epoch on libtorch with autograd; each member's batch-size-weighted mean training loss.
fn libtorch_epoch(
    optimizer: &mut Optimizer,
    net: &Network,
    m: &Members,
    data: &GroupData,
    plan: &Epoch,
    schedule: &mut Schedule,
    step: &mut u64,
) -> Vec<f64> {
    let (e, rows, device) = (m.seeds.len() as i64, data.train.rows, m.device);
    let (n, out) = (m.dataset.normalizers.inputs.scale.len() as i64, m.dataset.normalizers.targets.scale.len() as i64);
    let order = Tensor::from_slice(plan.order).view([e, rows as i64]).to_device(device);
    let mut loss_sum = Tensor::zeros([e], (Kind::Float, device));
    let mut lr = lr_tensor(&schedule.lr, plan.active, device);
    let params = net.parameters();
    for (start, b) in batches(rows, plan.batch) {
        let ix = order.narrow(1, start as i64, b as i64).reshape([-1]);
        let xb = data.train.x.index_select(0, &ix).view([e, b as i64, n]);
        let yb = data.train.y.index_select(0, &ix).view([e, b as i64, out]);
        let prediction = net.forward(&xb, Some(DropoutDraw { seeds: m.seeds, step: *step }));
        let loss = member_loss(m.spec.loss, &prediction, &yb, data.weights.as_ref());
        // A diverged member must not poison the sum the others' gradients come from.
        let finite = loss.isfinite();
        let total = loss.where_self(&finite, &loss.zeros_like()).sum(Kind::Float);
        zero_grads(&params);
        total.backward();
        let grads: Vec<Tensor> = params.iter().map(|p| p.grad()).collect();
        optimizer.step(&params, &grads, &lr);
        loss_sum += loss.detach() * b as f64;
        if after_batch(m.spec, schedule, step) {
            lr = lr_tensor(&schedule.lr, plan.active, device);
        }
    }
    to_host(&(loss_sum / rows as f64))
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
        for (start, b) in batches(val.rows, batch) {
            let xb = val.x.narrow(0, start as i64, b as i64).unsqueeze(0).expand([e, -1, -1], false);
            let yb = val.y.narrow(0, start as i64, b as i64).unsqueeze(0).expand([e, -1, -1], false);
            sum += member_loss(spec.loss, &net.forward(&xb, None), &yb, weights) * b as f64;
        }
        to_host(&(sum / val.rows as f64))
    })
}
