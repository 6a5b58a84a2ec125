//! `ShallowKernel`: forward and backward of one-hidden-layer networks written out by hand for the CPU, so that a
//! row's hidden activations stay in L1 instead of streaming the batch's `[B, hidden]` tensors through memory once
//! per libtorch op. It computes the same gradients as autograd over `Network::forward` and `member_loss` (tested
//! against them); the optimizers, schedules and bookkeeping stay shared with the libtorch path.
//!
//! Rows are processed in fixed chunks whose partial gradients are summed in chunk order, so results do not depend
//! on how many threads run the chunks.

use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use super::network::Network;
use crate::spec::{Activation, LossMetric, TrainSpec};

/// Rows per chunk: one parallel task, and the unit of the fixed summation order.
const CHUNK: usize = 128;

/// Hidden width rounded up to whole registers: a chunk's activations are kept as `[h / 16][CHUNK][16]`, so that
/// the rows of one block of hidden units are contiguous.
fn padded(h: usize) -> usize {
    h.div_ceil(16) * 16
}

/// The widest input and output the kernel's register tiles hold.
const MAX_IN: usize = 16;
const MAX_OUT: usize = 8;

/// Whether a training of `inputs → outputs` can use the kernel (`MOLDY_TRAIN_KERNEL=libtorch` turns it off).
pub fn usable(spec: &TrainSpec, device: Device, inputs: usize, outputs: usize) -> bool {
    device == Device::Cpu
        && spec.extra_hidden_layers == 0
        && inputs <= MAX_IN
        && outputs <= MAX_OUT
        && spec.dropout == 0.0
        && std::env::var("MOLDY_TRAIN_KERNEL").map_or(true, |v| v != "libtorch")
        && cpu_has_avx512()
}

#[cfg(target_arch = "x86_64")]
fn cpu_has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

#[cfg(not(target_arch = "x86_64"))]
fn cpu_has_avx512() -> bool {
    false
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

/// The kernel for one network shape, loss and activation.
pub struct ShallowKernel {
    n_in: usize,
    hidden: usize,
    n_out: usize,
    activation: Activation,
    loss: LossMetric,
    weights: Vec<f32>,
}

/// One member's parameters, read from the network's tensors; `w2t` is the second layer transposed (`[out, hidden]`)
/// so that each output is a dot product over contiguous memory.
struct Member<'a> {
    w1: &'a [f32],
    b1: &'a [f32],
    w2t: Vec<f32>,
    b2: &'a [f32],
}

/// Per-chunk buffers of one batch; reused across batches.
#[derive(Default)]
pub struct Scratch {
    hidden: Vec<f32>,
    pred: Vec<f32>,
    grad_out: Vec<f32>,
    partials: Vec<f32>,
}

impl ShallowKernel {
    pub fn new(sizes: &[usize], spec: &TrainSpec) -> Self {
        assert_eq!(sizes.len(), 3, "the shallow kernel trains one hidden layer");
        let n_out = sizes[2];
        let weights = spec.loss_weights.as_ref().map_or(vec![1.0; n_out], |w| w.iter().map(|&v| v as f32).collect());
        Self { n_in: sizes[0], hidden: sizes[1], n_out, activation: spec.activation, loss: spec.loss, weights }
    }

    fn param_count(&self) -> usize {
        (self.n_in + 1 + self.n_out) * self.hidden + self.n_out
    }

    fn members<'a>(&self, net: &'a Network) -> Vec<Member<'a>> {
        let (h, o) = (self.hidden, self.n_out);
        let w1 = host(&net.weights[0]);
        let b1 = host(&net.biases[0]);
        let w2 = host(&net.weights[1]);
        let b2 = host(&net.biases[1]);
        (0..net.members())
            .map(|m| {
                let w2m = &w2[m * h * o..(m + 1) * h * o];
                let mut w2t = vec![0.0; o * h];
                for j in 0..h {
                    for k in 0..o {
                        w2t[k * h + j] = w2m[j * o + k];
                    }
                }
                Member {
                    w1: &w1[m * self.n_in * h..(m + 1) * self.n_in * h],
                    b1: &b1[m * h..(m + 1) * h],
                    w2t,
                    b2: &b2[m * o..(m + 1) * o],
                }
            })
            .collect()
    }

    /// One training batch for every active member: rows `start..start + b` of each member's `order` (`[E, rows]`).
    /// Writes each member's gradient into `grads` (shaped like the network's weights then biases) and returns its
    /// batch loss; a member whose loss is not finite gets a zero gradient, as on the libtorch path.
    #[allow(clippy::too_many_arguments)]
    pub fn train_batch(
        &self,
        net: &Network,
        grads: &mut [Tensor],
        data: &HostSplit,
        order: &[i64],
        start: usize,
        b: usize,
        active: &[bool],
        scratch: &mut Scratch,
    ) -> Vec<f64> {
        let e = net.members();
        let members = self.members(net);
        let rows_of = |m: usize| -> Vec<usize> {
            order[m * data.rows + start..m * data.rows + start + b].iter().map(|&i| i as usize).collect()
        };
        let rows: Vec<Vec<usize>> = (0..e).map(|m| if active[m] { rows_of(m) } else { Vec::new() }).collect();
        let losses = self.forward_and_loss(&members, data, &rows, b, scratch);
        self.backward(&members, data, &rows, b, scratch);
        let contributes: Vec<bool> = losses.iter().zip(active).map(|(l, &a)| a && l.is_finite()).collect();
        self.write_grads(grads, &contributes, b, scratch);
        losses
    }

    /// The batch-size-weighted mean of per-batch losses over `data` in order, per member (as the libtorch path
    /// computes validation loss).
    pub fn evaluate(&self, net: &Network, data: &HostSplit, batch: usize, scratch: &mut Scratch) -> Vec<f64> {
        let e = net.members();
        let members = self.members(net);
        let mut sum = vec![0.0; e];
        let mut start = 0;
        while start < data.rows {
            let b = batch.min(data.rows - start);
            let rows: Vec<Vec<usize>> = (0..e).map(|_| (start..start + b).collect()).collect();
            let losses = self.forward_and_loss(&members, data, &rows, b, scratch);
            for (s, l) in sum.iter_mut().zip(losses) {
                *s += l * b as f64;
            }
            start += b;
        }
        sum.into_iter().map(|s| s / data.rows as f64).collect()
    }

    /// Forward pass of every member with rows (hidden activations kept in `scratch` for the backward pass), then
    /// each member's loss and its gradient with respect to the predictions (`scratch.grad_out`).
    fn forward_and_loss(
        &self,
        members: &[Member],
        data: &HostSplit,
        rows: &[Vec<usize>],
        b: usize,
        scratch: &mut Scratch,
    ) -> Vec<f64> {
        let (h, o) = (self.hidden, self.n_out);
        let e = members.len();
        let chunks = b.div_ceil(CHUNK);
        // Per-chunk blocks, padded to whole chunks: member m's rows start at block m · chunks, in order.
        let stride = chunks * CHUNK * o;
        let slot = CHUNK * padded(h);
        scratch.hidden.resize(e * chunks * slot, 0.0);
        scratch.pred.resize(e * stride, 0.0);
        scratch.grad_out.resize(e * stride, 0.0);
        let hidden_chunks = scratch.hidden.par_chunks_mut(slot);
        let pred_chunks = scratch.pred.par_chunks_mut(CHUNK * o);
        hidden_chunks.zip(pred_chunks).enumerate().for_each(|(t, (hid, pred))| {
            let (m, c) = (t / chunks, t % chunks);
            if rows[m].is_empty() {
                return;
            }
            let r = &rows[m][c * CHUNK..(c * CHUNK + CHUNK).min(b)];
            self.forward_chunk(&members[m], data, r, hid, pred);
        });
        (0..e)
            .map(|m| {
                if rows[m].is_empty() {
                    return 0.0;
                }
                let pred = &scratch.pred[m * stride..m * stride + b * o];
                let g = &mut scratch.grad_out[m * stride..m * stride + b * o];
                self.loss_and_grad(pred, data, &rows[m], g)
            })
            .collect()
    }

    fn forward_chunk(&self, m: &Member, data: &HostSplit, rows: &[usize], hid: &mut [f32], pred: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `usable` admits only CPUs with AVX-512.
        unsafe {
            simd::forward(self, m, data, rows, hid, pred)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("`usable` admits no CPU without AVX-512")
    }

    /// Loss of one member's batch and `g = ∂loss/∂pred`, following `member_loss`'s definitions.
    fn loss_and_grad(&self, pred: &[f32], data: &HostSplit, rows: &[usize], g: &mut [f32]) -> f64 {
        let o = self.n_out;
        let b = rows.len();
        let w = &self.weights;
        let count = (b * o) as f64;
        let diff = |r: usize, k: usize| pred[r * o + k] - data.y[rows[r] * o + k];
        let mut total = 0.0f64;
        match self.loss {
            LossMetric::Mse | LossMetric::Rmse => {
                for r in 0..b {
                    for k in 0..o {
                        let d = diff(r, k);
                        total += (w[k] * d * d) as f64;
                        g[r * o + k] = (2.0 * w[k] as f64 * d as f64 / count) as f32;
                    }
                }
                let mse = total / count;
                if self.loss == LossMetric::Rmse {
                    let rmse = (mse + 1e-6).sqrt();
                    let scale = (0.5 / rmse) as f32;
                    g.iter_mut().for_each(|v| *v *= scale);
                    return rmse;
                }
                mse
            }
            LossMetric::Mae => {
                for r in 0..b {
                    for k in 0..o {
                        let d = diff(r, k);
                        total += (w[k] * d.abs()) as f64;
                        g[r * o + k] = (w[k] as f64 * sign(d) as f64 / count) as f32;
                    }
                }
                total / count
            }
            LossMetric::SmoothL1 => {
                for r in 0..b {
                    for k in 0..o {
                        let d = diff(r, k);
                        let (value, slope) = if d.abs() < 1.0 { (0.5 * d * d, d) } else { (d.abs() - 0.5, sign(d)) };
                        total += (w[k] * value) as f64;
                        g[r * o + k] = (w[k] as f64 * slope as f64 / count) as f32;
                    }
                }
                total / count
            }
            LossMetric::Cosine => {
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
                total += norm1 as f64;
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
        }
    }

    /// Each chunk's partial gradient (`scratch.partials`, one block of `param_count` per chunk) from the kept
    /// hidden activations and `scratch.grad_out`.
    fn backward(&self, members: &[Member], data: &HostSplit, rows: &[Vec<usize>], b: usize, scratch: &mut Scratch) {
        let (h, o) = (self.hidden, self.n_out);
        let e = members.len();
        let chunks = b.div_ceil(CHUNK);
        let size = self.param_count();
        scratch.partials.resize(e * chunks * size, 0.0);
        let (hidden, grad_out) = (&scratch.hidden, &scratch.grad_out);
        scratch.partials.par_chunks_mut(size).enumerate().for_each(|(t, part)| {
            let (m, c) = (t / chunks, t % chunks);
            if rows[m].is_empty() {
                return;
            }
            let r = &rows[m][c * CHUNK..(c * CHUNK + CHUNK).min(b)];
            let slot = CHUNK * padded(h);
            let hid = &hidden[t * slot..(t + 1) * slot];
            let g = &grad_out[t * CHUNK * o..(t + 1) * CHUNK * o];
            self.backward_chunk(&members[m], data, r, hid, g, part);
        });
    }

    // Partial gradient layout: `dW1 [in, hidden]`, `db1 [hidden]`, `dW2ᵀ [out, hidden]`, `db2 [out]`.
    fn backward_chunk(&self, m: &Member, data: &HostSplit, rows: &[usize], hid: &[f32], g: &[f32], part: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `usable` admits only CPUs with AVX-512.
        unsafe {
            simd::backward(self, m, data, rows, hid, g, part)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("`usable` admits no CPU without AVX-512")
    }

    /// Sums each member's chunk partials in chunk order into `grads` (weights then biases, as `Network::parameters`).
    fn write_grads(&self, grads: &mut [Tensor], contributes: &[bool], b: usize, scratch: &Scratch) {
        let (n, h, o) = (self.n_in, self.hidden, self.n_out);
        let chunks = b.div_ceil(CHUNK);
        let size = self.param_count();
        let e = contributes.len();
        let mut sums = vec![0.0f32; e * size];
        sums.par_chunks_mut(size).enumerate().for_each(|(m, sum)| {
            if !contributes[m] {
                return;
            }
            for c in 0..chunks {
                let t = m * chunks + c;
                sum.iter_mut().zip(&scratch.partials[t * size..(t + 1) * size]).for_each(|(s, p)| *s += p);
            }
        });
        let [gw1, gw2, gb1, gb2] = grads else { panic!("a one-hidden-layer network has four parameters") };
        let (gw1, gw2, gb1, gb2) = (host_mut(gw1), host_mut(gw2), host_mut(gb1), host_mut(gb2));
        for (m, sum) in sums.chunks(size).enumerate() {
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

/// The floats of a contiguous CPU float tensor.
pub(super) fn host(t: &Tensor) -> &[f32] {
    assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(), "a contiguous CPU float tensor");
    // SAFETY: the tensor owns `numel` contiguous floats and is not written while the slice lives (training is
    // single-threaded over its parameters between optimizer steps).
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, t.numel()) }
}

pub(super) fn host_mut(t: &mut Tensor) -> &mut [f32] {
    assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous(), "a contiguous CPU float tensor");
    // SAFETY: as `host`; the `&mut Tensor` makes this the only view.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, t.numel()) }
}

/// The AVX-512 bodies: 16 hidden units per register (the last block masked), hidden units outer and rows inner, so a
/// block of each weight and weight gradient lives in registers while every row of a chunk passes through it.
#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::{HostSplit, Member, ShallowKernel, CHUNK, MAX_IN, MAX_OUT};
    use crate::spec::Activation;

    /// Floats per register.
    const L: usize = 16;
    /// Rows whose output sums (`TILE × outputs` registers' worth) stay in L1 during the forward pass.
    const TILE: usize = 32;

    /// Lanes of the block at `j` that lie inside `h`.
    fn lanes(j: usize, h: usize) -> __mmask16 {
        if j + L <= h {
            0xFFFF
        } else {
            ((1u32 << (h - j)) - 1) as __mmask16
        }
    }

    /// The input rows of a chunk, `[rows, n]`, contiguous.
    fn gather(x: &[f32], rows: &[usize], n: usize) -> Vec<f32> {
        rows.iter().flat_map(|&row| x[row * n..(row + 1) * n].iter().copied()).collect()
    }

    #[target_feature(enable = "avx512f")]
    fn activate(a: Activation, v: __m512) -> __m512 {
        let zero = _mm512_setzero_ps();
        match a {
            Activation::Relu => _mm512_max_ps(v, zero),
            Activation::LeakyRelu => {
                let positive = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, zero);
                _mm512_mask_blend_ps(positive, _mm512_mul_ps(v, _mm512_set1_ps(0.01)), v)
            }
            Activation::Tanh | Activation::Sigmoid => {
                let mut lanes = [0.0f32; L];
                // SAFETY: `lanes` holds L floats.
                unsafe { _mm512_storeu_ps(lanes.as_mut_ptr(), v) };
                for x in lanes.iter_mut() {
                    *x = if a == Activation::Tanh { x.tanh() } else { 1.0 / (1.0 + (-*x).exp()) };
                }
                // SAFETY: as above.
                unsafe { _mm512_loadu_ps(lanes.as_ptr()) }
            }
        }
    }

    /// `dh ·` the activation's derivative at output `y` (libtorch's backward formulas, in terms of the output).
    #[target_feature(enable = "avx512f")]
    fn derivative(a: Activation, dh: __m512, y: __m512) -> __m512 {
        let zero = _mm512_setzero_ps();
        let one = _mm512_set1_ps(1.0);
        match a {
            Activation::Relu => _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(y, zero), dh),
            Activation::LeakyRelu => {
                let positive = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(y, zero);
                _mm512_mask_blend_ps(positive, _mm512_mul_ps(dh, _mm512_set1_ps(0.01)), dh)
            }
            Activation::Tanh => _mm512_mul_ps(dh, _mm512_sub_ps(one, _mm512_mul_ps(y, y))),
            Activation::Sigmoid => _mm512_mul_ps(dh, _mm512_mul_ps(y, _mm512_sub_ps(one, y))),
        }
    }

    /// Forward pass of a chunk's rows: hidden activations into `hid` (`[h / 16][CHUNK][16]`), predictions into
    /// `pred`. Hidden units outer, rows inner: a block of both layers' weights stays in registers for every row.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn forward(
        k: &ShallowKernel,
        m: &Member,
        data: &HostSplit,
        rows: &[usize],
        hid: &mut [f32],
        pred: &mut [f32],
    ) {
        let (n, h, o) = (k.n_in, k.hidden, k.n_out);
        let blocks = h.div_ceil(L);
        assert!(n <= MAX_IN && o <= MAX_OUT && rows.len() <= CHUNK);
        assert!(hid.len() >= blocks * CHUNK * L && pred.len() >= rows.len() * o);
        let xs = gather(&data.x, rows, n);
        let mut sums = vec![_mm512_setzero_ps(); rows.len() * o];
        // Rows in tiles whose output sums stay in L1.
        for tile in (0..rows.len()).step_by(TILE) {
            let tile = tile..(tile + TILE).min(rows.len());
            for block in 0..blocks {
                let j = block * L;
                let mask = lanes(j, h);
                // SAFETY: masked lanes stay inside each row of `h` weights; `hid` holds `blocks` blocks of CHUNK
                // rows.
                unsafe {
                    let b1 = _mm512_maskz_loadu_ps(mask, m.b1.as_ptr().add(j));
                    let mut w1 = [_mm512_setzero_ps(); MAX_IN];
                    for (i, w) in w1.iter_mut().enumerate().take(n) {
                        *w = _mm512_maskz_loadu_ps(mask, m.w1.as_ptr().add(i * h + j));
                    }
                    let mut w2 = [_mm512_setzero_ps(); MAX_OUT];
                    for (out, w) in w2.iter_mut().enumerate().take(o) {
                        *w = _mm512_maskz_loadu_ps(mask, m.w2t.as_ptr().add(out * h + j));
                    }
                    for r in tile.clone() {
                        let mut a = b1;
                        for (i, w) in w1.iter().enumerate().take(n) {
                            a = _mm512_fmadd_ps(_mm512_set1_ps(xs[r * n + i]), *w, a);
                        }
                        let a = activate(k.activation, a);
                        _mm512_storeu_ps(hid.as_mut_ptr().add((block * CHUNK + r) * L), a);
                        for (out, w) in w2.iter().enumerate().take(o) {
                            let s = &mut sums[r * o + out];
                            *s = _mm512_fmadd_ps(a, *w, *s);
                        }
                    }
                }
            }
        }
        for (r, p) in pred.chunks_mut(o).take(rows.len()).enumerate() {
            for (out, v) in p.iter_mut().enumerate() {
                *v = m.b2[out] + _mm512_reduce_add_ps(sums[r * o + out]);
            }
        }
    }

    /// A chunk's partial gradient into `part`: `dW1 [in, h]`, `db1 [h]`, `dW2ᵀ [out, h]`, `db2 [out]`, from its
    /// kept activations `hid` and the loss gradient `g` (`[rows, out]`). Hidden units outer, rows inner: a block of
    /// every weight gradient is accumulated in registers over all the chunk's rows and written once.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn backward(
        k: &ShallowKernel,
        m: &Member,
        data: &HostSplit,
        rows: &[usize],
        hid: &[f32],
        g: &[f32],
        part: &mut [f32],
    ) {
        let (n, h, o) = (k.n_in, k.hidden, k.n_out);
        assert!(n <= MAX_IN && o <= MAX_OUT && rows.len() <= CHUNK);
        assert!(part.len() == (n + 1 + o) * h + o && hid.len() >= h.div_ceil(L) * CHUNK * L);
        assert!(g.len() >= rows.len() * o);
        let xs = gather(&data.x, rows, n);
        let (dw1, rest) = part.split_at_mut(n * h);
        let (db1, rest) = rest.split_at_mut(h);
        let (dw2t, db2) = rest.split_at_mut(o * h);
        for (out, d) in db2.iter_mut().enumerate() {
            *d = (0..rows.len()).fold(0.0f32, |s, r| s + g[r * o + out]);
        }
        for block in 0..h.div_ceil(L) {
            let j = block * L;
            let mask = lanes(j, h);
            // SAFETY: masked lanes stay inside each row of `h` floats; `i < n` and `out < o` rows exist.
            unsafe {
                let mut w2 = [_mm512_setzero_ps(); MAX_OUT];
                for (out, w) in w2.iter_mut().enumerate().take(o) {
                    *w = _mm512_maskz_loadu_ps(mask, m.w2t.as_ptr().add(out * h + j));
                }
                let mut acc1 = [_mm512_setzero_ps(); MAX_IN];
                let mut acc2 = [_mm512_setzero_ps(); MAX_OUT];
                let mut bias = _mm512_setzero_ps();
                for r in 0..rows.len() {
                    let y = _mm512_loadu_ps(hid.as_ptr().add((block * CHUNK + r) * L));
                    let mut dh = _mm512_setzero_ps();
                    for out in 0..MAX_OUT {
                        if out < o {
                            let gk = _mm512_set1_ps(g[r * o + out]);
                            dh = _mm512_fmadd_ps(gk, w2[out], dh);
                            acc2[out] = _mm512_fmadd_ps(gk, y, acc2[out]);
                        }
                    }
                    let dh = derivative(k.activation, dh, y);
                    bias = _mm512_add_ps(bias, dh);
                    for (i, a) in acc1.iter_mut().enumerate() {
                        if i < n {
                            *a = _mm512_fmadd_ps(_mm512_set1_ps(xs[r * n + i]), dh, *a);
                        }
                    }
                }
                for (i, a) in acc1.iter().enumerate().take(n) {
                    _mm512_mask_storeu_ps(dw1.as_mut_ptr().add(i * h + j), mask, *a);
                }
                for (out, a) in acc2.iter().enumerate().take(o) {
                    _mm512_mask_storeu_ps(dw2t.as_mut_ptr().add(out * h + j), mask, *a);
                }
                _mm512_mask_storeu_ps(db1.as_mut_ptr().add(j), mask, bias);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::loss::member_loss;
    use crate::rng::Rng;

    const ACTIVATIONS: [Activation; 4] =
        [Activation::Relu, Activation::Tanh, Activation::Sigmoid, Activation::LeakyRelu];
    const LOSSES: [LossMetric; 5] =
        [LossMetric::Mse, LossMetric::Mae, LossMetric::Rmse, LossMetric::SmoothL1, LossMetric::Cosine];

    fn normal(len: usize, scale: f64, rng: &mut Rng) -> Vec<f32> {
        (0..len).map(|_| (scale * rng.normal()) as f32).collect()
    }

    /// A network with random weights and biases (so that the bias paths are exercised), as autograd leaves.
    fn network(sizes: &[usize], activation: Activation, members: usize, rng: &mut Rng) -> Network {
        let (mut weights, mut biases) = (Vec::new(), Vec::new());
        for w in sizes.windows(2) {
            let (i, o, e) = (w[0] as i64, w[1] as i64, members as i64);
            let t = |v: Vec<f32>, shape: [i64; 3]| Tensor::from_slice(&v).view(shape).set_requires_grad(true);
            weights.push(t(normal(members * w[0] * w[1], 0.5, rng), [e, i, o]));
            biases.push(t(normal(members * w[1], 0.3, rng), [e, 1, o]));
        }
        Network::from_tensors(sizes.to_vec(), activation, 0.0, weights, biases)
    }

    fn max_rel_diff(a: &Tensor, b: &Tensor) -> f64 {
        let scale = b.abs().max().double_value(&[]).max(1e-6);
        (a - b).abs().max().double_value(&[]) / scale
    }

    /// Hidden width 37 leaves a masked tail block; 150 rows make a full and a partial chunk and a short row group.
    #[test]
    fn gradients_and_losses_match_autograd_for_every_loss_and_activation() {
        if !usable(&TrainSpec::default(), Device::Cpu, 5, 3) {
            eprintln!("skipped: this CPU lacks AVX-512, so training always takes the libtorch path");
            return;
        }
        let (n, h, o, e, rows) = (5usize, 37usize, 3usize, 2usize, 170usize);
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
        for activation in ACTIVATIONS {
            for loss in LOSSES {
                for loss_weights in [None, Some(vec![1.0, 0.5, 2.0])] {
                    let what = format!("{loss:?}/{activation:?}/weights {}", loss_weights.is_some());
                    let spec = TrainSpec { activation, loss, loss_weights: loss_weights.clone(), ..Default::default() };
                    let net = network(&[n, h, o], activation, e, &mut rng);
                    let kernel = ShallowKernel::new(&net.sizes, &spec);
                    let mut grads: Vec<Tensor> = net.parameters().iter().map(|p| p.detach().zeros_like()).collect();
                    let mut scratch = Scratch::default();
                    let losses =
                        kernel.train_batch(&net, &mut grads, &data, &order, start, b, &[true, true], &mut scratch);

                    let ix = Tensor::from_slice(&order).view([e as i64, rows as i64]).narrow(1, start as i64, b as i64);
                    let ix = ix.reshape([-1]);
                    let xb = x.index_select(0, &ix).view([e as i64, b as i64, n as i64]);
                    let yb = y.index_select(0, &ix).view([e as i64, b as i64, o as i64]);
                    let w = loss_weights
                        .as_ref()
                        .map(|w| Tensor::from_slice(&w.iter().map(|&v| v as f32).collect::<Vec<_>>()));
                    let reference = member_loss(loss, &net.forward(&xb, true), &yb, w.as_ref());
                    reference.sum(Kind::Float).backward();
                    for (m, l) in losses.iter().enumerate() {
                        let r = reference.double_value(&[m as i64]);
                        assert!((l - r).abs() <= 1e-5 * r.abs().max(1.0), "{what}: member {m} loss {l} vs {r}");
                    }
                    for (i, (p, g)) in net.parameters().iter().zip(&grads).enumerate() {
                        let d = max_rel_diff(g, &p.grad());
                        assert!(d < 1e-4, "{what}: parameter {i} gradient differs by {d:.2e} of its scale");
                    }
                }
            }
        }
    }

    #[test]
    fn inactive_and_diverged_members_get_zero_gradients_and_evaluate_matches_batched_losses() {
        if !usable(&TrainSpec::default(), Device::Cpu, 5, 3) {
            eprintln!("skipped: this CPU lacks AVX-512");
            return;
        }
        let (n, h, o, rows) = (4usize, 20usize, 2usize, 90usize);
        let mut rng = Rng::new(7);
        let x = Tensor::from_slice(&normal(rows * n, 1.0, &mut rng)).view([rows as i64, n as i64]);
        let y = Tensor::from_slice(&normal(rows * o, 1.0, &mut rng)).view([rows as i64, o as i64]);
        let data = HostSplit::new(&x, &y);
        let spec = TrainSpec { loss: LossMetric::Mse, ..Default::default() };
        let net = network(&[n, h, o], Activation::Relu, 3, &mut rng);
        // Member 2 blows up: its weights are infinite.
        let _ = net.weights[1].get(2).detach().fill_(f64::INFINITY);
        let kernel = ShallowKernel::new(&net.sizes, &spec);
        let mut grads: Vec<Tensor> = net.parameters().iter().map(|p| p.detach().ones_like()).collect();
        let order: Vec<i64> = (0..3).flat_map(|_| 0..rows as i64).collect();
        let mut scratch = Scratch::default();
        let losses = kernel.train_batch(&net, &mut grads, &data, &order, 0, 64, &[true, false, true], &mut scratch);
        assert!(losses[0].is_finite() && !losses[2].is_finite(), "{losses:?}");
        for g in &grads {
            assert!(g.get(0).abs().sum(Kind::Float).double_value(&[]) > 0.0);
            assert_eq!(g.get(1).abs().sum(Kind::Float).double_value(&[]), 0.0, "inactive member");
            assert_eq!(g.get(2).abs().sum(Kind::Float).double_value(&[]), 0.0, "diverged member");
        }
        // Validation: batch-weighted mean of per-batch losses, 90 rows in batches of 64 + 26.
        let got = kernel.evaluate(&net, &data, 64, &mut scratch);
        let batch_loss = |s: i64, b: i64| {
            let xb = x.narrow(0, s, b).unsqueeze(0).expand([3, -1, -1], false);
            let yb = y.narrow(0, s, b).unsqueeze(0).expand([3, -1, -1], false);
            member_loss(LossMetric::Mse, &net.forward(&xb, false), &yb, None).double_value(&[0])
        };
        let want = (batch_loss(0, 64) * 64.0 + batch_loss(64, 26) * 26.0) / 90.0;
        assert!((got[0] - want).abs() < 1e-5 * want, "{} vs {want}", got[0]);
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::rng::Rng;

    /// `cargo test --release timing -- --ignored --nocapture`: where an epoch's time goes (not a pass/fail test).
    #[test]
    #[ignore]
    fn epoch_parts() {
        let (n, h, o, rows, b) = (12usize, 1024usize, 8usize, 120_000usize, 512usize);
        let mut rng = Rng::new(1);
        let x = Tensor::from_slice(&(0..rows * n).map(|_| rng.normal() as f32).collect::<Vec<_>>())
            .view([rows as i64, n as i64]);
        let y = Tensor::from_slice(&(0..rows * o).map(|_| rng.normal() as f32).collect::<Vec<_>>())
            .view([rows as i64, o as i64]);
        let data = HostSplit::new(&x, &y);
        let spec = TrainSpec { loss: LossMetric::SmoothL1, ..Default::default() };
        let net = Network::new(&[n, h, o], Activation::Relu, 0.0, crate::spec::Init::XavierUniform, &[1], Device::Cpu);
        let k = ShallowKernel::new(&net.sizes, &spec);
        let mut grads: Vec<Tensor> = net.parameters().iter().map(|p| p.detach().zeros_like()).collect();
        let mut scratch = Scratch::default();
        let order: Vec<i64> = (0..rows as i64).collect();
        let members = k.members(&net);
        let rows_all: Vec<Vec<usize>> = vec![(0..b).collect()];
        let t = std::time::Instant::now();
        for _ in 0..rows / b {
            k.forward_and_loss(&members, &data, &rows_all, b, &mut scratch);
        }
        let fwd = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        for _ in 0..rows / b {
            k.backward(&members, &data, &rows_all, b, &mut scratch);
        }
        let bwd = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        for _ in 0..rows / b {
            k.write_grads(&mut grads, &[true], b, &scratch);
        }
        eprintln!("write_grads {:.3} s", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        for _ in 0..rows / b {
            std::hint::black_box(k.members(&net));
        }
        eprintln!("members {:.3} s", t.elapsed().as_secs_f64());
        let t = std::time::Instant::now();
        for s in 0..rows / b {
            k.train_batch(&net, &mut grads, &data, &order, s * b, b, &[true], &mut scratch);
        }
        let all = t.elapsed().as_secs_f64();
        let flop = |per_row: usize| (per_row * (n * h + h * o) * rows) as f64;
        eprintln!(
            "threads {}: forward+loss {fwd:.3} s ({:.1} GFLOP/s), backward {bwd:.3} s ({:.1} GFLOP/s), train_batch {all:.3} s",
            rayon::current_num_threads(),
            flop(2) / fwd / 1e9,
            flop(4) / bwd / 1e9
        );
    }
}
