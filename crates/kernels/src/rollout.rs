//! The fused learned-model rollout for feed-forward networks (ReLU, leaky ReLU, tanh, sigmoid): each block of
//! candidates (one register's lanes: 16 on AVX-512, 8 on AVX2, 4 on NEON and the portable path) runs the whole
//! horizon in the core, its hidden values in registers (one hidden layer) or in a few KiB of L1 (more layers, each
//! matrix between them within L2). A tensor library writes and re-reads the `[P, hidden]` activations at every
//! step and so runs at memory speed; this runs at FMA speed (the shape of MoLDy's controlled models,
//! 12 → 1024 → 8). With one hidden layer in fp16 (AVX512-FP16, `half`) a register holds 32 candidates, for twice
//! the arithmetic per instruction. While a block's commands stay the same (one knot: a constant command over the
//! horizon), their share of the first layer is computed once, not every step.

use crate::isa::Avx512Fp16;
use crate::path::{fma, from_array, max_keep_nan, min_keep_nan, to_array, Aligned, Kernel, Lanes, SimdPath};
use crate::Activation;

#[cfg(target_arch = "x86_64")]
mod half;

/// Candidates per fp16 block.
const HALF_LANES: usize = 32;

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

/// The largest weight matrix between two hidden layers the kernel takes (in floats: 1 MiB, within a core's L2
/// cache, from which every block of candidates rereads it); wider layers are matrix products libtorch does well.
pub const MAX_MIDDLE_WEIGHTS: usize = 1 << 18;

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
pub struct FusedMlp {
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
    /// What the kernel runs on: `Half` exactly when the fp16 weights are packed.
    precision: Precision,
    x_min: Vec<f32>,
    x_max: Vec<f32>,
    u_min: Vec<f32>,
    u_max: Vec<f32>,
}

/// One member's first and output layers: `[nx + nu, hidden]` and `[hidden]`, `[last hidden, nx]` and `[nx]`
/// parameters, row-major as in a `Linear` stack.
pub type Layers<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32]);

/// One member's hidden layers after the first: `[inputs, outputs]` weights and `[outputs]` biases.
pub type Middle<'a> = Vec<(&'a [f32], &'a [f32])>;

/// The arithmetic a kernel runs in.
#[derive(Debug, Clone, Copy)]
pub enum Precision {
    /// f32 on a SIMD path.
    F32(SimdPath),
    /// fp16 products and hidden layer (states, normalization and output sums f32), on AVX512-FP16.
    Half(Avx512Fp16),
}

/// What `FusedMlp::new` needs to know of a model. `new` checks every length against `nx`, `nu` and `widths`, and
/// the bounds, so parts that disagree are an error, never an out-of-range index in the rollout.
pub struct FusedParts<'a> {
    pub nx: usize,
    pub nu: usize,
    /// Widths of the hidden layers (more than one: f32 only, each matrix between them within
    /// `MAX_MIDDLE_WEIGHTS`).
    pub widths: Vec<usize>,
    pub activation: Activation,
    pub delta: bool,
    pub precision: Precision,
    pub layers: Vec<Layers<'a>>,
    /// Per member, empty for one hidden layer.
    pub middle: Vec<Middle<'a>>,
    /// Per member: input offset and scale (nx + nu each), output offset and scale (nx each).
    pub normalization: Vec<[&'a [f64]; 4]>,
    pub x_bounds: (&'a [f64], &'a [f64]),
    pub u_bounds: (&'a [f64], &'a [f64]),
}

/// Why `FusedMlp::new` did not build a kernel.
#[derive(Debug, Clone, PartialEq)]
pub enum FusedError {
    /// A shape the kernel does not take (more states or commands than its registers hold, a matrix between hidden
    /// layers beyond its cache budget, fp16 with more than one hidden layer): another path must run the model.
    Unsupported(&'static str),
    /// The parts disagree: `what` holds `found` values where the shapes call for `expected`.
    Length { what: String, found: usize, expected: usize },
    /// A bound is NaN, or a lower bound above its upper one (`f32::clamp` would panic on it).
    Bounds { what: &'static str, index: usize, lo: f32, hi: f32 },
}

impl std::fmt::Display for FusedError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FusedError::Unsupported(why) => write!(f, "the fused rollout does not take {why}"),
            FusedError::Length { what, found, expected } => {
                write!(f, "fused rollout: {what} has {found} values, the shapes call for {expected}")
            }
            FusedError::Bounds { what, index, lo, hi } => {
                write!(f, "fused rollout: {what} bound {index} is [{lo}, {hi}], not an interval")
            }
        }
    }
}

impl std::error::Error for FusedError {}

/// `found` values of `what` where `expected` are needed.
fn length(what: impl FnOnce() -> String, found: usize, expected: usize) -> Result<(), FusedError> {
    if found == expected {
        Ok(())
    } else {
        Err(FusedError::Length { what: what(), found, expected })
    }
}

/// Every length of `parts` against its shapes, and its bounds; what `new` and the rollout index by.
fn check_parts(parts: &FusedParts) -> Result<(), FusedError> {
    let (nx, nu, widths) = (parts.nx, parts.nu, &parts.widths);
    let e = parts.layers.len();
    length(|| "the normalization (one entry per member)".into(), parts.normalization.len(), e)?;
    length(|| "the middle layers (one entry per member)".into(), parts.middle.len(), e)?;
    let (Some(&hidden), Some(&last)) = (widths.first(), widths.last()) else {
        return Err(FusedError::Unsupported("a network without a hidden layer"));
    };
    if widths.contains(&0) || nx == 0 {
        return Err(FusedError::Unsupported("a layer of width 0"));
    }
    let n_in = nx.saturating_add(nu);
    let mul = usize::saturating_mul;
    for (k, (&(w1, b1, w2, b2), (norm, middle))) in
        parts.layers.iter().zip(parts.normalization.iter().zip(&parts.middle)).enumerate()
    {
        length(|| format!("member {k}'s first weights"), w1.len(), mul(n_in, hidden))?;
        length(|| format!("member {k}'s first biases"), b1.len(), hidden)?;
        length(|| format!("member {k}'s output weights"), w2.len(), mul(last, nx))?;
        length(|| format!("member {k}'s output biases"), b2.len(), nx)?;
        length(|| format!("member {k}'s middle layers"), middle.len(), widths.len() - 1)?;
        for (l, (&(w, b), io)) in middle.iter().zip(widths.windows(2)).enumerate() {
            length(|| format!("member {k}'s middle layer {l} weights"), w.len(), mul(io[0], io[1]))?;
            length(|| format!("member {k}'s middle layer {l} biases"), b.len(), io[1])?;
        }
        let names = ["input offsets", "input scales", "output offsets", "output scales"];
        for (i, (v, name)) in norm.iter().zip(names).enumerate() {
            length(|| format!("member {k}'s {name}"), v.len(), if i < 2 { n_in } else { nx })?;
        }
    }
    for (what, (lo, hi), n) in [("state", parts.x_bounds, nx), ("command", parts.u_bounds, nu)] {
        length(|| format!("the {what} lower bounds"), lo.len(), n)?;
        length(|| format!("the {what} upper bounds"), hi.len(), n)?;
        for (index, (&lo, &hi)) in lo.iter().zip(hi).enumerate() {
            // As the kernel holds them: two f64 bounds apart may meet in f32, which still clamps.
            let (lo, hi) = (lo as f32, hi as f32);
            if lo.is_nan() || hi.is_nan() || lo > hi {
                return Err(FusedError::Bounds { what, index, lo, hi });
            }
        }
    }
    Ok(())
}

impl FusedMlp {
    /// Whether a model of `nx` states and `nu` commands fits the kernel's registers.
    pub fn fits(nx: usize, nu: usize) -> bool {
        pad(nx, &X_PADS).is_some() && pad(nu, &U_PADS).is_some()
    }

    /// Packs the parameters: [`FusedError::Unsupported`] when the shapes or hidden layers are not ones it takes,
    /// another error when the parts disagree with their shapes or the bounds are not intervals.
    pub fn new(parts: FusedParts) -> Result<Self, FusedError> {
        check_parts(&parts)?;
        let (nx, nu, widths) = (parts.nx, parts.nu, &parts.widths);
        let (hidden, last) = (widths[0], widths[widths.len() - 1]);
        if widths.len() > 1 && !matches!(parts.precision, Precision::F32(_)) {
            return Err(FusedError::Unsupported("more than one hidden layer in fp16"));
        }
        if !widths.windows(2).all(|w| w[0].saturating_mul(w[1].next_multiple_of(UNIT_TILE)) <= MAX_MIDDLE_WEIGHTS) {
            return Err(FusedError::Unsupported("a matrix between hidden layers beyond its cache budget"));
        }
        let (Some(x_pad), Some(u_pad)) = (pad(nx, &X_PADS), pad(nu, &U_PADS)) else {
            return Err(FusedError::Unsupported("more than 8 states or 8 commands"));
        };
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
                let half = match parts.precision {
                    Precision::Half(fp16) => Some(HalfWeights {
                        wx: f16_bits(fp16, &wx),
                        wu: f16_bits(fp16, &wu),
                        b1: f16_bits(fp16, b1),
                        w2: f16_bits(fp16, &pw2),
                    }),
                    Precision::F32(_) => None,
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
        Ok(Self {
            members,
            nx,
            nu,
            widths: widths.clone(),
            x_pad,
            u_pad,
            activation: parts.activation,
            delta: parts.delta,
            precision: parts.precision,
            x_min: f32s(parts.x_bounds.0),
            x_max: f32s(parts.x_bounds.1),
            u_min: f32s(parts.u_bounds.0),
            u_max: f32s(parts.u_bounds.1),
        })
    }

    /// The path the kernel runs on, as the bench tables name it.
    pub fn path_name(&self) -> &'static str {
        match self.precision {
            Precision::F32(path) => path.name(),
            Precision::Half(_) => "avx512fp16",
        }
    }

    /// Rolls every member's `p` candidates over `h` steps: `x0` is `[E, p, nx]`, `u` `[E, p, u_steps, nu]` with
    /// `u_steps` either `h` or 1 (one command held over the horizon); `out` receives `[E, p, h, nx]`, the states
    /// after each command, clamped to the state bounds. `threads` threads share the blocks; each block's result
    /// depends on nothing else, so neither does any member's.
    ///
    /// # Panics
    /// When the slices' lengths are not those above, or `u_steps` is neither `h` nor 1: the caller sizes them from
    /// the kernel's own shapes, so a mismatch is a bug in the caller, not bad input.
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
        let lanes = match self.precision {
            Precision::F32(path) => path.lanes(),
            Precision::Half(_) => HALF_LANES,
        };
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
        match self.precision {
            Precision::F32(path) => path.run(BlockF32 { k: self, m, b, out }),
            #[cfg(target_arch = "x86_64")]
            Precision::Half(token) => half::block(token, self, m, b, out),
            #[cfg(not(target_arch = "x86_64"))]
            Precision::Half(token) => unreachable!("no `Avx512Fp16` token ({token:?}) exists off x86_64"),
        }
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

/// fp16 bit patterns of `v`, rounded to nearest even.
fn f16_bits(token: Avx512Fp16, v: &[f32]) -> Vec<u16> {
    #[cfg(target_arch = "x86_64")]
    {
        half::f16_bits(token, v)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        unreachable!("no `Avx512Fp16` token ({token:?}) exists off x86_64 ({} values)", v.len())
    }
}

struct BlockF32<'a> {
    k: &'a FusedMlp,
    m: &'a Member,
    b: &'a Block<'a>,
    out: &'a mut [f32],
}

impl Kernel for BlockF32<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        macro_rules! go {
            ($x:literal, $u:literal) => {
                match self.k.activation {
                    Activation::Relu => block::<S, $x, $u, RELU>(s, self),
                    Activation::LeakyRelu => block::<S, $x, $u, LEAKY_RELU>(s, self),
                    Activation::Tanh => block::<S, $x, $u, TANH>(s, self),
                    Activation::Sigmoid => block::<S, $x, $u, SIGMOID>(s, self),
                }
            };
        }
        macro_rules! commands {
            ($x:literal) => {
                match self.k.u_pad {
                    1 => go!($x, 1),
                    2 => go!($x, 2),
                    4 => go!($x, 4),
                    _ => go!($x, 8),
                }
            };
        }
        match self.k.x_pad {
            2 => commands!(2),
            4 => commands!(4),
            _ => commands!(8),
        }
    }
}

/// Loads lane r from `value(first + min(r, rows − 1 − first))`: short blocks repeat their last row, whose
/// results are dropped.
#[inline(always)]
fn gather<S: Lanes>(s: S, first: usize, rows: usize, values: &[f32], stride: usize, at: usize) -> S::f32s {
    let mut lanes = [0.0f32; 16];
    for (r, l) in lanes.iter_mut().enumerate().take(S::F32_LANES) {
        *l = values[(first + r).min(rows - 1) * stride + at];
    }
    from_array(s, &lanes)
}

/// `(v − offset) / scale` for network input `i`.
#[inline(always)]
fn normalize<S: Lanes>(s: S, m: &Member, v: S::f32s, i: usize) -> S::f32s {
    s.div_f32s(s.sub_f32s(v, s.splat_f32s(m.in_offset[i])), s.splat_f32s(m.in_scale[i]))
}

/// Commands of the candidates `first..first + L` (clamped to the last row) at step `t`, clamped to the input
/// bounds and normalized.
#[inline(always)]
fn commands<S: Lanes, const U: usize>(
    s: S,
    k: &FusedMlp,
    m: &Member,
    b: &Block,
    first: usize,
    t: usize,
) -> [S::f32s; U] {
    let mut inp = [s.splat_f32s(0.0); U];
    let t = t.min(b.u_steps - 1);
    for (j, v) in inp.iter_mut().enumerate().take(k.nu) {
        let (lo, hi) = (k.u_min[j], k.u_max[j]);
        let mut lanes = [0.0f32; 16];
        for (r, l) in lanes.iter_mut().enumerate().take(S::F32_LANES) {
            *l = b.u[((first + r).min(b.rows - 1) * b.u_steps + t) * k.nu + j].clamp(lo, hi);
        }
        *v = normalize(s, m, from_array(s, &lanes), k.nx + j);
    }
    inp
}

/// The hidden unit's activation. NaN propagates as in libtorch.
#[inline(always)]
fn activate<S: Lanes, const ACT: u8>(s: S, v: S::f32s) -> S::f32s {
    match ACT {
        RELU => max_keep_nan(s, s.splat_f32s(0.0), v),
        LEAKY_RELU => max_keep_nan(s, s.mul_f32s(v, s.splat_f32s(crate::LEAKY_RELU_SLOPE)), v),
        TANH => crate::math::tanh(s, v),
        _ => crate::math::sigmoid(s, v),
    }
}

/// `G` consecutive first-layer units' outputs: each unit's fixed part `c` (bias and commands) plus its state
/// weights `wj` times the normalized states, activated. Two partial sums halve a unit's chain of dependent FMAs,
/// and the units run side by side so that one unit's activation (some twenty dependent steps for tanh) overlaps the
/// others' instead of stalling the core. Each unit's arithmetic is the same for every `G`.
#[inline(always)]
fn first_layer_units<S: Lanes, const X: usize, const ACT: u8, const G: usize>(
    s: S,
    c: &[S::f32s; G],
    wj: &[[f32; X]; G],
    inp: &[S::f32s; X],
) -> [S::f32s; G] {
    let (mut a, mut t) = (*c, [s.splat_f32s(0.0); G]);
    for i in (0..X).step_by(2) {
        for g in 0..G {
            a[g] = fma(s, inp[i], s.splat_f32s(wj[g][i]), a[g]);
            t[g] = fma(s, inp[i + 1], s.splat_f32s(wj[g][i + 1]), t[g]);
        }
    }
    for g in 0..G {
        a[g] = activate::<S, ACT>(s, s.add_f32s(a[g], t[g]));
    }
    a
}

/// A hidden layer after the first: `outputs` (padded to `UNIT_TILE`) from the previous layer's outputs `prev`,
/// with `w` `[prev][padded outputs]`. The padded units' outputs are never read.
#[inline(always)]
fn middle_layer<S: Lanes, const ACT: u8>(s: S, w: &[f32], bias: &[f32], prev: &[S::f32s], outputs: &mut [S::f32s]) {
    let padded = bias.len();
    assert!(padded.is_multiple_of(UNIT_TILE) && w.len() == prev.len() * padded && outputs.len() >= padded);
    for j in (0..padded).step_by(UNIT_TILE) {
        let mut acc = [s.splat_f32s(0.0); UNIT_TILE];
        for (a, &b) in acc.iter_mut().zip(&bias[j..j + UNIT_TILE]) {
            *a = s.splat_f32s(b);
        }
        // Row i's tile is tile `i · padded / UNIT_TILE + j / UNIT_TILE` of the matrix as whole tiles.
        let (tiles, _) = w.as_chunks::<UNIT_TILE>();
        let per_row = padded / UNIT_TILE;
        for (v, row) in prev.iter().zip(tiles.iter().skip(j / UNIT_TILE).step_by(per_row)) {
            for (a, &wq) in acc.iter_mut().zip(row) {
                *a = fma(s, *v, s.splat_f32s(wq), *a);
            }
        }
        for (o, a) in outputs[j..j + UNIT_TILE].iter_mut().zip(acc) {
            *o = activate::<S, ACT>(s, a);
        }
    }
}

/// The network's output for state `o` from its sum over hidden units, then the next state, clamped.
#[inline(always)]
fn next_state<S: Lanes>(s: S, k: &FusedMlp, m: &Member, x: S::f32s, sum: S::f32s, o: usize) -> S::f32s {
    let y = s.add_f32s(sum, s.splat_f32s(m.b2[o]));
    let y = fma(s, y, s.splat_f32s(m.out_scale[o]), s.splat_f32s(m.out_offset[o]));
    let next = if k.delta { s.add_f32s(x, y) } else { y };
    min_keep_nan(s, s.splat_f32s(k.x_max[o]), max_keep_nan(s, s.splat_f32s(k.x_min[o]), next))
}

/// One block of up to `L` candidates over the whole horizon (see `FusedMlp::rollout` for the layouts). The
/// arithmetic is the network's step followed by the state clamp, with sums in a different order.
#[inline(always)]
fn block<S: Lanes, const X: usize, const U: usize, const ACT: u8>(s: S, f: BlockF32) {
    let BlockF32 { k, m, b, out } = f;
    let (nx, rows, h) = (k.nx, b.rows, b.h);
    let zero = s.splat_f32s(0.0);
    let mut x = [zero; X];
    for (i, xi) in x.iter_mut().enumerate().take(nx) {
        *xi = gather(s, 0, rows, b.x0, nx, i);
    }
    let (wx, _) = m.wx.as_chunks::<X>();
    let (wu, _) = m.wu.as_chunks::<U>();
    let (w2, _) = m.w2.as_chunks::<X>();
    // The first layer's bias plus its command part, per hidden unit: recomputed only when the commands change.
    let mut fixed = Aligned::zeros(k.widths[0] * S::F32_LANES);
    let (fixed, _) = S::as_mut_simd_f32s(fixed.as_mut_slice());
    // A deeper network's layer outputs, `[width][L candidates]` (a few KiB: they stay in L1).
    let widest =
        if m.middle.is_empty() { 0 } else { k.widths.iter().map(|w| w.next_multiple_of(UNIT_TILE)).max().unwrap_or(0) };
    let mut layers = (Aligned::zeros(widest * S::F32_LANES), Aligned::zeros(widest * S::F32_LANES));
    // With 16 registers, one hidden layer runs in two passes over tiles of its units (`two_passes`).
    let mut tile = Aligned::zeros(if S::REGISTER_COUNT >= 32 { 0 } else { UNIT_PASS * S::F32_LANES });
    for t in 0..h {
        if t < b.u_steps {
            let inp = commands::<S, U>(s, k, m, b, 0, t);
            for ((c, wj), &bj) in fixed.iter_mut().zip(wu).zip(&m.b1) {
                let mut a = s.splat_f32s(bj);
                for i in 0..U {
                    a = fma(s, inp[i], s.splat_f32s(wj[i]), a);
                }
                *c = a;
            }
        }
        let mut inp = [zero; X];
        for i in 0..nx {
            inp[i] = normalize(s, m, x[i], i);
        }
        let mut acc = [zero; X];
        if m.middle.is_empty() {
            // One hidden layer: where 32 registers hold four units with the inputs and the output sums, each unit's
            // output goes straight into the sums; with 16, the units and the sums take turns in the registers.
            if S::REGISTER_COUNT >= 32 {
                one_layer::<S, X, ACT, 4>(s, fixed, wx, w2, &inp, &mut acc);
            } else {
                let (tile, _) = S::as_mut_simd_f32s(tile.as_mut_slice());
                two_passes::<S, X, ACT>(s, fixed, wx, w2, &inp, &mut acc, tile);
            }
        } else {
            let (mut cur, _) = S::as_mut_simd_f32s(layers.0.as_mut_slice());
            let (mut next, _) = S::as_mut_simd_f32s(layers.1.as_mut_slice());
            let (fg, f1) = fixed.as_chunks::<4>();
            let (wg, w1) = wx[..fixed.len()].as_chunks::<4>();
            let (vg, v1) = cur[..fixed.len()].as_chunks_mut::<4>();
            for ((c, wj), v) in fg.iter().zip(wg).zip(vg) {
                *v = first_layer_units::<S, X, ACT, 4>(s, c, wj, &inp);
            }
            for ((c, wj), v) in f1.iter().zip(w1).zip(v1) {
                [*v] = first_layer_units::<S, X, ACT, 1>(s, std::array::from_ref(c), std::array::from_ref(wj), &inp);
            }
            for ((w, bias), io) in m.middle.iter().zip(k.widths.windows(2)) {
                middle_layer::<S, ACT>(s, w, bias, &cur[..io[0]], next);
                std::mem::swap(&mut cur, &mut next);
            }
            let last = k.widths[k.widths.len() - 1];
            for (v, wo) in cur[..last].iter().zip(w2) {
                for o in 0..X {
                    acc[o] = fma(s, *v, s.splat_f32s(wo[o]), acc[o]);
                }
            }
        }
        for o in 0..nx {
            x[o] = next_state(s, k, m, x[o], acc[o], o);
            for (r, v) in to_array(s, x[o]).iter().take(rows.min(S::F32_LANES)).enumerate() {
                out[(r * h + t) * nx + o] = *v;
            }
        }
    }
}

/// Hidden units per tile of `two_passes`: their outputs for one block of candidates (4 KiB with 8 lanes) stay in
/// L1 between the passes.
const UNIT_PASS: usize = 128;

/// One hidden layer for a path of 16 registers, a tile of `UNIT_PASS` units at a time: first the units' outputs,
/// six at a time with the normalized states in registers (one chain of FMAs each), into `tile`; then their share
/// of the output sums `acc`, which hold the registers alone. Each pass keeps what it reuses in registers, where
/// one pass would spill the inputs or the sums at every unit.
#[inline(always)]
fn two_passes<S: Lanes, const X: usize, const ACT: u8>(
    s: S,
    fixed: &[S::f32s],
    wx: &[[f32; X]],
    w2: &[[f32; X]],
    inp: &[S::f32s; X],
    acc: &mut [S::f32s; X],
    tile: &mut [S::f32s],
) {
    const G: usize = 6;
    for ((fixed, wx), w2) in fixed.chunks(UNIT_PASS).zip(wx.chunks(UNIT_PASS)).zip(w2.chunks(UNIT_PASS)) {
        let tile = &mut tile[..fixed.len()];
        let (cg, c1) = fixed.as_chunks::<G>();
        let (wg, w1) = wx[..fixed.len()].as_chunks::<G>();
        let (tg, t1) = tile.as_chunks_mut::<G>();
        for ((c, w), t) in cg.iter().zip(wg).zip(tg) {
            *t = pre_activations::<S, X, G>(s, c, w, inp);
        }
        for ((c, w), t) in c1.iter().zip(w1).zip(t1) {
            [*t] = pre_activations::<S, X, 1>(s, std::array::from_ref(c), std::array::from_ref(w), inp);
        }
        for v in tile.iter_mut() {
            *v = activate::<S, ACT>(s, *v);
        }
        for (h, wo) in tile.iter().zip(w2) {
            for o in 0..X {
                acc[o] = fma(s, *h, s.splat_f32s(wo[o]), acc[o]);
            }
        }
    }
}

/// `G` consecutive first-layer units' sums before the activation: each unit's fixed part `c` plus its state
/// weights `w` times the normalized states, one chain of FMAs per unit.
#[inline(always)]
fn pre_activations<S: Lanes, const X: usize, const G: usize>(
    s: S,
    c: &[S::f32s; G],
    w: &[[f32; X]; G],
    inp: &[S::f32s; X],
) -> [S::f32s; G] {
    let mut a = *c;
    for i in 0..X {
        for g in 0..G {
            a[g] = fma(s, inp[i], s.splat_f32s(w[g][i]), a[g]);
        }
    }
    a
}

/// One hidden layer's units, `G` at a time, straight into the output sums `acc`.
#[inline(always)]
fn one_layer<S: Lanes, const X: usize, const ACT: u8, const G: usize>(
    s: S,
    fixed: &[S::f32s],
    wx: &[[f32; X]],
    w2: &[[f32; X]],
    inp: &[S::f32s; X],
    acc: &mut [S::f32s; X],
) {
    let (fg, f1) = fixed.as_chunks::<G>();
    let (wg, w1) = wx[..fixed.len()].as_chunks::<G>();
    let (og, o1) = w2[..fixed.len()].as_chunks::<G>();
    for ((c, wj), wo) in fg.iter().zip(wg).zip(og) {
        let hv = first_layer_units::<S, X, ACT, G>(s, c, wj, inp);
        for (hv, wo) in hv.iter().zip(wo) {
            for o in 0..X {
                acc[o] = fma(s, *hv, s.splat_f32s(wo[o]), acc[o]);
            }
        }
    }
    for ((c, wj), wo) in f1.iter().zip(w1).zip(o1) {
        let [hv] = first_layer_units::<S, X, ACT, 1>(s, std::array::from_ref(c), std::array::from_ref(wj), inp);
        for o in 0..X {
            acc[o] = fma(s, hv, s.splat_f32s(wo[o]), acc[o]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{act, Lcg};

    /// A model's parameters, one member per entry: layers `[in, out]` row-major with biases.
    struct Model {
        nx: usize,
        nu: usize,
        widths: Vec<usize>,
        activation: Activation,
        delta: bool,
        /// Per member, per layer (first, middle…, output).
        layers: Vec<Vec<(Vec<f32>, Vec<f32>)>>,
        norm: Vec<[Vec<f64>; 4]>,
        bounds: [Vec<f64>; 4],
    }

    impl Model {
        fn random(nx: usize, nu: usize, widths: &[usize], activation: Activation, delta: bool, e: usize) -> Model {
            let mut rng = Lcg(nx as u64 * 31 + widths[0] as u64);
            let mut sizes = vec![nx + nu];
            sizes.extend(widths);
            sizes.push(nx);
            let layers = (0..e)
                .map(|_| {
                    sizes
                        .windows(2)
                        .map(|io| (rng.vec(io[0] * io[1], 1.5 / (io[0] as f32).sqrt()), rng.vec(io[1], 0.2)))
                        .collect()
                })
                .collect();
            let f64s = |v: Vec<f32>| v.into_iter().map(|x| x as f64).collect::<Vec<f64>>();
            let norm = (0..e)
                .map(|_| {
                    [
                        f64s(rng.vec(nx + nu, 0.1)),
                        (0..nx + nu).map(|_| 0.8 + 0.3 * rng.next() as f64).collect(),
                        f64s(rng.vec(nx, 0.01)),
                        (0..nx).map(|_| 0.1 + 0.05 * rng.next() as f64).collect(),
                    ]
                })
                .collect();
            let bounds = [vec![-1.5; nx], vec![1.5; nx], vec![-0.8; nu], vec![0.9; nu]];
            Model { nx, nu, widths: widths.to_vec(), activation, delta, layers, norm, bounds }
        }

        fn kernel(&self, precision: Precision) -> Option<FusedMlp> {
            self.parts(precision, |p| FusedMlp::new(p).ok())
        }

        /// The kernel's parts of this model, handed to `f`.
        fn parts<'a, R>(&'a self, precision: Precision, f: impl FnOnce(FusedParts<'a>) -> R) -> R {
            let n = self.widths.len() + 1;
            f(FusedParts {
                nx: self.nx,
                nu: self.nu,
                widths: self.widths.clone(),
                activation: self.activation,
                delta: self.delta,
                precision,
                layers: self
                    .layers
                    .iter()
                    .map(|l| (&l[0].0[..], &l[0].1[..], &l[n - 1].0[..], &l[n - 1].1[..]))
                    .collect(),
                middle: self
                    .layers
                    .iter()
                    .map(|l| l[1..n - 1].iter().map(|(w, b)| (&w[..], &b[..])).collect())
                    .collect(),
                normalization: self.norm.iter().map(|n| [&n[0][..], &n[1][..], &n[2][..], &n[3][..]]).collect(),
                x_bounds: (&self.bounds[0], &self.bounds[1]),
                u_bounds: (&self.bounds[2], &self.bounds[3]),
            })
        }

        /// One step of member `m` in f64: clamp the command, normalize, the layers, denormalize, clamp the state.
        fn step(&self, m: usize, x: &[f64], u: &[f64]) -> Vec<f64> {
            let (nx, nu) = (self.nx, self.nu);
            let norm = &self.norm[m];
            let mut v: Vec<f64> = (0..nx + nu)
                .map(|i| {
                    let raw =
                        if i < nx { x[i] } else { u[i - nx].clamp(self.bounds[2][i - nx], self.bounds[3][i - nx]) };
                    (raw - norm[0][i]) / norm[1][i]
                })
                .collect();
            let layers = &self.layers[m];
            for (l, (w, b)) in layers.iter().enumerate() {
                let outs = b.len();
                let mut next: Vec<f64> = (0..outs)
                    .map(|j| b[j] as f64 + v.iter().enumerate().map(|(i, vi)| vi * w[i * outs + j] as f64).sum::<f64>())
                    .collect();
                if l + 1 < layers.len() {
                    next.iter_mut().for_each(|y| *y = act(self.activation, *y));
                }
                v = next;
            }
            (0..nx)
                .map(|o| {
                    let y = v[o] * norm[3][o] + norm[2][o];
                    let next = if self.delta { x[o] + y } else { y };
                    next.clamp(self.bounds[0][o], self.bounds[1][o])
                })
                .collect()
        }
    }

    /// The worst difference between the kernel's rollout and the f64 steps, and the largest move of any state.
    fn compare(model: &Model, kernel: &FusedMlp, p: usize, h: usize, held: bool, threads: usize) -> (f64, f64) {
        let (nx, nu, e) = (model.nx, model.nu, model.layers.len());
        let mut rng = Lcg(99);
        let x0 = rng.vec(e * p * nx, 1.0);
        let u_steps = if held { 1 } else { h };
        let u = rng.vec(e * p * u_steps * nu, 1.2);
        let mut out = vec![f32::NAN; e * p * h * nx];
        kernel.rollout(&x0, &u, p, h, u_steps, &mut out, threads);
        let (mut worst, mut moved) = (0.0f64, 0.0f64);
        for m in 0..e {
            for c in 0..p {
                let first = m * p + c;
                let mut x: Vec<f64> = x0[first * nx..(first + 1) * nx].iter().map(|&v| v as f64).collect();
                for t in 0..h {
                    let tu = if held { 0 } else { t };
                    let uc: Vec<f64> = (0..nu).map(|j| u[(first * u_steps + tu) * nu + j] as f64).collect();
                    let next = model.step(m, &x, &uc);
                    for o in 0..nx {
                        let got = out[((first * h) + t) * nx + o] as f64;
                        worst = worst.max((got - next[o]).abs());
                        if t == 0 {
                            moved = moved.max((next[o] - x[o]).abs());
                        }
                    }
                    x = next;
                }
            }
        }
        (worst, moved)
    }

    #[test]
    fn the_rollout_matches_f64_steps_on_every_path_shape_and_activation() {
        let cases: &[(usize, usize, Activation, bool, &[usize])] = &[
            (8, 4, Activation::Relu, true, &[48]),
            (2, 1, Activation::LeakyRelu, false, &[37]),
            (5, 2, Activation::Relu, false, &[48]),
            (8, 4, Activation::Tanh, true, &[48]),
            (3, 2, Activation::Sigmoid, false, &[21]),
            (8, 8, Activation::Tanh, true, &[40, 37]),
            (2, 1, Activation::Sigmoid, true, &[24, 16, 32]),
            (4, 3, Activation::LeakyRelu, false, &[32, 20]),
        ];
        for path in crate::testing::paths("rollout::the_rollout_matches_f64_steps") {
            for &(nx, nu, a, delta, widths) in cases {
                let model = Model::random(nx, nu, widths, a, delta, 2);
                let kernel = model.kernel(Precision::F32(path)).expect("the kernel takes the shape");
                assert_eq!(kernel.path_name(), path.name());
                // 37 candidates leave a short last block on every lane width.
                for held in [false, true] {
                    for threads in [1, 3] {
                        let (worst, moved) = compare(&model, &kernel, 37, 6, held, threads);
                        let what = format!("{path} {nx}+{nu} {widths:?} {a:?} held {held}");
                        assert!(worst < 2e-5, "{what}: differs from f64 by {worst}");
                        assert!(moved > 0.01, "{what}: the states do not move ({moved})");
                    }
                }
            }
        }
    }

    #[test]
    fn the_fp16_rollout_stays_close_to_f64() {
        let Some(token) = crate::isa::testing::avx512_fp16_or_skip("rollout::the_fp16_rollout_stays_close_to_f64")
        else {
            return;
        };
        for a in [Activation::Relu, Activation::LeakyRelu, Activation::Tanh, Activation::Sigmoid] {
            let model = Model::random(8, 4, &[256], a, true, 2);
            let kernel = model.kernel(Precision::Half(token)).expect("fp16 takes one hidden layer");
            for held in [false, true] {
                let (worst, moved) = compare(&model, &kernel, 70, 5, held, 2);
                assert!(worst > 0.0 && worst < 0.02 * moved, "{a:?}: fp16 error {worst} for a first step of {moved}");
            }
        }
    }

    #[test]
    fn parts_that_disagree_with_their_shapes_are_errors_not_panics() {
        let precision = Precision::F32(SimdPath::best());
        let model = Model::random(3, 2, &[16, 8], Activation::Tanh, true, 2);
        let short = vec![1.0f64; 4];
        let none: Vec<f64> = Vec::new();
        let weights = vec![0.5f32; 5 * 16 + 1];
        let (nan, high) = (vec![f64::NAN, 0.0], vec![2.0, -1.0]);
        let length =
            |what: &str, found: usize, expected: usize| Err(FusedError::Length { what: what.into(), found, expected });
        fn edited<'a>(
            model: &'a Model,
            precision: Precision,
            edit: impl FnOnce(&mut FusedParts<'a>),
        ) -> Result<(), FusedError> {
            model.parts(precision, |mut p| {
                edit(&mut p);
                FusedMlp::new(p).map(|_| ())
            })
        }
        macro_rules! build {
            ($edit:expr) => {
                edited(&model, precision, $edit)
            };
        }
        assert_eq!(build!(|_| {}), Ok(()));
        // A normalizer one entry short (the input scales of member 1: 4 values for 3 states and 2 commands).
        assert_eq!(build!(|p| p.normalization[1][1] = &short), length("member 1's input scales", 4, 5));
        assert_eq!(build!(|p| p.u_bounds = (&none, &none)), length("the command lower bounds", 0, 2));
        assert_eq!(build!(|p| p.x_bounds.1 = &short), length("the state upper bounds", 4, 3));
        // A first layer one column wider than the states and commands.
        assert_eq!(build!(|p| p.layers[0].0 = &weights), length("member 0's first weights", 81, 80));
        assert_eq!(build!(|p| p.layers[1].3 = &[0.0; 2]), length("member 1's output biases", 2, 3));
        assert_eq!(build!(|p| p.middle[0][0].1 = &[0.0; 7]), length("member 0's middle layer 0 biases", 7, 8));
        assert_eq!(build!(|p| p.middle[1].clear()), length("member 1's middle layers", 0, 1));
        assert_eq!(
            build!(|p| p.normalization.pop().map(drop).unwrap_or(())),
            length("the normalization (one entry per member)", 1, 2)
        );
        let bounds = |index, lo, hi| Err(FusedError::Bounds { what: "command", index, lo, hi });
        assert!(matches!(build!(|p| p.u_bounds.0 = &nan), Err(FusedError::Bounds { what: "command", index: 0, .. })));
        assert_eq!(build!(|p| p.u_bounds.0 = &high), bounds(0, 2.0, 0.9));
        assert_eq!(build!(|p| p.widths = vec![]), Err(FusedError::Unsupported("a network without a hidden layer")));
        assert_eq!(build!(|p| p.widths = vec![16, 0]), Err(FusedError::Unsupported("a layer of width 0")));
        // The messages name what is wrong.
        let why = build!(|p| p.normalization[1][1] = &short).unwrap_err().to_string();
        assert_eq!(why, "fused rollout: member 1's input scales has 4 values, the shapes call for 5");
    }

    #[test]
    fn shapes_beyond_the_registers_are_refused() {
        let path = SimdPath::best();
        assert!(!FusedMlp::fits(9, 1) && !FusedMlp::fits(2, 9) && FusedMlp::fits(8, 8));
        let wide = Model::random(2, 1, &[256, 1025], Activation::Relu, true, 1);
        assert!(256 * 1025usize.next_multiple_of(UNIT_TILE) > MAX_MIDDLE_WEIGHTS);
        assert!(wide.kernel(Precision::F32(path)).is_none());
        let nine = Model::random(9, 1, &[8], Activation::Relu, true, 1);
        assert!(nine.kernel(Precision::F32(path)).is_none());
        if let Some(token) = crate::isa::Avx512Fp16::detect() {
            let deep = Model::random(2, 1, &[16, 16], Activation::Relu, true, 1);
            assert!(deep.kernel(Precision::Half(token)).is_none(), "fp16 takes one hidden layer only");
        }
    }
}
