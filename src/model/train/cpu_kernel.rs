//! `CpuKernel`: training on the CPU through moldy's own kernels, which keep a chunk of rows' activations in the
//! core's cache instead of streaming the batch's `[B, width]` tensors through memory once per libtorch op: one
//! hidden layer without dropout on `moldy_kernels::shallow` (whole hidden units in registers), every other network
//! on `moldy_kernels::dense` (register-tiled products for any depth, dropout masks applied). This file drives them
//! from host copies of the network's parameters (`HostParams`) and adds the losses and the dropout masks; it
//! computes the same gradients as autograd over `Network::forward` and `member_loss` (tested against them on every
//! path); the schedules and bookkeeping stay shared with the libtorch path, and the optimizer's rules are its.
//!
//! Rows are processed in fixed chunks whose partial gradients are summed in chunk order, so results do not depend
//! on how many threads run the chunks.

use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use moldy_kernels::dense::{Dense, DensePacked, LayerParams};
use moldy_kernels::shallow::{Packed, Shallow, CHUNK};
use moldy_kernels::SimdPath;

use crate::model::network::{DropoutDraw, Network};
use crate::spec::{Activation, LossMetric, TrainSpec};

/// The SIMD path a training of `inputs → outputs` runs its kernel on, or `None` when it cannot: on a GPU, where
/// libtorch is the path, and under `MOLDY_TRAIN_KERNEL=libtorch`. Every network on the CPU takes a kernel, on
/// every path, the portable one included: with libtorch held to its own portable kernels too, the portable kernel
/// trains faster (`moldy bench train` under `MOLDY_ISA=portable ATEN_CPU_CAPABILITY=default` measures both).
pub fn usable(spec: &TrainSpec, device: Device, inputs: usize, outputs: usize) -> Option<SimdPath> {
    let shape = device == Device::Cpu
        && spec.hidden_nodes > 0
        && inputs > 0
        && outputs > 0
        && std::env::var("MOLDY_TRAIN_KERNEL").map_or(true, |v| v != "libtorch");
    shape.then(SimdPath::best)
}

/// The path a CPU training of `inputs → outputs` with `spec` runs its kernel on (`None`: libtorch).
pub fn cpu_path(spec: &TrainSpec, inputs: usize, outputs: usize) -> Option<SimdPath> {
    usable(spec, Device::Cpu, inputs, outputs)
}

/// The kernels crate's activation for a spec's.
pub(crate) fn kernel_activation(a: Activation) -> moldy_kernels::Activation {
    match a {
        Activation::Relu => moldy_kernels::Activation::Relu,
        Activation::LeakyRelu => moldy_kernels::Activation::LeakyRelu,
        Activation::Tanh => moldy_kernels::Activation::Tanh,
        Activation::Sigmoid => moldy_kernels::Activation::Sigmoid,
    }
}

/// Normalized inputs and targets on the host, row-major.
pub struct HostSplit {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub rows: usize,
}

impl HostSplit {
    pub fn new(x: &Tensor, y: &Tensor) -> Self {
        let rows = x.size()[0] as usize;
        let host = |t: &Tensor| Vec::<f32>::try_from(&t.to_kind(Kind::Float).flatten(0, -1)).expect("a float tensor");
        Self { x: host(x), y: host(y), rows }
    }
}

/// A one-hidden-layer ensemble's parameters as host vectors, in `Network::parameters`'s order (`W1 [E, in, hidden]`,
/// `W2 [E, hidden, out]`, `b1 [E, 1, hidden]`, `b2 [E, 1, out]`), each row-major: the kernel path's own copy, which
/// it updates batch by batch and writes back to the network's tensors where those are read. Owning the floats (not
/// viewing a tensor's memory) is what keeps this path free of `unsafe`: the network's tensors have other handles.
pub struct HostParams {
    pub values: Vec<Vec<f32>>,
    shapes: Vec<Vec<i64>>,
}

impl HostParams {
    /// Copies of `net`'s parameters.
    pub fn of(net: &Network) -> Self {
        let params = net.parameters();
        let values = params
            .iter()
            .map(|p| Vec::<f32>::try_from(&p.detach().to_kind(Kind::Float).flatten(0, -1)).expect("a float tensor"))
            .collect();
        Self { values, shapes: params.iter().map(|p| p.size()).collect() }
    }

    /// Zeros of the same shapes (a gradient's buffers).
    pub fn zeros_like(&self) -> Self {
        Self { values: self.values.iter().map(|v| vec![0.0; v.len()]).collect(), shapes: self.shapes.clone() }
    }

    pub fn members(&self) -> usize {
        self.shapes[0][0] as usize
    }

    /// Parameter `i` as a tensor of its shape.
    pub fn tensor(&self, i: usize) -> Tensor {
        Tensor::from_slice(&self.values[i]).view(self.shapes[i].as_slice())
    }

    /// Writes these values into `net`'s parameters (which keep their identity and their autograd flag).
    pub fn write_to(&self, net: &mut Network) {
        tch::no_grad(|| {
            for (i, p) in net.weights.iter_mut().chain(net.biases.iter_mut()).enumerate() {
                p.f_copy_(&self.tensor(i)).expect("host parameters keep the network's shapes");
            }
        });
    }
}

/// One training batch: rows `start..start + len` of each member's shuffled `order` (`[E, rows]`).
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    pub order: &'a [i64],
    pub start: usize,
    pub len: usize,
}

/// The forward and backward passes of one network shape on the path chosen by `usable`.
enum Layers {
    /// One hidden layer of at most `MAX_IN` inputs and `MAX_OUT` outputs, without dropout.
    Shallow(Shallow),
    /// Every other network.
    Dense(Dense),
}

/// One member's parameters in its kernel's layouts.
enum PackedMember<'a> {
    Shallow(Packed<'a>),
    Dense(&'a DensePacked),
}

/// The kernel for one network shape, loss and activation.
pub struct CpuKernel {
    layers: Layers,
    /// Layer widths, `[in, hidden…, out]`.
    sizes: Vec<usize>,
    n_out: usize,
    loss: LossMetric,
    weights: Vec<f32>,
    /// Dropout's probability after each hidden layer while training.
    dropout: f64,
}

/// Per-chunk buffers of one batch; reused across batches.
#[derive(Default)]
pub struct Scratch {
    hidden: Vec<f32>,
    pred: Vec<f32>,
    grad_out: Vec<f32>,
    partials: Vec<f32>,
    /// The batch's dropout multipliers, `[member][hidden layer][row · width]`; empty without dropout.
    masks: Vec<Vec<Vec<f32>>>,
    /// The dense kernel's packed members, repacked each batch.
    packed: Vec<DensePacked>,
}

impl CpuKernel {
    pub fn new(path: SimdPath, sizes: &[usize], spec: &TrainSpec) -> Self {
        let n_out = sizes[sizes.len() - 1];
        let weights = spec.loss_weights.as_ref().map_or(vec![1.0; n_out], |w| w.iter().map(|&v| v as f32).collect());
        let activation = kernel_activation(spec.activation);
        let shallow = match sizes {
            &[n, h, o] if spec.dropout == 0.0 => Shallow::new(path, n, h, o, activation),
            _ => None,
        };
        let layers = match shallow {
            Some(kernel) => Layers::Shallow(kernel),
            None => Layers::Dense(Dense::new(path, sizes, activation).expect("`usable` bounds the kernel's shapes")),
        };
        Self { layers, sizes: sizes.to_vec(), n_out, loss: spec.loss, weights, dropout: spec.dropout }
    }

    /// The parameters of members `group` in the kernel's layouts; a dense kernel's go into `dense`, whose buffers
    /// serve batch after batch.
    fn members<'a>(
        &self,
        params: &'a HostParams,
        group: std::ops::Range<usize>,
        dense: &'a mut Vec<DensePacked>,
    ) -> Vec<PackedMember<'a>> {
        let layers = self.sizes.len() - 1;
        let of = |m: usize, l: usize| {
            let (n, o) = (self.sizes[l], self.sizes[l + 1]);
            let (w, b) = (&params.values[l], &params.values[layers + l]);
            (&w[m * n * o..(m + 1) * n * o], &b[m * o..(m + 1) * o])
        };
        let (first, e) = (group.start, group.len());
        match &self.layers {
            Layers::Shallow(kernel) => group
                .into_par_iter()
                .map(|m| {
                    let ((w1, b1), (w2, b2)) = (of(m, 0), of(m, 1));
                    PackedMember::Shallow(kernel.pack(w1, b1, w2, b2))
                })
                .collect(),
            Layers::Dense(kernel) => {
                // In parallel: a deep member's packing copies every weight twice (once transposed), once per batch.
                dense.resize_with(e, DensePacked::default);
                dense.par_iter_mut().enumerate().for_each(|(m, packed)| {
                    let parts: Vec<LayerParams> = (0..layers).map(|l| of(first + m, l)).collect();
                    kernel.pack_into(&parts, packed);
                });
                dense.iter().map(PackedMember::Dense).collect()
            }
        }
    }

    fn hidden_len(&self) -> usize {
        match &self.layers {
            Layers::Shallow(k) => k.hidden_len(),
            Layers::Dense(k) => k.hidden_len(),
        }
    }

    fn grad_len(&self) -> usize {
        match &self.layers {
            Layers::Shallow(k) => k.grad_len(),
            Layers::Dense(k) => k.grad_len(),
        }
    }

    /// Chunk `c`'s rows (`len` of them) of member `m`'s dropout multipliers, per hidden layer; `None` without
    /// dropout (or outside training).
    fn chunk_masks<'a>(&self, masks: &'a [Vec<Vec<f32>>], m: usize, c: usize, len: usize) -> Option<Vec<&'a [f32]>> {
        let member = masks.get(m)?;
        let widths = &self.sizes[1..self.sizes.len() - 1];
        Some(member.iter().zip(widths).map(|(mask, &w)| &mask[c * CHUNK * w..(c * CHUNK + len) * w]).collect())
    }

    /// One training batch for every active member, with the dropout masks `dropout` draws (those of the libtorch
    /// path). Writes each member's gradient into `grads` (laid out as `params`) and returns its batch loss; a member
    /// whose loss is not finite gets a zero gradient, as on the libtorch path.
    #[allow(clippy::too_many_arguments)]
    pub fn train_batch(
        &self,
        params: &HostParams,
        grads: &mut HostParams,
        data: &HostSplit,
        batch: Batch,
        active: &[bool],
        dropout: DropoutDraw,
        scratch: &mut Scratch,
    ) -> Vec<f64> {
        let Batch { order, start, len: b } = batch;
        let e = params.members();
        let rows_of = |m: usize| -> Vec<usize> {
            order[m * data.rows + start..m * data.rows + start + b].iter().map(|&i| i as usize).collect()
        };
        let rows: Vec<Vec<usize>> = (0..e).map(|m| if active[m] { rows_of(m) } else { Vec::new() }).collect();
        scratch.masks = if self.dropout > 0.0 {
            dropout.host_masks(b, &self.sizes[1..self.sizes.len() - 1], self.dropout)
        } else {
            Vec::new()
        };
        let mut packed = std::mem::take(&mut scratch.packed);
        let mut losses = Vec::with_capacity(e);
        // A few members at a time, from packing to gradient, so that their weights and activations are still in
        // the core's cache for the backward pass: enough for every thread, each member's arithmetic the same
        // whatever the group.
        for group in member_groups(e) {
            let members = self.members(params, group.clone(), &mut packed);
            let rows = &rows[group.clone()];
            let group_losses = self.forward_and_loss(&members, group.start, data, rows, b, scratch);
            self.backward(&members, group.start, data, rows, b, scratch);
            let contributes: Vec<bool> =
                group_losses.iter().zip(&active[group.clone()]).map(|(l, &a)| a && l.is_finite()).collect();
            self.write_grads(grads, group.start, &contributes, b, scratch);
            losses.extend(group_losses);
        }
        scratch.packed = packed;
        losses
    }

    /// The batch-size-weighted mean of per-batch losses over `data` in order, per member (as the libtorch path
    /// computes validation loss).
    pub fn evaluate(&self, params: &HostParams, data: &HostSplit, batch: usize, scratch: &mut Scratch) -> Vec<f64> {
        let e = params.members();
        let mut packed = std::mem::take(&mut scratch.packed);
        // Evaluation runs without dropout.
        scratch.masks.clear();
        let mut sum = vec![0.0; e];
        // A few members at a time over every batch, their weights staying in cache.
        for group in member_groups(e) {
            let members = self.members(params, group.clone(), &mut packed);
            let mut start = 0;
            while start < data.rows {
                let b = batch.min(data.rows - start);
                let rows: Vec<Vec<usize>> = group.clone().map(|_| (start..start + b).collect()).collect();
                let losses = self.forward_and_loss(&members, group.start, data, &rows, b, scratch);
                for (s, l) in sum[group.clone()].iter_mut().zip(losses) {
                    *s += l * b as f64;
                }
                start += b;
            }
        }
        scratch.packed = packed;
        sum.into_iter().map(|s| s / data.rows as f64).collect()
    }

    /// Forward pass of every member with rows (hidden activations kept in `scratch` for the backward pass), then
    /// each member's loss and its gradient with respect to the predictions (`scratch.grad_out`). `members[m]` is
    /// member `first + m` of the ensemble (whose dropout masks it takes).
    fn forward_and_loss(
        &self,
        members: &[PackedMember],
        first: usize,
        data: &HostSplit,
        rows: &[Vec<usize>],
        b: usize,
        scratch: &mut Scratch,
    ) -> Vec<f64> {
        let o = self.n_out;
        let e = members.len();
        let chunks = b.div_ceil(CHUNK);
        // Per-chunk blocks, padded to whole chunks: member m's rows start at block m · chunks, in order.
        let stride = chunks * CHUNK * o;
        let slot = self.hidden_len();
        scratch.hidden.resize(e * chunks * slot, 0.0);
        scratch.pred.resize(e * stride, 0.0);
        scratch.grad_out.resize(e * stride, 0.0);
        let count = (b * o) as f64;
        let elementwise = self.loss != LossMetric::Cosine;
        let hidden_chunks = scratch.hidden.par_chunks_mut(slot);
        let pred_chunks = scratch.pred.par_chunks_mut(CHUNK * o);
        let grad_chunks = scratch.grad_out.par_chunks_mut(CHUNK * o);
        let masks = &scratch.masks;
        // Each chunk's share of its member's loss sum (element-wise losses), in chunk order.
        let partials: Vec<f64> = hidden_chunks
            .zip(pred_chunks.zip(grad_chunks))
            .enumerate()
            .map(|(t, (hid, (pred, g)))| {
                let (m, c) = (t / chunks, t % chunks);
                if rows[m].is_empty() {
                    return 0.0;
                }
                let r = &rows[m][c * CHUNK..(c * CHUNK + CHUNK).min(b)];
                let masks = self.chunk_masks(masks, first + m, c, r.len());
                self.forward_chunk(&members[m], data, r, masks, hid, pred);
                if elementwise {
                    self.elementwise_loss(&pred[..r.len() * o], data, r, &mut g[..r.len() * o], count)
                } else {
                    0.0
                }
            })
            .collect();
        (0..e)
            .map(|m| {
                if rows[m].is_empty() {
                    return 0.0;
                }
                let g = &mut scratch.grad_out[m * stride..m * stride + b * o];
                if !elementwise {
                    let pred = &scratch.pred[m * stride..m * stride + b * o];
                    return self.cosine_loss(pred, data, &rows[m], g);
                }
                let mean = partials[m * chunks..(m + 1) * chunks].iter().sum::<f64>() / count;
                if self.loss != LossMetric::Rmse {
                    return mean;
                }
                let rmse = (mean + 1e-6).sqrt();
                let scale = (0.5 / rmse) as f32;
                g.iter_mut().for_each(|v| *v *= scale);
                rmse
            })
            .collect()
    }

    fn forward_chunk(
        &self,
        m: &PackedMember,
        data: &HostSplit,
        rows: &[usize],
        masks: Option<Vec<&[f32]>>,
        hid: &mut [f32],
        pred: &mut [f32],
    ) {
        match (&self.layers, m) {
            (Layers::Shallow(k), PackedMember::Shallow(p)) => k.forward(p, &data.x, rows, hid, pred),
            (Layers::Dense(k), PackedMember::Dense(p)) => k.forward(p, &data.x, rows, masks.as_deref(), hid, pred),
            _ => unreachable!("members are packed by this kernel"),
        }
    }

    /// The weighted sum of an element-wise loss over some of a batch's rows, and `g = ∂loss/∂pred` for them, where
    /// the batch holds `count` elements (following `member_loss`'s definitions; RMSE's gradient is MSE's here, and
    /// the caller scales it once the whole batch's MSE is known).
    fn elementwise_loss(&self, pred: &[f32], data: &HostSplit, rows: &[usize], g: &mut [f32], count: f64) -> f64 {
        let o = self.n_out;
        let w = &self.weights;
        let mut total = 0.0f64;
        for (r, &row) in rows.iter().enumerate() {
            let (p, y, g) = (&pred[r * o..(r + 1) * o], &data.y[row * o..(row + 1) * o], &mut g[r * o..(r + 1) * o]);
            for k in 0..o {
                let d = p[k] - y[k];
                let (value, slope) = match self.loss {
                    LossMetric::Mse | LossMetric::Rmse => (d * d, 2.0 * d),
                    LossMetric::Mae => (d.abs(), sign(d)),
                    LossMetric::SmoothL1 if d.abs() < 1.0 => (0.5 * d * d, d),
                    LossMetric::SmoothL1 => (d.abs() - 0.5, sign(d)),
                    LossMetric::Cosine => unreachable!("cosine is not element-wise"),
                };
                total += (w[k] * value) as f64;
                g[k] = (w[k] as f64 * slope as f64 / count) as f32;
            }
        }
        total
    }

    /// Cosine loss of one member's whole batch (its 1-norm couples every row) and `g = ∂loss/∂pred`.
    fn cosine_loss(&self, pred: &[f32], data: &HostSplit, rows: &[usize], g: &mut [f32]) -> f64 {
        let o = self.n_out;
        let b = rows.len();
        let w = &self.weights;
        let diff = |r: usize, k: usize| pred[r * o + k] - data.y[rows[r] * o + k];
        // The matrix 1-norm: the largest weighted column sum of |d|; autograd splits its gradient evenly
        // among tied columns.
        let columns: Vec<f32> =
            (0..o).map(|k| (0..b).map(|r| w[k] * diff(r, k).abs()).fold(0.0f32, |s, v| s + v)).collect();
        let norm1 = columns.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let ties = columns.iter().filter(|&&c| c == norm1).count().max(1) as f32;
        g.iter_mut().for_each(|v| *v = 0.0);
        for (k, _) in columns.iter().enumerate().filter(|(_, &c)| c == norm1) {
            for r in 0..b {
                g[r * o + k] += w[k] * sign(diff(r, k)) / ties;
            }
        }
        let mut total = norm1 as f64;
        for r in 0..b {
            let p = &pred[r * o..(r + 1) * o];
            let y = &data.y[rows[r] * o..(rows[r] + 1) * o];
            let pn = p.iter().map(|v| (v * v) as f64).sum::<f64>().sqrt().max(COSINE_EPS);
            let yn = y.iter().map(|v| (v * v) as f64).sum::<f64>().sqrt().max(COSINE_EPS);
            let cos = p.iter().zip(y).map(|(a, c)| (*a as f64 / pn) * (*c as f64 / yn)).sum::<f64>();
            total += 1.0 - cos;
            for k in 0..o {
                let dcos = y[k] as f64 / (pn * yn) - cos * p[k] as f64 / (pn * pn);
                g[r * o + k] -= dcos as f32;
            }
        }
        total
    }

    /// Each chunk's partial gradient (`scratch.partials`, one block of the kernel's `grad_len` per chunk) from the kept
    /// hidden activations and `scratch.grad_out`.
    fn backward(
        &self,
        members: &[PackedMember],
        first: usize,
        data: &HostSplit,
        rows: &[Vec<usize>],
        b: usize,
        scratch: &mut Scratch,
    ) {
        let o = self.n_out;
        let e = members.len();
        let chunks = b.div_ceil(CHUNK);
        let size = self.grad_len();
        scratch.partials.resize(e * chunks * size, 0.0);
        let (hidden, grad_out, masks) = (&scratch.hidden, &scratch.grad_out, &scratch.masks);
        scratch.partials.par_chunks_mut(size).enumerate().for_each(|(t, part)| {
            let (m, c) = (t / chunks, t % chunks);
            if rows[m].is_empty() {
                return;
            }
            let r = &rows[m][c * CHUNK..(c * CHUNK + CHUNK).min(b)];
            let slot = self.hidden_len();
            let hid = &hidden[t * slot..(t + 1) * slot];
            let g = &grad_out[t * CHUNK * o..(t + 1) * CHUNK * o];
            match (&self.layers, &members[m]) {
                (Layers::Shallow(k), PackedMember::Shallow(p)) => k.backward(p, &data.x, r, hid, g, part),
                (Layers::Dense(k), PackedMember::Dense(p)) => {
                    let masks = self.chunk_masks(masks, first + m, c, r.len());
                    k.backward(p, &data.x, r, masks.as_deref(), hid, g, part)
                }
                _ => unreachable!("members are packed by this kernel"),
            }
        });
    }

    /// Sums each member's chunk partials in chunk order into `grads` (weights then biases, as `Network::parameters`),
    /// for members `first..first + contributes.len()`.
    fn write_grads(&self, grads: &mut HostParams, first: usize, contributes: &[bool], b: usize, scratch: &Scratch) {
        let chunks = b.div_ceil(CHUNK);
        let size = self.grad_len();
        let e = contributes.len();
        let mut sums = vec![0.0f32; e * size];
        // Each member's sum in pieces, so that a lone member's goes apart on threads too; every element still sums
        // its chunks in chunk order.
        sums.par_chunks_mut(size).enumerate().for_each(|(m, sum)| {
            if !contributes[m] {
                return;
            }
            sum.par_chunks_mut(SUM_PIECE).enumerate().for_each(|(q, piece)| {
                let (at, len) = (q * SUM_PIECE, piece.len());
                for c in 0..chunks {
                    let t = (m * chunks + c) * size + at;
                    piece.iter_mut().zip(&scratch.partials[t..t + len]).for_each(|(s, p)| *s += p);
                }
            });
        });
        if let Layers::Dense(kernel) = &self.layers {
            let layers = self.sizes.len() - 1;
            let (weights, biases) = grads.values.split_at_mut(layers);
            for (m, sum) in sums.chunks(size).enumerate() {
                let m = first + m;
                for (l, (w, b)) in weights.iter_mut().zip(biases.iter_mut()).enumerate() {
                    let (n, o) = (self.sizes[l], self.sizes[l + 1]);
                    kernel.unpack_grad(sum, l, &mut w[m * n * o..(m + 1) * n * o], &mut b[m * o..(m + 1) * o]);
                }
            }
            return;
        }
        // The shallow kernel's layout: `dW1 [in, hidden]`, `db1 [hidden]`, `dW2ᵀ [out, hidden]`, `db2 [out]`.
        let (n, h, o) = (self.sizes[0], self.sizes[1], self.n_out);
        let [gw1, gw2, gb1, gb2] = &mut grads.values[..] else {
            panic!("a one-hidden-layer network has four parameters")
        };
        for (m, sum) in sums.chunks(size).enumerate() {
            let m = first + m;
            gw1[m * n * h..(m + 1) * n * h].copy_from_slice(&sum[..n * h]);
            gb1[m * h..(m + 1) * h].copy_from_slice(&sum[n * h..(n + 1) * h]);
            let dw2t = &sum[(n + 1) * h..(n + 1 + o) * h];
            for j in 0..h {
                for k in 0..o {
                    gw2[m * h * o + j * o + k] = dw2t[k * h + j];
                }
            }
            gb2[m * o..(m + 1) * o].copy_from_slice(&sum[(n + 1 + o) * h..]);
        }
    }
}

/// Members in groups of as many as the pool has threads (at least two, so a group's chunks still fill them): a
/// batch's working set is then one group's weights and activations, not the ensemble's.
fn member_groups(members: usize) -> impl Iterator<Item = std::ops::Range<usize>> {
    let size = rayon::current_num_threads().max(2);
    (0..members).step_by(size).map(move |g| g..(g + size).min(members))
}

/// Elements of a member's gradient one thread sums at a time.
const SUM_PIECE: usize = 1 << 14;

/// `torch.cosine_similarity`'s default eps, applied to each norm.
const COSINE_EPS: f64 = 1e-8;

fn sign(v: f32) -> f32 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::train::loss::member_loss;
    use crate::util::rng::Rng;

    const ACTIVATIONS: [Activation; 4] =
        [Activation::Relu, Activation::Tanh, Activation::Sigmoid, Activation::LeakyRelu];
    const LOSSES: [LossMetric; 5] =
        [LossMetric::Mse, LossMetric::Mae, LossMetric::Rmse, LossMetric::SmoothL1, LossMetric::Cosine];

    fn normal(len: usize, scale: f64, rng: &mut Rng) -> Vec<f32> {
        (0..len).map(|_| (scale * rng.normal()) as f32).collect()
    }

    /// A network with random weights and biases (so that the bias paths are exercised), as autograd leaves.
    fn network(sizes: &[usize], activation: Activation, dropout: f64, members: usize, rng: &mut Rng) -> Network {
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for w in sizes.windows(2) {
            let (i, o, e) = (w[0] as i64, w[1] as i64, members as i64);
            let t = |v: Vec<f32>, shape: [i64; 3]| Tensor::from_slice(&v).view(shape).set_requires_grad(true);
            weights.push(t(normal(members * w[0] * w[1], 0.5, rng), [e, i, o]));
            biases.push(t(normal(members * w[1], 0.3, rng), [e, 1, o]));
        }
        Network::from_tensors(sizes.to_vec(), activation, dropout, weights, biases)
    }

    fn max_rel_diff(a: &Tensor, b: &Tensor) -> f64 {
        let scale = b.abs().max().double_value(&[]).max(1e-6);
        (a - b).abs().max().double_value(&[]) / scale
    }

    /// Hidden width 37 leaves a partial tail block on every lane width; 150 rows make a full and a partial chunk
    /// and a short row group. The networks go from one hidden layer (the shallow kernel, and the dense one with
    /// dropout) to four, at widths that are no multiple of a lane count; dropout's masks are those libtorch's
    /// forward pass draws. Every SIMD path this machine has runs, the portable one included.
    #[test]
    fn gradients_and_losses_match_autograd_for_every_loss_and_activation_on_every_path() {
        for isa in moldy_kernels::testing::paths("cpu_kernel::gradients_and_losses_match_autograd") {
            gradients_and_losses_match_autograd(isa);
        }
    }

    fn gradients_and_losses_match_autograd(isa: SimdPath) {
        let (n, o, e, rows) = (5usize, 3usize, 2usize, 170usize);
        // The last network's gradient (about 19k values a member) is summed in more than one piece.
        let networks: [(&[usize], f64); 6] = [
            (&[n, 37, o], 0.0),
            (&[n, 37, o], 0.25),
            (&[n, 19, 23, o], 0.0),
            (&[n, 13, 11, 9, o], 0.3),
            (&[n, 9, 7, 11, 13, o], 0.0),
            (&[n, 150, 120, o], 0.0),
        ];
        let mut rng = Rng::new(42);
        let x = Tensor::from_slice(&normal(rows * n, 1.0, &mut rng)).view([rows as i64, n as i64]);
        let y = Tensor::from_slice(&normal(rows * o, 1.5, &mut rng)).view([rows as i64, o as i64]);
        let data = HostSplit::new(&x, &y);
        let mut order = Vec::new();
        for _ in 0..e {
            let mut p: Vec<i64> = (0..rows as i64).collect();
            rng.shuffle(&mut p);
            order.extend(p);
        }
        let (start, b) = (10, 150);
        let draw = DropoutDraw { seeds: &[3, 8], step: 5 };
        for (sizes, dropout) in networks {
            for activation in ACTIVATIONS {
                for loss in LOSSES {
                    for loss_weights in [None, Some(vec![1.0, 0.5, 2.0])] {
                        let what = format!(
                            "{isa} {sizes:?} dropout {dropout} {loss:?}/{activation:?}/weights {}",
                            loss_weights.is_some()
                        );
                        let spec = TrainSpec {
                            activation,
                            loss,
                            dropout,
                            loss_weights: loss_weights.clone(),
                            ..Default::default()
                        };
                        let net = network(sizes, activation, dropout, e, &mut rng);
                        let kernel = CpuKernel::new(isa, &net.sizes, &spec);
                        let params = HostParams::of(&net);
                        let mut grads = params.zeros_like();
                        let mut scratch = Scratch::default();
                        let batch = Batch { order: &order, start, len: b };
                        let active = [true, true];
                        let losses = kernel.train_batch(&params, &mut grads, &data, batch, &active, draw, &mut scratch);

                        let ix = Tensor::from_slice(&order).view([e as i64, rows as i64]);
                        let ix = ix.narrow(1, start as i64, b as i64).reshape([-1]);
                        let xb = x.index_select(0, &ix).view([e as i64, b as i64, n as i64]);
                        let yb = y.index_select(0, &ix).view([e as i64, b as i64, o as i64]);
                        let w = loss_weights
                            .as_ref()
                            .map(|w| Tensor::from_slice(&w.iter().map(|&v| v as f32).collect::<Vec<_>>()));
                        let reference = member_loss(loss, &net.forward(&xb, Some(draw)), &yb, w.as_ref());
                        reference.sum(Kind::Float).backward();
                        for (m, l) in losses.iter().enumerate() {
                            let r = reference.double_value(&[m as i64]);
                            assert!((l - r).abs() <= 1e-5 * r.abs().max(1.0), "{what}: member {m} loss {l} vs {r}");
                        }
                        for (i, p) in net.parameters().iter().enumerate() {
                            let d = max_rel_diff(&grads.tensor(i), &p.grad());
                            assert!(d < 1e-4, "{what}: parameter {i} gradient differs by {d:.2e} of its scale");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn inactive_and_diverged_members_get_zero_gradients_and_evaluate_matches_batched_losses() {
        for isa in moldy_kernels::testing::paths("cpu_kernel::inactive_and_diverged_members") {
            inactive_and_diverged_members(isa);
        }
    }

    fn inactive_and_diverged_members(isa: SimdPath) {
        let (n, h, o, rows) = (4usize, 20usize, 2usize, 90usize);
        let mut rng = Rng::new(7);
        let x = Tensor::from_slice(&normal(rows * n, 1.0, &mut rng)).view([rows as i64, n as i64]);
        let y = Tensor::from_slice(&normal(rows * o, 1.0, &mut rng)).view([rows as i64, o as i64]);
        let data = HostSplit::new(&x, &y);
        let spec = TrainSpec { loss: LossMetric::Mse, ..Default::default() };
        let net = network(&[n, h, o], Activation::Relu, 0.0, 3, &mut rng);
        // Member 2 blows up: its weights are infinite.
        let _ = net.weights[1].get(2).detach().fill_(f64::INFINITY);
        let kernel = CpuKernel::new(isa, &net.sizes, &spec);
        let params = HostParams::of(&net);
        let mut grads = params.zeros_like();
        grads.values.iter_mut().for_each(|v| v.fill(1.0));
        let order: Vec<i64> = (0..3).flat_map(|_| 0..rows as i64).collect();
        let mut scratch = Scratch::default();
        let batch = Batch { order: &order, start: 0, len: 64 };
        let draw = DropoutDraw { seeds: &[1, 2, 3], step: 0 };
        let losses = kernel.train_batch(&params, &mut grads, &data, batch, &[true, false, true], draw, &mut scratch);
        assert!(losses[0].is_finite() && !losses[2].is_finite(), "{losses:?}");
        for g in (0..4).map(|i| grads.tensor(i)) {
            assert!(g.get(0).abs().sum(Kind::Float).double_value(&[]) > 0.0);
            assert_eq!(g.get(1).abs().sum(Kind::Float).double_value(&[]), 0.0, "inactive member");
            assert_eq!(g.get(2).abs().sum(Kind::Float).double_value(&[]), 0.0, "diverged member");
        }
        // Validation: batch-weighted mean of per-batch losses, 90 rows in batches of 64 + 26.
        let got = kernel.evaluate(&params, &data, 64, &mut scratch);
        let batch_loss = |s: i64, b: i64| {
            let xb = x.narrow(0, s, b).unsqueeze(0).expand([3, -1, -1], false);
            let yb = y.narrow(0, s, b).unsqueeze(0).expand([3, -1, -1], false);
            member_loss(LossMetric::Mse, &net.forward(&xb, None), &yb, None).double_value(&[0])
        };
        let want = (batch_loss(0, 64) * 64.0 + batch_loss(64, 26) * 26.0) / 90.0;
        assert!((got[0] - want).abs() < 1e-5 * want, "{} vs {want}", got[0]);
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::model::train::optimizer::HostOptimizer;
    use crate::spec::{Init, OptimizerKind};
    use crate::util::rng::Rng;

    /// The best of five runs of `f` after one untimed run: on one thread, on its CPU clock where it can be read, so
    /// that the other core's load does not count; on more, on the wall clock, which counts every thread's work.
    fn best(f: impl FnMut()) -> f64 {
        moldy_kernels::peak::best_seconds(5, rayon::current_num_threads() == 1, f)
    }

    /// One epoch's parts at `sizes`, batch `b`, `members` seeds, `rows` training and `val` validation rows.
    fn epoch(sizes: &[usize], activation: Activation, b: usize, members: usize, rows: usize, val: usize) {
        let (n, o) = (sizes[0], sizes[sizes.len() - 1]);
        let mut rng = Rng::new(1);
        let mut host = |len: usize| (0..len).map(|_| rng.normal() as f32).collect::<Vec<_>>();
        let tensor = |v: Vec<f32>, w: usize| Tensor::from_slice(&v).view([-1, w as i64]);
        let data = HostSplit::new(&tensor(host(rows * n), n), &tensor(host(rows * o), o));
        let validation = HostSplit::new(&tensor(host(val * n), n), &tensor(host(val * o), o));
        let spec = TrainSpec { loss: LossMetric::Mse, activation, ..Default::default() };
        let seeds: Vec<u64> = (1..=members as u64).collect();
        let net = Network::new(sizes, activation, 0.0, Init::XavierUniform, &seeds, Device::Cpu);
        let path = SimdPath::best();
        let k = CpuKernel::new(path, &net.sizes, &spec);
        let mut params = HostParams::of(&net);
        let mut grads = params.zeros_like();
        let mut optimizer = HostOptimizer::new(OptimizerKind::Adam, 0.0, &params.values);
        let mut scratch = Scratch::default();
        let order: Vec<i64> = (0..members).flat_map(|_| 0..rows as i64).collect();
        let active = vec![true; members];
        let lr = vec![1e-4f32; members];
        let draw = DropoutDraw { seeds: &seeds, step: 0 };
        let batches = rows / b;
        let rows_of = |s: usize| -> Vec<Vec<usize>> { (0..members).map(|_| (s * b..(s + 1) * b).collect()).collect() };
        let mut reuse = Vec::new();
        let pack =
            best(|| (0..batches).for_each(|_| drop(std::hint::black_box(k.members(&params, 0..members, &mut reuse)))));
        let packed = k.members(&params, 0..members, &mut reuse);
        let fwd = best(|| {
            (0..batches).for_each(|s| drop(k.forward_and_loss(&packed, 0, &data, &rows_of(s), b, &mut scratch)))
        });
        let bwd = best(|| (0..batches).for_each(|s| k.backward(&packed, 0, &data, &rows_of(s), b, &mut scratch)));
        let sums = best(|| (0..batches).for_each(|_| k.write_grads(&mut grads, 0, &active, b, &scratch)));
        let step = best(|| (0..batches).for_each(|_| optimizer.step(&mut params.values, &grads.values, &lr)));
        let eval = best(|| drop(k.evaluate(&params, &validation, b, &mut scratch)));
        let all = best(|| {
            for s in 0..batches {
                let batch = Batch { order: &order, start: s * b, len: b };
                k.train_batch(&params, &mut grads, &data, batch, &active, draw, &mut scratch);
                optimizer.step(&mut params.values, &grads.values, &lr);
            }
            drop(k.evaluate(&params, &validation, b, &mut scratch));
        });
        let macs: usize = sizes.windows(2).map(|w| w[0] * w[1]).sum();
        // As `moldy bench`: 2 FLOP per multiply-add, three passes' worth per training row, one per validation row.
        let flop = (2 * macs * members * (3 * batches * b + val)) as f64;
        let peak = moldy_kernels::peak::fma_peak(path, 1, 1 << 22, 3);
        let gflops = flop / all / 1e9;
        eprintln!(
            "{sizes:?} {activation:?} batch {b}, {members} members, {rows}+{val} rows, {path}, threads {}: epoch \
             {all:.3} s = {gflops:.1} GFLOP/s = {:.0} % of {peak:.1}; pack {pack:.3}, forward+loss {fwd:.3}, \
             backward {bwd:.3}, write_grads {sums:.3}, optimizer {step:.3}, validation {eval:.3} s",
            rayon::current_num_threads(),
            100.0 * gflops / peak,
        );
    }

    /// `cargo test -p moldy --release --lib epoch_parts -- --ignored --nocapture`: where an epoch's time goes on one
    /// thread (each study job gets one core), at the default study's deep shape and the bench's, and at the bench's
    /// on two threads, as `moldy bench deep` runs it (not a pass/fail test).
    #[test]
    #[ignore]
    fn epoch_parts() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a thread pool");
        pool.install(|| {
            epoch(&[6, 128, 128, 2], Activation::Tanh, 256, 20, 24_000, 6_000);
            epoch(&[6, 128, 128, 2], Activation::Relu, 256, 20, 24_000, 6_000);
            epoch(&[12, 256, 256, 8], Activation::Relu, 512, 1, 120_000, 30_000);
        });
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("a thread pool");
        pool.install(|| epoch(&[12, 256, 256, 8], Activation::Relu, 512, 1, 120_000, 30_000));
    }
}
