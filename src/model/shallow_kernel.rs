//! `ShallowKernel`: forward and backward of one-hidden-layer networks written out by hand for the CPU, so that a
//! chunk's hidden activations stay in the core's cache and the weights in registers, instead of streaming the
//! batch's `[B, hidden]` tensors through memory once per libtorch op. It computes the same gradients as autograd
//! over `Network::forward` and `member_loss` (tested against them); the optimizers, schedules and bookkeeping stay
//! shared with the libtorch path.
//!
//! Rows are processed in fixed chunks whose partial gradients are summed in chunk order, so results do not depend
//! on how many threads run the chunks.

use rayon::prelude::*;
use tch::{Device, Kind, Tensor};

use moldy_kernels::isa::Avx512;

use super::network::Network;
use crate::spec::{Activation, LossMetric, TrainSpec};

/// Rows per chunk: one parallel task, and the unit of the fixed summation order.
const CHUNK: usize = 128;

/// Rows between the starts of two hidden blocks in a chunk's activations: one more than a chunk, so that a row's
/// blocks fall into different L1 sets (at a stride of whole 4 KiB pages they would all share one set).
const BLOCK_ROWS: usize = CHUNK + 1;

/// Hidden width rounded up to whole registers: a chunk's activations are kept as `[h / 16][BLOCK_ROWS][16]`, so that
/// the rows of one block of hidden units are contiguous.
fn padded(h: usize) -> usize {
    h.div_ceil(16) * 16
}

/// The smallest of `pads` that holds `n`.
fn pad(n: usize, pads: &[usize]) -> usize {
    *pads.iter().find(|&&p| p >= n).expect("`usable` bounds the kernel's shapes")
}

/// Outputs the register tiles hold: `n_out` rounded up to 2, 4 or 8.
fn out_tile(o: usize) -> usize {
    pad(o, &[2, 4, MAX_OUT])
}

/// The widest input and output the kernel's register tiles hold.
const MAX_IN: usize = 16;
const MAX_OUT: usize = 8;

/// The proof that a training of `inputs → outputs` can use the kernel, or `None` when it cannot
/// (`MOLDY_TRAIN_KERNEL=libtorch` turns it off; `MOLDY_ISA` below `avx512` too).
pub fn usable(spec: &TrainSpec, device: Device, inputs: usize, outputs: usize) -> Option<Avx512> {
    let shape = device == Device::Cpu
        && spec.extra_hidden_layers == 0
        && inputs <= MAX_IN
        && outputs <= MAX_OUT
        && spec.dropout == 0.0
        && std::env::var("MOLDY_TRAIN_KERNEL").map_or(true, |v| v != "libtorch");
    if shape {
        Avx512::detect()
    } else {
        None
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

/// The kernel for one network shape, loss and activation.
pub struct ShallowKernel {
    /// The proof that this CPU may run the kernel's AVX-512 code.
    _isa: Avx512,
    n_in: usize,
    hidden: usize,
    n_out: usize,
    activation: Activation,
    loss: LossMetric,
    weights: Vec<f32>,
}

/// One member's parameters, read from the network's tensors; `w2b` is the second layer rearranged by hidden block,
/// `[h / 16][out_tile][16]` with zeros for padded units and outputs, so that a block's output weights sit at fixed
/// offsets from one pointer.
struct Member<'a> {
    w1: &'a [f32],
    b1: &'a [f32],
    w2b: Vec<f32>,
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
    pub fn new(isa: Avx512, sizes: &[usize], spec: &TrainSpec) -> Self {
        assert_eq!(sizes.len(), 3, "the shallow kernel trains one hidden layer");
        let n_out = sizes[2];
        let weights = spec.loss_weights.as_ref().map_or(vec![1.0; n_out], |w| w.iter().map(|&v| v as f32).collect());
        Self {
            _isa: isa,
            n_in: sizes[0],
            hidden: sizes[1],
            n_out,
            activation: spec.activation,
            loss: spec.loss,
            weights,
        }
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
                let t = out_tile(o);
                let mut w2b = vec![0.0; padded(h) * t];
                for j in 0..h {
                    for k in 0..o {
                        w2b[((j / 16) * t + k) * 16 + j % 16] = w2m[j * o + k];
                    }
                }
                Member {
                    w1: &w1[m * self.n_in * h..(m + 1) * self.n_in * h],
                    b1: &b1[m * h..(m + 1) * h],
                    w2b,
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
        let slot = BLOCK_ROWS * padded(h);
        scratch.hidden.resize(e * chunks * slot, 0.0);
        scratch.pred.resize(e * stride, 0.0);
        scratch.grad_out.resize(e * stride, 0.0);
        let count = (b * o) as f64;
        let elementwise = self.loss != LossMetric::Cosine;
        let hidden_chunks = scratch.hidden.par_chunks_mut(slot);
        let pred_chunks = scratch.pred.par_chunks_mut(CHUNK * o);
        let grad_chunks = scratch.grad_out.par_chunks_mut(CHUNK * o);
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
                self.forward_chunk(&members[m], data, r, hid, pred);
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

    fn forward_chunk(&self, m: &Member, data: &HostSplit, rows: &[usize], hid: &mut [f32], pred: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `self` holds an `Avx512` token, which only exists where AVX-512F was detected.
        unsafe {
            simd::forward(self, m, data, rows, hid, pred)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no `Avx512` token exists off x86_64")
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
            let slot = BLOCK_ROWS * padded(h);
            let hid = &hidden[t * slot..(t + 1) * slot];
            let g = &grad_out[t * CHUNK * o..(t + 1) * CHUNK * o];
            self.backward_chunk(&members[m], data, r, hid, g, part);
        });
    }

    // Partial gradient layout: `dW1 [in, hidden]`, `db1 [hidden]`, `dW2ᵀ [out, hidden]`, `db2 [out]`.
    fn backward_chunk(&self, m: &Member, data: &HostSplit, rows: &[usize], hid: &[f32], g: &[f32], part: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `self` holds an `Avx512` token, which only exists where AVX-512F was detected.
        unsafe {
            simd::backward(self, m, data, rows, hid, g, part)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("no `Avx512` token exists off x86_64")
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

    use super::{out_tile, pad, HostSplit, Member, ShallowKernel, BLOCK_ROWS, CHUNK, MAX_IN, MAX_OUT};
    use crate::model::{vector_math, LEAKY_RELU_SLOPE};
    use crate::spec::Activation;

    /// Floats per register.
    const L: usize = 16;

    /// Lanes of the block at `j` that lie inside `h`.
    fn lanes(j: usize, h: usize) -> __mmask16 {
        if j + L <= h {
            0xFFFF
        } else {
            ((1u32 << (h - j)) - 1) as __mmask16
        }
    }

    /// The input rows of a chunk, `[rows, N]`, contiguous, zero-padded from `n` to `N` inputs.
    fn gather<const N: usize>(x: &[f32], rows: &[usize], n: usize) -> Vec<[f32; N]> {
        rows.iter()
            .map(|&row| {
                let mut v = [0.0; N];
                v[..n].copy_from_slice(&x[row * n..(row + 1) * n]);
                v
            })
            .collect()
    }

    /// Calls `$f::<N, O>` for the register-tile sizes that hold the kernel's inputs and outputs: the tiles are
    /// compile-time sizes so that the weights and sums they hold live in registers.
    macro_rules! tiled {
        ($k:expr, $f:ident($($arg:expr),*)) => {
            match (pad($k.n_in, &[4, 8, 12, MAX_IN]), out_tile($k.n_out)) {
                (4, 2) => $f::<4, 2>($($arg),*),
                (4, 4) => $f::<4, 4>($($arg),*),
                (4, _) => $f::<4, MAX_OUT>($($arg),*),
                (8, 2) => $f::<8, 2>($($arg),*),
                (8, 4) => $f::<8, 4>($($arg),*),
                (8, _) => $f::<8, MAX_OUT>($($arg),*),
                (12, 2) => $f::<12, 2>($($arg),*),
                (12, 4) => $f::<12, 4>($($arg),*),
                (12, _) => $f::<12, MAX_OUT>($($arg),*),
                (_, 2) => $f::<MAX_IN, 2>($($arg),*),
                (_, 4) => $f::<MAX_IN, 4>($($arg),*),
                (_, _) => $f::<MAX_IN, MAX_OUT>($($arg),*),
            }
        };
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
                _mm512_mask_blend_ps(positive, _mm512_mul_ps(dh, _mm512_set1_ps(LEAKY_RELU_SLOPE)), dh)
            }
            Activation::Tanh => _mm512_mul_ps(dh, _mm512_sub_ps(one, _mm512_mul_ps(y, y))),
            Activation::Sigmoid => _mm512_mul_ps(dh, _mm512_mul_ps(y, _mm512_sub_ps(one, y))),
        }
    }

    /// Forward pass of a chunk's rows: hidden activations into `hid` (`[h / 16][BLOCK_ROWS][16]`), predictions into
    /// `pred`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn forward(
        k: &ShallowKernel,
        m: &Member,
        data: &HostSplit,
        rows: &[usize],
        hid: &mut [f32],
        pred: &mut [f32],
    ) {
        assert!(rows.len() <= CHUNK && pred.len() >= rows.len() * k.n_out);
        assert!(hid.len() >= k.hidden.div_ceil(L) * BLOCK_ROWS * L);
        // SAFETY: the sizes are checked above and the tiles hold the shapes.
        unsafe { tiled!(k, forward_tiled(k, m, data, rows, hid, pred)) }
    }

    /// The first layer runs hidden units outer and rows inner, so that a block of its weights stays in registers
    /// for every row; the second runs rows outer, three at a time, with their output sums in registers.
    #[target_feature(enable = "avx512f")]
    unsafe fn forward_tiled<const N: usize, const O: usize>(
        k: &ShallowKernel,
        m: &Member,
        data: &HostSplit,
        rows: &[usize],
        hid: &mut [f32],
        pred: &mut [f32],
    ) {
        let (n, h, o) = (k.n_in, k.hidden, k.n_out);
        let blocks = h.div_ceil(L);
        let xs = gather::<N>(&data.x, rows, n);
        let count = rows.len();
        // ReLU and leaky ReLU are applied in the loop; tanh and sigmoid (whose polynomials would evict the weights
        // from registers) in a pass of their own.
        let (zero, slope) = (_mm512_setzero_ps(), _mm512_set1_ps(LEAKY_RELU_SLOPE));
        let inline = |v: __m512| match k.activation {
            Activation::Relu => _mm512_max_ps(v, zero),
            Activation::LeakyRelu => {
                _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, zero), _mm512_mul_ps(v, slope), v)
            }
            Activation::Tanh | Activation::Sigmoid => v,
        };
        for block in 0..blocks {
            let j = block * L;
            let mask = lanes(j, h);
            // SAFETY: masked lanes stay inside each row of `h` weights; `hid` holds `blocks` blocks of BLOCK_ROWS
            // rows; weights exist for `i < n` only, the padded inputs are zero.
            unsafe {
                let b1 = _mm512_maskz_loadu_ps(mask, m.b1.as_ptr().add(j));
                let mut w1 = [_mm512_setzero_ps(); N];
                for (i, w) in w1.iter_mut().enumerate().take(n) {
                    *w = _mm512_maskz_loadu_ps(mask, m.w1.as_ptr().add(i * h + j));
                }
                let out = hid.as_mut_ptr().add(block * BLOCK_ROWS * L);
                // Four rows at a time: four independent chains of FMAs in flight.
                let mut r = 0;
                while r + 4 <= count {
                    // One base pointer: the four rows' inputs sit at constant offsets from it.
                    let x = xs.as_ptr().add(r) as *const f32;
                    let mut a = [b1; 4];
                    for (i, w) in w1.iter().enumerate() {
                        for (q, a) in a.iter_mut().enumerate() {
                            *a = _mm512_fmadd_ps(_mm512_set1_ps(*x.add(q * N + i)), *w, *a);
                        }
                    }
                    for (q, a) in a.iter().enumerate() {
                        _mm512_storeu_ps(out.add((r + q) * L), inline(*a));
                    }
                    r += 4;
                }
                for (r, x) in xs.iter().enumerate().skip(r) {
                    let mut a = b1;
                    for (w, &x) in w1.iter().zip(x) {
                        a = _mm512_fmadd_ps(_mm512_set1_ps(x), *w, a);
                    }
                    _mm512_storeu_ps(out.add(r * L), inline(a));
                }
            }
        }
        if matches!(k.activation, Activation::Tanh | Activation::Sigmoid) {
            let tanh = k.activation == Activation::Tanh;
            for block in 0..blocks {
                let at = block * BLOCK_ROWS * L;
                for v in hid[at..at + count * L].chunks_exact_mut(L) {
                    // SAFETY: each chunk holds L floats.
                    unsafe {
                        let x = _mm512_loadu_ps(v.as_ptr());
                        let y = if tanh { vector_math::tanh(x) } else { vector_math::sigmoid(x) };
                        _mm512_storeu_ps(v.as_mut_ptr(), y);
                    }
                }
            }
        }
        // Three rows at a time: 3 · O sums, three rows' hidden blocks and one weight register stay within the 32
        // registers, and each weight load serves three rows.
        const R: usize = 3;
        let mut r = 0;
        while r < count {
            let group = (count - r).min(R);
            let mut sums = [[_mm512_setzero_ps(); O]; R];
            for block in 0..blocks {
                // SAFETY: `hid` holds `blocks` blocks of BLOCK_ROWS rows (a short group rereads its last row);
                // `w2b` holds `blocks` blocks of O outputs (`Member`).
                unsafe {
                    let at = |q: usize| hid.as_ptr().add((block * BLOCK_ROWS + r + q.min(group - 1)) * L);
                    let hs = [_mm512_loadu_ps(at(0)), _mm512_loadu_ps(at(1)), _mm512_loadu_ps(at(2))];
                    for out in 0..O {
                        let w = _mm512_loadu_ps(m.w2b.as_ptr().add((block * O + out) * L));
                        for (sums, h) in sums.iter_mut().zip(&hs) {
                            sums[out] = _mm512_fmadd_ps(*h, w, sums[out]);
                        }
                    }
                }
            }
            for (q, sums) in sums.iter().enumerate().take(group) {
                for (out, sum) in sums.iter().enumerate().take(o) {
                    pred[(r + q) * o + out] = m.b2[out] + _mm512_reduce_add_ps(*sum);
                }
            }
            r += group;
        }
    }

    /// A chunk's partial gradient into `part`: `dW1 [in, h]`, `db1 [h]`, `dW2ᵀ [out, h]`, `db2 [out]`, from its
    /// kept activations `hid` and the loss gradient `g` (`[rows, out]`).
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
        assert!(rows.len() <= CHUNK && g.len() >= rows.len() * o);
        assert!(part.len() == (n + 1 + o) * h + o && hid.len() >= h.div_ceil(L) * BLOCK_ROWS * L);
        // SAFETY: the sizes are checked above and the tiles hold the shapes.
        unsafe { tiled!(k, backward_tiled(k, m, data, rows, hid, g, part)) }
    }

    /// Hidden units outer, rows inner: a block of every weight gradient is accumulated in registers over all the
    /// chunk's rows and written once.
    #[target_feature(enable = "avx512f")]
    unsafe fn backward_tiled<const N: usize, const O: usize>(
        k: &ShallowKernel,
        m: &Member,
        data: &HostSplit,
        rows: &[usize],
        hid: &[f32],
        g: &[f32],
        part: &mut [f32],
    ) {
        let (n, h, o) = (k.n_in, k.hidden, k.n_out);
        let xs = gather::<N>(&data.x, rows, n);
        // The loss gradient padded to O outputs with zeros, so that the padded outputs add nothing.
        let gs: Vec<[f32; O]> = g
            .chunks(o)
            .take(rows.len())
            .map(|g| {
                let mut v = [0.0; O];
                v[..o].copy_from_slice(g);
                v
            })
            .collect();
        let (dw1, rest) = part.split_at_mut(n * h);
        let (db1, rest) = rest.split_at_mut(h);
        let (dw2t, db2) = rest.split_at_mut(o * h);
        for (out, d) in db2.iter_mut().enumerate() {
            *d = gs.iter().fold(0.0f32, |s, g| s + g[out]);
        }
        for block in 0..h.div_ceil(L) {
            let j = block * L;
            let mask = lanes(j, h);
            // SAFETY: masked lanes stay inside each row of `h` floats; `w2b` holds `blocks` blocks of O outputs.
            unsafe {
                let mut w2 = [_mm512_setzero_ps(); O];
                for (out, w) in w2.iter_mut().enumerate() {
                    *w = _mm512_loadu_ps(m.w2b.as_ptr().add((block * O + out) * L));
                }
                let mut acc1 = [_mm512_setzero_ps(); N];
                let mut acc2 = [_mm512_setzero_ps(); O];
                let mut bias = _mm512_setzero_ps();
                for (r, (x, g)) in xs.iter().zip(&gs).enumerate() {
                    let y = _mm512_loadu_ps(hid.as_ptr().add((block * BLOCK_ROWS + r) * L));
                    let mut dh = _mm512_setzero_ps();
                    for ((w, a), &g) in w2.iter().zip(acc2.iter_mut()).zip(g) {
                        let gk = _mm512_set1_ps(g);
                        dh = _mm512_fmadd_ps(gk, *w, dh);
                        *a = _mm512_fmadd_ps(gk, y, *a);
                    }
                    let dh = derivative(k.activation, dh, y);
                    bias = _mm512_add_ps(bias, dh);
                    for (a, &x) in acc1.iter_mut().zip(x) {
                        *a = _mm512_fmadd_ps(_mm512_set1_ps(x), dh, *a);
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
    use moldy_kernels::isa::testing::avx512_or_skip;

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
        let Some(isa) = avx512_or_skip("shallow_kernel::gradients_and_losses_match_autograd") else { return };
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
                    let kernel = ShallowKernel::new(isa, &net.sizes, &spec);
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
                    let reference = member_loss(loss, &net.forward(&xb, None), &yb, w.as_ref());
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
        let Some(isa) = avx512_or_skip("shallow_kernel::inactive_and_diverged_members") else { return };
        let (n, h, o, rows) = (4usize, 20usize, 2usize, 90usize);
        let mut rng = Rng::new(7);
        let x = Tensor::from_slice(&normal(rows * n, 1.0, &mut rng)).view([rows as i64, n as i64]);
        let y = Tensor::from_slice(&normal(rows * o, 1.0, &mut rng)).view([rows as i64, o as i64]);
        let data = HostSplit::new(&x, &y);
        let spec = TrainSpec { loss: LossMetric::Mse, ..Default::default() };
        let net = network(&[n, h, o], Activation::Relu, 3, &mut rng);
        // Member 2 blows up: its weights are infinite.
        let _ = net.weights[1].get(2).detach().fill_(f64::INFINITY);
        let kernel = ShallowKernel::new(isa, &net.sizes, &spec);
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
            member_loss(LossMetric::Mse, &net.forward(&xb, None), &yb, None).double_value(&[0])
        };
        let want = (batch_loss(0, 64) * 64.0 + batch_loss(64, 26) * 26.0) / 90.0;
        assert!((got[0] - want).abs() < 1e-5 * want, "{} vs {want}", got[0]);
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::rng::Rng;
    use moldy_kernels::isa::testing::avx512_or_skip;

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
        let Some(isa) = avx512_or_skip("shallow_kernel::timing::epoch_parts") else { return };
        let k = ShallowKernel::new(isa, &net.sizes, &spec);
        let mut grads: Vec<Tensor> = net.parameters().iter().map(|p| p.detach().zeros_like()).collect();
        let mut scratch = Scratch::default();
        let order: Vec<i64> = (0..rows as i64).collect();
        let members = k.members(&net);
        let rows_all: Vec<Vec<usize>> = vec![(0..b).collect()];
        // The best of five passes over an epoch's worth of batches: this machine's noise only ever adds time.
        let best = |f: &mut dyn FnMut(usize)| {
            (0..5)
                .map(|_| {
                    let t = std::time::Instant::now();
                    (0..rows / b).for_each(&mut *f);
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let fwd = best(&mut |_| {
            k.forward_and_loss(&members, &data, &rows_all, b, &mut scratch);
        });
        let bwd = best(&mut |_| k.backward(&members, &data, &rows_all, b, &mut scratch));
        let sums = best(&mut |_| k.write_grads(&mut grads, &[true], b, &scratch));
        let copies = best(&mut |_| drop(std::hint::black_box(k.members(&net))));
        let all = best(&mut |s| {
            k.train_batch(&net, &mut grads, &data, &order, s * b, b, &[true], &mut scratch);
        });
        let flop = |per_row: usize| (per_row * (n * h + h * o) * rows) as f64;
        eprintln!(
            "threads {}: forward+loss {fwd:.3} s ({:.1} GFLOP/s), backward {bwd:.3} s ({:.1} GFLOP/s), write_grads \
             {sums:.3} s, members {copies:.3} s, train_batch {all:.3} s",
            rayon::current_num_threads(),
            flop(2) / fwd / 1e9,
            flop(4) / bwd / 1e9
        );
    }
}
