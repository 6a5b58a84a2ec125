//! The fused learned-model rollout for feed-forward networks (ReLU, leaky ReLU, tanh, sigmoid): each block of
//! candidates (one register's lanes: 16 on AVX-512, 8 on AVX2, 4 on NEON and the portable path) runs the whole
//! horizon in the core, its hidden values in registers (one hidden layer), or a panel of blocks runs it together,
//! its layer values in L1 and register tiles over its blocks and units (more layers, any width to [`MAX_WIDTH`]:
//! `deep`). A tensor library writes and re-reads the `[P, hidden]` activations at every step and so runs at memory
//! speed; this runs at FMA speed (the shape of MoLDy's controlled models, 12 → 1024 → 8). With one hidden layer in
//! fp16 (AVX512-FP16, `half`) a register holds 32 candidates, for twice the arithmetic per instruction. While a
//! block's commands stay the same (one knot: a constant command over the horizon), their share of the first layer is
//! computed once, not every step.

use crate::isa::Avx512Fp16;
use crate::path::{fma, from_array, max_keep_nan, min_keep_nan, to_array, Aligned, Kernel, Lanes, SimdPath};
use crate::Activation;

mod deep;
#[cfg(target_arch = "x86_64")]
mod half;
#[cfg(test)]
mod tests;

pub use deep::MAX_WIDTH;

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

/// One member's parameters and normalization, as the kernel reads them.
#[derive(Debug, Clone)]
struct Member {
    /// `[hidden][x_pad]`: the state weights of each hidden unit, zero-padded.
    wx: Vec<f32>,
    /// `[hidden][u_pad]`: the command weights of each hidden unit, zero-padded.
    wu: Vec<f32>,
    b1: Vec<f32>,
    /// The hidden layers after the first, packed for the path's register tile (`deep::pack`): weights and biases.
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
    /// Output units of the deep kernel's register tile, which its middle matrices are packed for.
    units: usize,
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
    /// Widths of the hidden layers (more than one: f32 only, each at most `MAX_WIDTH`).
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
    /// A shape the kernel does not take (more states or commands than its registers hold, a hidden layer of a deeper
    /// network wider than `MAX_WIDTH`, fp16 with more than one hidden layer): another path must run the model.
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
        let units = match parts.precision {
            Precision::F32(path) => deep::units(path),
            Precision::Half(_) if widths.len() > 1 => {
                return Err(FusedError::Unsupported("more than one hidden layer in fp16"))
            }
            Precision::Half(_) => 1,
        };
        if widths.len() > 1 && widths.iter().any(|&w| w > MAX_WIDTH) {
            return Err(FusedError::Unsupported("a hidden layer of a deeper network wider than MAX_WIDTH"));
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
                let middle =
                    middle.iter().zip(widths).map(|(&(w, b), &inputs)| deep::pack(w, b, inputs, units)).collect();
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
            units,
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
        // (member, first row, output rows) for every block, or panel of blocks, in memory order.
        let (lanes, per_item) = match self.precision {
            Precision::F32(path) if self.widths.len() > 1 => (path.lanes(), deep::panel_blocks(path, &self.widths)),
            Precision::F32(path) => (path.lanes(), 1),
            Precision::Half(_) => (HALF_LANES, 1),
        };
        // A member's blocks in items as even as `per_item` allows: 25 blocks in panels of at most 12 are 9, 8, 8.
        let blocks = p.div_ceil(lanes);
        let n_items = blocks.div_ceil(per_item);
        let mut items: Vec<(usize, usize, &mut [f32])> = Vec::new();
        for (m, mut rest) in out.chunks_mut(p * h * nx).enumerate() {
            let mut row = 0;
            for q in 0..n_items {
                let rows = ((blocks / n_items + usize::from(q < blocks % n_items)) * lanes).min(p - row);
                let (item_out, tail) = rest.split_at_mut(rows * h * nx);
                items.push((m, row, item_out));
                (rest, row) = (tail, row + rows);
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
            Precision::F32(path) if !m.middle.is_empty() => deep::panel(path, self, m, b, out),
            Precision::F32(path) => path.run(BlockF32 { k: self, m, b, out }),
            #[cfg(target_arch = "x86_64")]
            Precision::Half(token) => half::block(token, self, m, b, out),
            #[cfg(not(target_arch = "x86_64"))]
            Precision::Half(token) => unreachable!("no `Avx512Fp16` token ({token:?}) exists off x86_64"),
        }
    }
}

/// One block's (or deep panel's) inputs: `rows` candidates' first states `[rows, nx]` and commands
/// `[rows, u_steps, nu]`.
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

/// The network's output for state `o` from its sum over hidden units, then the next state, clamped.
#[inline(always)]
fn next_state<S: Lanes>(s: S, k: &FusedMlp, m: &Member, x: S::f32s, sum: S::f32s, o: usize) -> S::f32s {
    let y = s.add_f32s(sum, s.splat_f32s(m.b2[o]));
    let y = fma(s, y, s.splat_f32s(m.out_scale[o]), s.splat_f32s(m.out_offset[o]));
    let next = if k.delta { s.add_f32s(x, y) } else { y };
    min_keep_nan(s, s.splat_f32s(k.x_max[o]), max_keep_nan(s, s.splat_f32s(k.x_min[o]), next))
}

/// One block of up to `L` candidates of a network of one hidden layer over the whole horizon (see
/// `FusedMlp::rollout` for the layouts). The arithmetic is the network's step followed by the state clamp, with sums
/// in a different order.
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
        // Where 32 registers hold four units with the inputs and the output sums, each unit's output goes straight
        // into the sums; with 16, the units and the sums take turns in the registers.
        if S::REGISTER_COUNT >= 32 {
            one_layer::<S, X, ACT, 4>(s, fixed, wx, w2, &inp, &mut acc);
        } else {
            let (tile, _) = S::as_mut_simd_f32s(tile.as_mut_slice());
            two_passes::<S, X, ACT>(s, fixed, wx, w2, &inp, &mut acc, tile);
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
