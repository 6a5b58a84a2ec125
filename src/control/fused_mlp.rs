//! A fused AVX-512 CPU kernel for the learned-model rollout of feed-forward networks (ReLU, leaky ReLU, tanh,
//! sigmoid): each block of 16 candidates runs the whole horizon in the core, its hidden values in registers (one
//! hidden layer) or in a few KiB of L1 (more layers, each matrix between them within L2). The libtorch path writes
//! and re-reads the `[P, hidden]` activations at every step and so runs at memory speed; this runs at FMA speed
//! (the shape of MoLDy's controlled models, 12 → 1024 → 8). With one hidden layer in fp16 (AVX512-FP16) a register
//! holds 32 candidates, for twice the arithmetic per instruction. While a block's commands stay the same (one knot:
//! a constant command over the horizon), their share of the first layer is computed once, not every step.

use moldy_kernels::isa::{Avx512, Avx512Fp16};

use crate::spec::Activation;

/// Candidates per f32 block: one AVX-512 register holds one value of each of 16 candidates.
const LANES: usize = 16;
/// Candidates per fp16 block.
const HALF_LANES: usize = 32;
/// Hidden units whose fp16 output contributions are summed in fp16 before joining an f32 sum: fp16 keeps 11
/// significant bits, so long fp16 sums would lose the small Δx among the large terms.
const HALF_FLUSH: usize = 32;

/// The activations, as the kernel's const parameter (each is its own instantiation).
const RELU: u8 = 0;
const LEAKY_RELU: u8 = 1;
const TANH: u8 = 2;
const SIGMOID: u8 = 3;

/// Padded widths the kernel is instantiated for: states (the network's outputs and the first part of its input)
/// and commands (the rest of its input).
const X_PADS: [usize; 3] = [2, 4, 8];
const U_PADS: [usize; 4] = [1, 2, 4, 8];

/// Units of a hidden layer after the first computed together: their sums stay in registers while each of the
/// previous layer's outputs is loaded once for all of them.
const UNIT_TILE: usize = 8;

/// First-layer units computed side by side (`simd::first_layer_units`).
const UNIT_GROUP: usize = 4;

/// The largest weight matrix between two hidden layers the kernel takes (in floats: 1 MiB, within a core's L2
/// cache, from which every block of candidates rereads it); wider layers are matrix products libtorch does well.
pub(crate) const MAX_MIDDLE_WEIGHTS: usize = 1 << 18;

/// One member's parameters and normalization, as the kernel reads them.
#[derive(Debug, Clone)]
struct Member {
    /// `[hidden][x_pad]`: the state weights of each hidden unit, zero-padded.
    wx: Vec<f32>,
    /// `[hidden][u_pad]`: the command weights of each hidden unit, zero-padded.
    wu: Vec<f32>,
    b1: Vec<f32>,
    /// The hidden layers after the first: `[inputs][outputs padded to UNIT_TILE]` weights (zero-padded) and the
    /// padded biases.
    middle: Vec<(Vec<f32>, Vec<f32>)>,
    /// `[last hidden][x_pad]`: the output weights of each unit of the last hidden layer, zero-padded.
    w2: Vec<f32>,
    b2: Vec<f32>,
    in_offset: Vec<f32>,
    in_scale: Vec<f32>,
    out_offset: Vec<f32>,
    out_scale: Vec<f32>,
    /// The same weights as fp16 bit patterns, for the fp16 kernel.
    half: Option<HalfWeights>,
}

#[derive(Debug, Clone)]
struct HalfWeights {
    wx: Vec<u16>,
    wu: Vec<u16>,
    b1: Vec<u16>,
    w2: Vec<u16>,
}

/// The packed parameters of every member, and the shapes the kernel was chosen for.
#[derive(Debug, Clone)]
pub(crate) struct FusedMlp {
    members: Vec<Member>,
    nx: usize,
    nu: usize,
    /// Widths of every hidden layer.
    widths: Vec<usize>,
    x_pad: usize,
    u_pad: usize,
    activation: Activation,
    /// The network predicts Δx (added to x) rather than x⁺.
    delta: bool,
    /// The network's arithmetic in fp16 (states, normalization and output sums stay f32).
    half: bool,
    /// The proof that this CPU may run the kernel's instructions: `Half` exactly when `half`.
    isa: Isa,
    x_min: Vec<f32>,
    x_max: Vec<f32>,
    u_min: Vec<f32>,
    u_max: Vec<f32>,
}

/// One member's first and output layers: `[nx + nu, hidden]` and `[hidden]`, `[last hidden, nx]` and `[nx]`
/// parameters, row-major as in `Network`.
pub(crate) type Layers<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32]);

/// One member's hidden layers after the first: `[inputs, outputs]` weights and `[outputs]` biases.
pub(crate) type Middle<'a> = Vec<(&'a [f32], &'a [f32])>;

/// What `FusedMlp::new` needs to know of a model; the caller has checked the architecture.
pub(crate) struct FusedParts<'a> {
    pub nx: usize,
    pub nu: usize,
    /// Widths of the hidden layers (more than one: fp32 only, each matrix between them within
    /// `MAX_MIDDLE_WEIGHTS`).
    pub widths: Vec<usize>,
    pub activation: Activation,
    pub delta: bool,
    /// fp16 arithmetic (needs AVX512-FP16).
    pub half: bool,
    pub layers: Vec<Layers<'a>>,
    /// Per member, empty for one hidden layer.
    pub middle: Vec<Middle<'a>>,
    /// Per member: input offset and scale (nx + nu each), output offset and scale (nx each).
    pub normalization: Vec<[&'a [f64]; 4]>,
    pub x_bounds: (&'a [f64], &'a [f64]),
    pub u_bounds: (&'a [f64], &'a [f64]),
}

/// What the kernel runs on: AVX-512F for f32, AVX512-FP16 (which implies it) for fp16.
#[derive(Debug, Clone, Copy)]
enum Isa {
    F32(Avx512),
    Half(Avx512Fp16),
}

impl Isa {
    /// The token the kernel needs (in fp16 when `half`), where this CPU and `MOLDY_ISA` allow it.
    fn detect(half: bool) -> Option<Isa> {
        if half {
            Avx512Fp16::detect().map(Isa::Half)
        } else {
            Avx512::detect().map(Isa::F32)
        }
    }
}

impl FusedMlp {
    /// Whether this CPU and a model of `nx` states and `nu` commands can use the kernel (in fp16 when `half`).
    pub fn available(nx: usize, nu: usize, half: bool) -> bool {
        Isa::detect(half).is_some() && pad(nx, &X_PADS).is_some() && pad(nu, &U_PADS).is_some()
    }

    /// Packs the parameters; `None` when `available` is false or the hidden layers are not ones it takes.
    pub fn new(parts: FusedParts) -> Option<Self> {
        let (nx, nu, widths) = (parts.nx, parts.nu, &parts.widths);
        let (hidden, last) = (*widths.first()?, *widths.last()?);
        let deep_ok = widths.len() == 1
            || (!parts.half
                && widths.windows(2).all(|w| w[0] * w[1].next_multiple_of(UNIT_TILE) <= MAX_MIDDLE_WEIGHTS));
        if !deep_ok {
            return None;
        }
        // What `available` checks, keeping the token and the padded widths it finds.
        let isa = Isa::detect(parts.half)?;
        let (x_pad, u_pad) = (pad(nx, &X_PADS)?, pad(nu, &U_PADS)?);
        let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
        let members = parts
            .layers
            .iter()
            .zip(&parts.normalization)
            .zip(&parts.middle)
            .map(|((&(w1, b1, w2, b2), norm), middle)| {
                let (mut wx, mut wu, mut pw2) =
                    (vec![0.0; hidden * x_pad], vec![0.0; hidden * u_pad], vec![0.0; last * x_pad]);
                for j in 0..hidden {
                    for i in 0..nx {
                        wx[j * x_pad + i] = w1[i * hidden + j];
                    }
                    for i in 0..nu {
                        wu[j * u_pad + i] = w1[(nx + i) * hidden + j];
                    }
                }
                for j in 0..last {
                    for i in 0..nx {
                        pw2[j * x_pad + i] = w2[j * nx + i];
                    }
                }
                let middle = middle
                    .iter()
                    .zip(widths.windows(2))
                    .map(|(&(w, b), io)| {
                        let (inputs, outputs) = (io[0], io[1]);
                        let padded = outputs.next_multiple_of(UNIT_TILE);
                        let mut pw = vec![0.0; inputs * padded];
                        for (row, src) in pw.chunks_mut(padded).zip(w.chunks(outputs)) {
                            row[..outputs].copy_from_slice(src);
                        }
                        let mut pb = vec![0.0; padded];
                        pb[..outputs].copy_from_slice(b);
                        (pw, pb)
                    })
                    .collect();
                let half = match isa {
                    Isa::Half(fp16) => Some(HalfWeights {
                        wx: f16_bits(fp16, &wx),
                        wu: f16_bits(fp16, &wu),
                        b1: f16_bits(fp16, b1),
                        w2: f16_bits(fp16, &pw2),
                    }),
                    Isa::F32(_) => None,
                };
                Member {
                    wx,
                    wu,
                    b1: b1.to_vec(),
                    middle,
                    w2: pw2,
                    b2: b2.to_vec(),
                    in_offset: f32s(norm[0]),
                    in_scale: f32s(norm[1]),
                    out_offset: f32s(norm[2]),
                    out_scale: f32s(norm[3]),
                    half,
                }
            })
            .collect();
        Some(Self {
            members,
            nx,
            nu,
            widths: widths.clone(),
            x_pad,
            u_pad,
            activation: parts.activation,
            delta: parts.delta,
            half: parts.half,
            isa,
            x_min: f32s(parts.x_bounds.0),
            x_max: f32s(parts.x_bounds.1),
            u_min: f32s(parts.u_bounds.0),
            u_max: f32s(parts.u_bounds.1),
        })
    }

    /// Rolls every member's `p` candidates over `h` steps: `x0` is `[E, p, nx]`, `u` `[E, p, u_steps, nu]` with
    /// `u_steps` either `h` or 1 (one command held over the horizon); `out` receives `[E, p, h, nx]`, the states
    /// after each command, clamped to the state bounds. `threads` threads share the blocks; each block's result
    /// depends on nothing else, so neither does any member's.
    #[allow(clippy::too_many_arguments)]
    pub fn rollout(&self, x0: &[f32], u: &[f32], p: usize, h: usize, u_steps: usize, out: &mut [f32], threads: usize) {
        let (nx, nu, e) = (self.nx, self.nu, self.members.len());
        assert!(u_steps == h || u_steps == 1, "fused rollout: {u_steps} command steps for a horizon of {h}");
        assert_eq!(x0.len(), e * p * nx, "fused rollout: x0 shape");
        assert_eq!(u.len(), e * p * u_steps * nu, "fused rollout: u shape");
        assert_eq!(out.len(), e * p * h * nx, "fused rollout: out shape");
        if e == 0 || p == 0 || h == 0 {
            return;
        }
        // (member, first row, output rows) for every block, in memory order.
        let lanes = if self.half { HALF_LANES } else { LANES };
        let mut items: Vec<(usize, usize, &mut [f32])> = Vec::new();
        for (m, member_out) in out.chunks_mut(p * h * nx).enumerate() {
            for (b, block_out) in member_out.chunks_mut(lanes * h * nx).enumerate() {
                items.push((m, b * lanes, block_out));
            }
        }
        let blocks = items.len();
        // Threads take blocks from a shared queue rather than fixed halves, so that a core busy with another
        // process slows the step by its share only.
        let queue = std::sync::Mutex::new(items.into_iter());
        let work = || loop {
            let next = queue.lock().map(|mut q| q.next()).unwrap_or(None);
            let Some((m, row, block_out)) = next else { break };
            let rows = block_out.len() / (h * nx);
            let first = m * p + row;
            let block = Block {
                rows,
                h,
                u_steps,
                x0: &x0[first * nx..(first + rows) * nx],
                u: &u[first * u_steps * nu..(first + rows) * u_steps * nu],
            };
            self.block(&self.members[m], &block, block_out);
        };
        std::thread::scope(|s| {
            for _ in 1..threads.clamp(1, blocks) {
                s.spawn(work);
            }
            work();
        });
    }

    fn block(&self, m: &Member, b: &Block, out: &mut [f32]) {
        macro_rules! go {
            ($x:literal, $u:literal) => {
                match (self.half, self.activation) {
                    (false, Activation::Relu) => self.block_simd::<$x, $u, RELU, false>(m, b, out),
                    (false, Activation::LeakyRelu) => self.block_simd::<$x, $u, LEAKY_RELU, false>(m, b, out),
                    (false, Activation::Tanh) => self.block_simd::<$x, $u, TANH, false>(m, b, out),
                    (false, Activation::Sigmoid) => self.block_simd::<$x, $u, SIGMOID, false>(m, b, out),
                    (true, Activation::Relu) => self.block_simd::<$x, $u, RELU, true>(m, b, out),
                    (true, Activation::LeakyRelu) => self.block_simd::<$x, $u, LEAKY_RELU, true>(m, b, out),
                    (true, Activation::Tanh) => self.block_simd::<$x, $u, TANH, true>(m, b, out),
                    (true, Activation::Sigmoid) => self.block_simd::<$x, $u, SIGMOID, true>(m, b, out),
                }
            };
        }
        macro_rules! commands {
            ($x:literal) => {
                match self.u_pad {
                    1 => go!($x, 1),
                    2 => go!($x, 2),
                    4 => go!($x, 4),
                    _ => go!($x, 8),
                }
            };
        }
        match self.x_pad {
            2 => commands!(2),
            4 => commands!(4),
            _ => commands!(8),
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn block_simd<const X: usize, const U: usize, const ACT: u8, const HALF: bool>(
        &self,
        m: &Member,
        b: &Block,
        out: &mut [f32],
    ) {
        if HALF {
            let Isa::Half(_) = self.isa else { unreachable!("`new` gives every fp16 kernel an `Avx512Fp16` token") };
            // SAFETY: `self.isa` holds an `Avx512Fp16` token, which only exists where AVX512-FP16 and AVX-512 F,
            // BW, DQ and VL were detected.
            unsafe { simd::block_half::<X, U, ACT>(self, m, b, out) }
        } else {
            // SAFETY: either token in `self.isa` proves AVX-512F (FP16's implies it), the one feature this needs.
            unsafe { simd::block::<X, U, ACT>(self, m, b, out) }
        }
    }

    #[cfg(not(target_arch = "x86_64"))]
    fn block_simd<const X: usize, const U: usize, const ACT: u8, const HALF: bool>(
        &self,
        _: &Member,
        _: &Block,
        _: &mut [f32],
    ) {
        unreachable!("FusedMlp is only built on x86_64 CPUs with AVX-512")
    }
}

/// One block's inputs: `rows` candidates' first states `[rows, nx]` and commands `[rows, u_steps, nu]`.
struct Block<'a> {
    rows: usize,
    h: usize,
    u_steps: usize,
    x0: &'a [f32],
    u: &'a [f32],
}

/// The smallest padded width that holds `n`.
fn pad(n: usize, pads: &[usize]) -> Option<usize> {
    pads.iter().copied().find(|&p| p >= n)
}

/// fp16 bit patterns of `v`, rounded to nearest even (the token proves F16C, which AVX512-FP16 comes with).
fn f16_bits(isa: Avx512Fp16, v: &[f32]) -> Vec<u16> {
    #[cfg(target_arch = "x86_64")]
    {
        let _ = isa;
        #[target_feature(enable = "f16c")]
        fn one(x: f32) -> u16 {
            use std::arch::x86_64::*;
            _mm_extract_epi16::<0>(_mm_cvtps_ph::<_MM_FROUND_TO_NEAREST_INT>(_mm_set_ss(x))) as u16
        }
        // SAFETY: an `Avx512Fp16` token only exists where F16C was detected.
        v.iter().map(|&x| unsafe { one(x) }).collect()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        unreachable!("no `Avx512Fp16` token ({isa:?}) exists off x86_64 ({} values)", v.len())
    }
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    use super::{Block, FusedMlp, Member, HALF_FLUSH, LANES, LEAKY_RELU, RELU, TANH, UNIT_GROUP, UNIT_TILE};
    use crate::model::{vector_math, LEAKY_RELU_SLOPE};

    /// Loads lane r from `value(min(r, rows − 1))`: short blocks repeat their last row, whose results are dropped.
    #[target_feature(enable = "avx512f")]
    fn gather(rows: usize, value: impl Fn(usize) -> f32) -> __m512 {
        let mut lanes = [0.0f32; LANES];
        for (r, l) in lanes.iter_mut().enumerate() {
            *l = value(r.min(rows - 1));
        }
        // SAFETY: `lanes` holds 16 f32, the width of the unaligned load.
        unsafe { _mm512_loadu_ps(lanes.as_ptr()) }
    }

    #[target_feature(enable = "avx512f")]
    fn lanes_of(v: __m512) -> [f32; LANES] {
        let mut lanes = [0.0f32; LANES];
        // SAFETY: `lanes` holds 16 f32, the width of the unaligned store.
        unsafe { _mm512_storeu_ps(lanes.as_mut_ptr(), v) };
        lanes
    }

    /// `(v − offset) / scale` for network input `i`.
    #[target_feature(enable = "avx512f")]
    fn normalize(m: &Member, v: __m512, i: usize) -> __m512 {
        _mm512_div_ps(_mm512_sub_ps(v, _mm512_set1_ps(m.in_offset[i])), _mm512_set1_ps(m.in_scale[i]))
    }

    /// Commands of the candidates `first..first + 16` (clamped to the last row) at step `t`, clamped to the
    /// input bounds and normalized.
    #[target_feature(enable = "avx512f")]
    fn commands<const U: usize>(k: &FusedMlp, m: &Member, b: &Block, first: usize, t: usize) -> [__m512; U] {
        let mut inp = [_mm512_setzero_ps(); U];
        let t = t.min(b.u_steps - 1);
        for (j, v) in inp.iter_mut().enumerate().take(k.nu) {
            let (lo, hi) = (k.u_min[j], k.u_max[j]);
            let uj = gather(LANES, |r| b.u[((first + r).min(b.rows - 1) * b.u_steps + t) * k.nu + j].clamp(lo, hi));
            *v = normalize(m, uj, k.nx + j);
        }
        inp
    }

    /// The hidden unit's activation (`slope`: leaky ReLU's, broadcast). `max` returns its second operand when
    /// either is NaN, so NaN propagates as in libtorch.
    #[target_feature(enable = "avx512f")]
    fn activate<const ACT: u8>(s: __m512, slope: __m512) -> __m512 {
        match ACT {
            RELU => _mm512_max_ps(_mm512_setzero_ps(), s),
            LEAKY_RELU => _mm512_max_ps(_mm512_mul_ps(s, slope), s),
            TANH => vector_math::tanh(s),
            _ => vector_math::sigmoid(s),
        }
    }

    /// `G` consecutive first-layer units' outputs: each unit's fixed part `c` (bias and commands) plus its state
    /// weights `wj` times the normalized states, activated. Two partial sums halve a unit's chain of dependent
    /// FMAs, and the units run side by side so that one unit's activation (some twenty dependent steps for tanh)
    /// overlaps the others' instead of stalling the core. Each unit's arithmetic is the same for every `G`.
    #[target_feature(enable = "avx512f")]
    fn first_layer_units<const X: usize, const ACT: u8, const G: usize>(
        c: &[__m512; G],
        wj: &[[f32; X]; G],
        inp: &[__m512; X],
        slope: __m512,
    ) -> [__m512; G] {
        let (mut a, mut s) = (*c, [_mm512_setzero_ps(); G]);
        for i in (0..X).step_by(2) {
            for g in 0..G {
                a[g] = _mm512_fmadd_ps(inp[i], _mm512_set1_ps(wj[g][i]), a[g]);
                s[g] = _mm512_fmadd_ps(inp[i + 1], _mm512_set1_ps(wj[g][i + 1]), s[g]);
            }
        }
        for g in 0..G {
            a[g] = activate::<ACT>(_mm512_add_ps(a[g], s[g]), slope);
        }
        a
    }

    /// A hidden layer after the first: `outputs` (padded to `UNIT_TILE`) from the previous layer's outputs `prev`,
    /// with `w` `[prev][padded outputs]`. The padded units' outputs are never read.
    #[target_feature(enable = "avx512f")]
    fn middle_layer<const ACT: u8>(w: &[f32], bias: &[f32], prev: &[__m512], outputs: &mut [__m512], slope: __m512) {
        let padded = bias.len();
        assert!(padded.is_multiple_of(UNIT_TILE) && w.len() == prev.len() * padded && outputs.len() >= padded);
        for j in (0..padded).step_by(UNIT_TILE) {
            let mut acc = [_mm512_setzero_ps(); UNIT_TILE];
            for (a, &b) in acc.iter_mut().zip(&bias[j..j + UNIT_TILE]) {
                *a = _mm512_set1_ps(b);
            }
            // SAFETY: `w` holds a row of `padded` floats per entry of `prev` and `j + UNIT_TILE ≤ padded` (both
            // asserted above); raw pointers keep bounds checks out of the innermost loop.
            unsafe {
                let mut row = w.as_ptr().add(j);
                for v in prev {
                    for (q, a) in acc.iter_mut().enumerate() {
                        *a = _mm512_fmadd_ps(*v, _mm512_set1_ps(*row.add(q)), *a);
                    }
                    row = row.add(padded);
                }
            }
            for (o, a) in outputs[j..j + UNIT_TILE].iter_mut().zip(acc) {
                *o = activate::<ACT>(a, slope);
            }
        }
    }

    /// The network's output for state `o` from its sum over hidden units, then the next state, clamped.
    #[target_feature(enable = "avx512f")]
    fn next_state(k: &FusedMlp, m: &Member, x: __m512, sum: __m512, o: usize) -> __m512 {
        let y = _mm512_add_ps(sum, _mm512_set1_ps(m.b2[o]));
        let y = _mm512_fmadd_ps(y, _mm512_set1_ps(m.out_scale[o]), _mm512_set1_ps(m.out_offset[o]));
        let next = if k.delta { _mm512_add_ps(x, y) } else { y };
        // max and min return their second operand when either is NaN, so NaN propagates as in libtorch.
        let next = _mm512_max_ps(_mm512_set1_ps(k.x_min[o]), next);
        _mm512_min_ps(_mm512_set1_ps(k.x_max[o]), next)
    }

    /// One block of up to 16 candidates over the whole horizon (see `FusedMlp::rollout` for the layouts). The
    /// arithmetic is `LearnedModel::step` followed by the state clamp, with sums in a different order.
    #[target_feature(enable = "avx512f")]
    pub(super) fn block<const X: usize, const U: usize, const ACT: u8>(
        k: &FusedMlp,
        m: &Member,
        b: &Block,
        out: &mut [f32],
    ) {
        let (nx, rows, h) = (k.nx, b.rows, b.h);
        let zero = _mm512_setzero_ps();
        let slope = _mm512_set1_ps(LEAKY_RELU_SLOPE);
        let mut x = [zero; X];
        for (i, xi) in x.iter_mut().enumerate().take(nx) {
            *xi = gather(rows, |r| b.x0[r * nx + i]);
        }
        let (wx, _) = m.wx.as_chunks::<X>();
        let (wu, _) = m.wu.as_chunks::<U>();
        let (w2, _) = m.w2.as_chunks::<X>();
        // The first layer's bias plus its command part, per hidden unit: recomputed only when the commands change.
        let mut fixed = vec![zero; k.widths[0]];
        // A deeper network's layer outputs, `[width][16 candidates]` (a few KiB: they stay in L1).
        let widest = if m.middle.is_empty() {
            0
        } else {
            k.widths.iter().map(|w| w.next_multiple_of(UNIT_TILE)).max().unwrap_or(0)
        };
        let mut layers = (vec![zero; widest], vec![zero; widest]);
        for t in 0..h {
            if t < b.u_steps {
                let inp = commands::<U>(k, m, b, 0, t);
                for ((c, wj), &bj) in fixed.iter_mut().zip(wu).zip(&m.b1) {
                    let mut a = _mm512_set1_ps(bj);
                    for i in 0..U {
                        a = _mm512_fmadd_ps(inp[i], _mm512_set1_ps(wj[i]), a);
                    }
                    *c = a;
                }
            }
            let mut inp = [zero; X];
            for i in 0..nx {
                inp[i] = normalize(m, x[i], i);
            }
            let mut acc = [zero; X];
            if m.middle.is_empty() {
                // One hidden layer: each unit's output goes straight into the output sums.
                let (fg, f1) = fixed.as_chunks::<UNIT_GROUP>();
                let (wg, w1) = wx[..fixed.len()].as_chunks::<UNIT_GROUP>();
                let (og, o1) = w2[..fixed.len()].as_chunks::<UNIT_GROUP>();
                for ((c, wj), wo) in fg.iter().zip(wg).zip(og) {
                    let hv = first_layer_units::<X, ACT, UNIT_GROUP>(c, wj, &inp, slope);
                    for (hv, wo) in hv.iter().zip(wo) {
                        for o in 0..X {
                            acc[o] = _mm512_fmadd_ps(*hv, _mm512_set1_ps(wo[o]), acc[o]);
                        }
                    }
                }
                for ((c, wj), wo) in f1.iter().zip(w1).zip(o1) {
                    let [hv] =
                        first_layer_units::<X, ACT, 1>(std::array::from_ref(c), std::array::from_ref(wj), &inp, slope);
                    for o in 0..X {
                        acc[o] = _mm512_fmadd_ps(hv, _mm512_set1_ps(wo[o]), acc[o]);
                    }
                }
            } else {
                let (cur, next) = (&mut layers.0, &mut layers.1);
                let (fg, f1) = fixed.as_chunks::<UNIT_GROUP>();
                let (wg, w1) = wx[..fixed.len()].as_chunks::<UNIT_GROUP>();
                let (vg, v1) = cur[..fixed.len()].as_chunks_mut::<UNIT_GROUP>();
                for ((c, wj), v) in fg.iter().zip(wg).zip(vg) {
                    *v = first_layer_units::<X, ACT, UNIT_GROUP>(c, wj, &inp, slope);
                }
                for ((c, wj), v) in f1.iter().zip(w1).zip(v1) {
                    [*v] =
                        first_layer_units::<X, ACT, 1>(std::array::from_ref(c), std::array::from_ref(wj), &inp, slope);
                }
                for ((w, bias), io) in m.middle.iter().zip(k.widths.windows(2)) {
                    middle_layer::<ACT>(w, bias, &cur[..io[0]], next, slope);
                    std::mem::swap(cur, next);
                }
                let last = k.widths[k.widths.len() - 1];
                for (v, wo) in cur[..last].iter().zip(w2) {
                    for o in 0..X {
                        acc[o] = _mm512_fmadd_ps(*v, _mm512_set1_ps(wo[o]), acc[o]);
                    }
                }
            }
            for o in 0..nx {
                x[o] = next_state(k, m, x[o], acc[o], o);
                for (r, v) in lanes_of(x[o]).iter().take(rows).enumerate() {
                    out[(r * h + t) * nx + o] = *v;
                }
            }
        }
    }

    /// 32 f32 lanes (two registers) → one fp16 register.
    #[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
    fn to_half(lo: __m512, hi: __m512) -> __m512h {
        let (lo, hi) = (_mm256_castph_ps(_mm512_cvtxps_ph(lo)), _mm256_castph_ps(_mm512_cvtxps_ph(hi)));
        _mm512_castps_ph(_mm512_insertf32x8(_mm512_castps256_ps512(lo), hi, 1))
    }

    /// One fp16 register → its 32 lanes as two f32 registers.
    #[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
    fn to_single(v: __m512h) -> [__m512; 2] {
        let hi = _mm256_castps_ph(_mm512_extractf32x8_ps(_mm512_castph_ps(v), 1));
        [_mm512_cvtxph_ps(_mm512_castph512_ph256(v)), _mm512_cvtxph_ps(hi)]
    }

    #[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
    fn splat(bits: u16) -> __m512h {
        _mm512_castsi512_ph(_mm512_set1_epi16(bits as i16))
    }

    /// `block` with the network in fp16 on 32 candidates: states, normalization and the output sums in f32, the
    /// hidden layer and the products in fp16, output contributions summed in fp16 over `HALF_FLUSH` hidden units.
    #[target_feature(enable = "avx512fp16,avx512f,avx512bw,avx512dq,avx512vl")]
    pub(super) fn block_half<const X: usize, const U: usize, const ACT: u8>(
        k: &FusedMlp,
        m: &Member,
        b: &Block,
        out: &mut [f32],
    ) {
        let (nx, rows, h) = (k.nx, b.rows, b.h);
        let w = m.half.as_ref().expect("fp16 weights are packed for the fp16 kernel");
        let zero = _mm512_setzero_ps();
        let zero_h = _mm512_setzero_ph();
        let slope_f32 = _mm512_set1_ps(LEAKY_RELU_SLOPE);
        let slope = to_half(slope_f32, slope_f32);
        // Lane r of half c is candidate 16 c + r.
        let mut x = [[zero; 2]; X];
        for (i, xi) in x.iter_mut().enumerate().take(nx) {
            for (c, half) in xi.iter_mut().enumerate() {
                *half = gather(LANES, |r| b.x0[(c * LANES + r).min(rows - 1) * nx + i]);
            }
        }
        let (wx, _) = w.wx.as_chunks::<X>();
        let (wu, _) = w.wu.as_chunks::<U>();
        let (w2, _) = w.w2.as_chunks::<X>();
        let mut fixed = vec![zero_h; k.widths[0]];
        for t in 0..h {
            if t < b.u_steps {
                let (lo, hi) = (commands::<U>(k, m, b, 0, t), commands::<U>(k, m, b, LANES, t));
                let mut inp = [zero_h; U];
                for i in 0..U {
                    inp[i] = to_half(lo[i], hi[i]);
                }
                for ((c, wj), &bj) in fixed.iter_mut().zip(wu).zip(&w.b1) {
                    let mut a = splat(bj);
                    for i in 0..U {
                        a = _mm512_fmadd_ph(inp[i], splat(wj[i]), a);
                    }
                    *c = a;
                }
            }
            let mut inp = [zero_h; X];
            for i in 0..nx {
                inp[i] = to_half(normalize(m, x[i][0], i), normalize(m, x[i][1], i));
            }
            let mut sum = [[zero; 2]; X];
            for ((fixed, wj), wo) in fixed.chunks(HALF_FLUSH).zip(wx.chunks(HALF_FLUSH)).zip(w2.chunks(HALF_FLUSH)) {
                let mut acc = [zero_h; X];
                for ((&c, wj), wo) in fixed.iter().zip(wj).zip(wo) {
                    let (mut a, mut s) = (c, zero_h);
                    for i in (0..X).step_by(2) {
                        a = _mm512_fmadd_ph(inp[i], splat(wj[i]), a);
                        s = _mm512_fmadd_ph(inp[i + 1], splat(wj[i + 1]), s);
                    }
                    let s = _mm512_add_ph(a, s);
                    let hv = match ACT {
                        RELU => _mm512_max_ph(zero_h, s),
                        LEAKY_RELU => _mm512_max_ph(_mm512_mul_ph(s, slope), s),
                        // tanh and sigmoid in f32: fp16 has no exponent range for their polynomials.
                        _ => {
                            let [lo, hi] = to_single(s);
                            to_half(activate::<ACT>(lo, slope_f32), activate::<ACT>(hi, slope_f32))
                        }
                    };
                    for o in 0..X {
                        acc[o] = _mm512_fmadd_ph(hv, splat(wo[o]), acc[o]);
                    }
                }
                for o in 0..nx {
                    let [lo, hi] = to_single(acc[o]);
                    sum[o] = [_mm512_add_ps(sum[o][0], lo), _mm512_add_ps(sum[o][1], hi)];
                }
            }
            for o in 0..nx {
                for c in 0..2 {
                    x[o][c] = next_state(k, m, x[o][c], sum[o][c], o);
                    for (r, v) in lanes_of(x[o][c]).iter().enumerate() {
                        let row = c * LANES + r;
                        if row < rows {
                            out[(row * h + t) * nx + o] = *v;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::rng::Rng;

    /// `cargo test --release fused_rollout_rate -- --ignored --nocapture`: the kernel's own rate at the paper's
    /// NEMPC shape (P = 1000, H = 50, 8 states, 4 commands, 1024 hidden ReLU, one knot; `P=4000` in the
    /// environment changes the population, `ACT=tanh` or `ACT=sigmoid` the activation, `WIDTHS=128,128` the hidden
    /// layers), the best of five rollouts per thread count (not a pass/fail test).
    #[test]
    #[ignore]
    fn fused_rollout_rate() {
        let (nx, nu, h) = (8usize, 4usize, 50usize);
        let p: usize = std::env::var("P").ok().and_then(|v| v.parse().ok()).unwrap_or(1000);
        let widths: Vec<usize> = std::env::var("WIDTHS")
            .map(|w| w.split(',').map(|v| v.parse().expect("WIDTHS: comma-separated widths")).collect())
            .unwrap_or(vec![1024]);
        if moldy_kernels::isa::testing::avx512_or_skip("fused_mlp::timing::fused_rollout_rate").is_none() {
            return;
        }
        let (hidden, last) = (widths[0], widths[widths.len() - 1]);
        let mut rng = Rng::new(3);
        let mut normal = |len: usize, scale: f64| (0..len).map(|_| (scale * rng.normal()) as f32).collect::<Vec<_>>();
        let (w1, b1, w2, b2) =
            (normal((nx + nu) * hidden, 0.3), normal(hidden, 0.1), normal(last * nx, 0.03), normal(nx, 0.01));
        let middle: Vec<(Vec<f32>, Vec<f32>)> = widths
            .windows(2)
            .map(|io| (normal(io[0] * io[1], 1.0 / (io[0] as f64).sqrt()), normal(io[1], 0.1)))
            .collect();
        let x0 = normal(p * nx, 0.5);
        let u = normal(p * nu, 0.5);
        let (zeros, ones) = (vec![0.0f64; nx + nu], vec![1.0f64; nx + nu]);
        let (lo, hi) = (vec![-10.0f64; nx + nu], vec![10.0f64; nx + nu]);
        let kernel = FusedMlp::new(FusedParts {
            nx,
            nu,
            widths: widths.clone(),
            activation: match std::env::var("ACT").as_deref() {
                Ok("tanh") => Activation::Tanh,
                Ok("sigmoid") => Activation::Sigmoid,
                _ => Activation::Relu,
            },
            delta: true,
            half: false,
            layers: vec![(&w1, &b1, &w2, &b2)],
            middle: vec![middle.iter().map(|(w, b)| (&w[..], &b[..])).collect()],
            normalization: vec![[&zeros, &ones, &zeros[..nx], &ones[..nx]]],
            x_bounds: (&lo[..nx], &hi[..nx]),
            u_bounds: (&lo[..nu], &hi[..nu]),
        })
        .expect("the kernel builds");
        let macs = nx * hidden + widths.windows(2).map(|io| io[0] * io[1]).sum::<usize>() + last * nx;
        let mut out = vec![0.0f32; p * h * nx];
        let computed = 2.0 * (macs * p * h) as f64;
        for threads in [1, 2] {
            let best = (0..5)
                .map(|_| {
                    let t = std::time::Instant::now();
                    kernel.rollout(&x0, &u, p, h, 1, &mut out, threads);
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min);
            eprintln!("threads {threads}: {:.2} ms, {:.1} GFLOP/s computed", best * 1e3, computed / best / 1e9);
        }
    }
}
