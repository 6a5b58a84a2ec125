//! The fused rollout for networks of more than one hidden layer, any width up to [`MAX_WIDTH`].
//!
//! A panel of candidate blocks (one register of candidates each) runs the horizon together, a layer at a time. In
//! a middle layer a register tile of `TB` blocks × `TU` units serves each broadcast weight to `TB` FMAs and each
//! loaded activation to `TU`: the tile of BLAS's microkernels (2 × 6 on 16 registers, 3 × 8 on 32). The matrices
//! between hidden layers are packed for that tile, `[output tile][input][TU]`, so that it reads its weights in one
//! forward stream, from L2 or L3 for wide layers, once per panel and step; the panel is as many tiles as keep its
//! layer values, `[unit][block]` registers, in L1 (one for wide layers). Activations run in passes of their own over
//! those values.
//!
//! Each layer is its own dispatch onto the path, so the middle layers, which are most of the work, are compiled
//! once per activation and tile rather than once per padded state and command width too.

use super::{activate, commands, gather, next_state, normalize, pre_activations, Block, FusedMlp, Member};
use super::{LEAKY_RELU, RELU, SIGMOID, TANH};
use crate::path::{fma, to_array, Aligned, Kernel, Lanes, SimdPath};
use crate::Activation;

/// The widest hidden layer the deep kernel takes. MoLDy's search spaces go to 1024; up to this width one register
/// tile's layer values (3 × 2048 units × 3 registers of 64 bytes on AVX-512: 1.2 MiB) stay within a recent core's
/// L2; beyond it they would spill to L3, where a library's blocked matrix product does better.
pub const MAX_WIDTH: usize = 2048;

/// The register tile (candidate blocks × output units) on a path of 16 registers: 12 sums, 2 activations and the
/// broadcast weight.
const NARROW: (usize, usize) = (2, 6);
/// … and on a path of 32: 24 sums, 3 activations and the weight.
const WIDE: (usize, usize) = (3, 8);

/// The register tile on a path of `registers` registers.
pub(super) const fn register_tile(registers: usize) -> (usize, usize) {
    if registers >= 32 {
        WIDE
    } else {
        NARROW
    }
}

/// Most candidate blocks in one panel; fewer when the layers are wide (`panel_blocks`).
const MAX_PANEL: usize = 8;

/// Bytes of a panel's layer values (two layers and the first layer's fixed part) meant to stay in a core's L1
/// (32 to 48 KiB). Panels whose values sat in L2, so that each weight served more blocks, ran slower than those of
/// one register tile, whose values stay in L1 while the weights stream in from L2 or L3: a tile reads a weight for
/// every `TB` FMAs, which those caches sustain, but an activation for every `TU`.
const PANEL_BUDGET: usize = 48 << 10;

/// Output units of a register tile on `path`: what the middle matrices are packed for.
pub(super) fn units(path: SimdPath) -> usize {
    register_tile(path.registers()).1
}

/// Candidate blocks per panel for `widths` on `path`: as many whole register tiles as keep the panel's layer
/// values within `PANEL_BUDGET` (at least one tile, at most `MAX_PANEL` blocks).
pub(super) fn panel_blocks(path: SimdPath, widths: &[usize]) -> usize {
    let (tb, tu) = register_tile(path.registers());
    let widest = widths.iter().map(|w| w.next_multiple_of(tu)).max().unwrap_or(1);
    let per_block = 3 * widest * path.lanes() * std::mem::size_of::<f32>();
    let fit = (PANEL_BUDGET / per_block).min(MAX_PANEL);
    (fit - fit % tb).max(tb)
}

/// A middle layer's `[inputs, outputs]` weights and `[outputs]` biases packed for tiles of `units` outputs:
/// `[tile][input][units]` weights and the biases, both zero-padded to whole tiles.
pub(super) fn pack(w: &[f32], b: &[f32], inputs: usize, units: usize) -> (Vec<f32>, Vec<f32>) {
    let outputs = b.len();
    let padded = outputs.next_multiple_of(units);
    let mut pw = vec![0.0; inputs * padded];
    for (tile, dst) in pw.chunks_mut(inputs * units).enumerate() {
        let first = tile * units;
        let n = units.min(outputs - first);
        for (row, src) in dst.chunks_mut(units).zip(w.chunks(outputs)) {
            row[..n].copy_from_slice(&src[first..first + n]);
        }
    }
    let mut pb = vec![0.0; padded];
    pb[..outputs].copy_from_slice(b);
    (pw, pb)
}

/// One panel of candidates (`b.rows`, up to `panel_blocks` blocks) over the horizon; `out` as in
/// `FusedMlp::rollout`.
pub(super) fn panel(path: SimdPath, k: &FusedMlp, m: &Member, b: &Block, out: &mut [f32]) {
    let lanes = path.lanes();
    let nb = b.rows.div_ceil(lanes);
    let widest = k.widths.iter().map(|w| w.next_multiple_of(k.units)).max().unwrap_or(0);
    let mut p = Buffers {
        state: Aligned::zeros(nb * k.x_pad * lanes),
        fixed: Aligned::zeros(nb * k.widths[0] * lanes),
        cur: Aligned::zeros(widest * nb * lanes),
        next: Aligned::zeros(widest * nb * lanes),
    };
    path.run(Start { k, b, state: p.state.as_mut_slice() });
    for t in 0..b.h {
        path.run(First { k, m, b, t, nb, p: &mut p });
        for ((w, bias), io) in m.middle.iter().zip(k.widths.windows(2)) {
            let (inputs, prev, next) = (io[0], p.cur.as_slice(), p.next.as_mut_slice());
            path.run(Middle { activation: k.activation, w, bias, inputs, nb, prev, next });
            std::mem::swap(&mut p.cur, &mut p.next);
        }
        path.run(Output { k, m, b, t, nb, p: &mut p, out: &mut *out });
    }
}

/// A panel's values between its layers' dispatches, each a whole number of registers.
struct Buffers {
    /// `[block][padded state][lane]`: the candidates' states.
    state: Aligned,
    /// `[block][first-layer unit][lane]`: the first layer's bias plus its command part, recomputed only when the
    /// commands change.
    fixed: Aligned,
    /// `[unit][block][lane]`: the last layer computed, and the next.
    cur: Aligned,
    next: Aligned,
}

/// Loads the panel's first states.
struct Start<'a> {
    k: &'a FusedMlp,
    b: &'a Block<'a>,
    state: &'a mut [f32],
}

impl Kernel for Start<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let (nx, x_pad, rows) = (self.k.nx, self.k.x_pad, self.b.rows);
        let (state, _) = S::as_mut_simd_f32s(self.state);
        for (j, x) in state.chunks_exact_mut(x_pad).enumerate() {
            for (i, xi) in x.iter_mut().enumerate().take(nx) {
                *xi = gather(s, j * S::F32_LANES, rows, self.b.x0, nx, i);
            }
        }
    }
}

/// The first hidden layer of step `t` for every block of the panel, into `cur`.
struct First<'a> {
    k: &'a FusedMlp,
    m: &'a Member,
    b: &'a Block<'a>,
    t: usize,
    nb: usize,
    p: &'a mut Buffers,
}

impl Kernel for First<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        macro_rules! go {
            ($x:literal, $u:literal) => {
                match self.k.activation {
                    Activation::Relu => first::<S, $x, $u, RELU>(s, self),
                    Activation::LeakyRelu => first::<S, $x, $u, LEAKY_RELU>(s, self),
                    Activation::Tanh => first::<S, $x, $u, TANH>(s, self),
                    Activation::Sigmoid => first::<S, $x, $u, SIGMOID>(s, self),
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

#[inline(always)]
fn first<S: Lanes, const X: usize, const U: usize, const ACT: u8>(s: S, f: First) {
    let First { k, m, b, t, nb, p } = f;
    let (nx, w0, lanes) = (k.nx, k.widths[0], S::F32_LANES);
    let (wx, _) = m.wx.as_chunks::<X>();
    let (wu, _) = m.wu.as_chunks::<U>();
    let (fixed, _) = S::as_mut_simd_f32s(p.fixed.as_mut_slice());
    let (state, _) = S::as_simd_f32s(p.state.as_slice());
    let (cur, _) = S::as_mut_simd_f32s(p.cur.as_mut_slice());
    for (j, (fixed, x)) in fixed.chunks_exact_mut(w0).zip(state.chunks_exact(X)).enumerate() {
        if t < b.u_steps {
            let inp = commands::<S, U>(s, k, m, b, j * lanes, t);
            for ((c, wj), &bj) in fixed.iter_mut().zip(wu).zip(&m.b1) {
                let mut a = s.splat_f32s(bj);
                for i in 0..U {
                    a = fma(s, inp[i], s.splat_f32s(wj[i]), a);
                }
                *c = a;
            }
        }
        let mut inp = [s.splat_f32s(0.0); X];
        for i in 0..nx {
            inp[i] = normalize(s, m, x[i], i);
        }
        // Unit q of block j goes to cur[q · nb + j], six units side by side (one chain of FMAs each).
        let (fg, f1) = fixed.as_chunks::<G>();
        let (wg, w1) = wx[..w0].as_chunks::<G>();
        for (q, (c, wq)) in fg.iter().zip(wg).enumerate() {
            for (g, v) in pre_activations::<S, X, G>(s, c, wq, &inp).into_iter().enumerate() {
                cur[(G * q + g) * nb + j] = v;
            }
        }
        for (q, (c, wq)) in f1.iter().zip(w1).enumerate() {
            let [v] = pre_activations::<S, X, 1>(s, std::array::from_ref(c), std::array::from_ref(wq), &inp);
            cur[(G * fg.len() + q) * nb + j] = v;
        }
    }
    activate_all::<S, ACT>(s, &mut cur[..w0 * nb]);
}

/// Units of the first layer computed side by side: their sums, the states and the broadcast weight take 15 of 16
/// registers.
const G: usize = 6;

/// The activation over values already in L1, in a pass of its own: its iterations are independent, so the core
/// overlaps one's long chain (some twenty dependent steps for tanh) with the next ones', where activating a
/// register tile in place would leave the tile's sums, the chains' temporaries and the spills to share 16
/// registers.
#[inline(always)]
fn activate_all<S: Lanes, const ACT: u8>(s: S, values: &mut [S::f32s]) {
    for v in values {
        *v = activate::<S, ACT>(s, *v);
    }
}

/// A hidden layer after the first: `prev` (`[inputs][nb]` registers) through `w` and `bias` (packed by `pack`)
/// into `next` (`[padded outputs][nb]`). The padded units' values are never read.
struct Middle<'a> {
    activation: Activation,
    w: &'a [f32],
    bias: &'a [f32],
    inputs: usize,
    nb: usize,
    prev: &'a [f32],
    next: &'a mut [f32],
}

impl Kernel for Middle<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        macro_rules! go {
            ($tile:expr) => {
                match self.activation {
                    Activation::Relu => middle::<S, RELU, { $tile.0 }, { $tile.1 }>(s, self),
                    Activation::LeakyRelu => middle::<S, LEAKY_RELU, { $tile.0 }, { $tile.1 }>(s, self),
                    Activation::Tanh => middle::<S, TANH, { $tile.0 }, { $tile.1 }>(s, self),
                    Activation::Sigmoid => middle::<S, SIGMOID, { $tile.0 }, { $tile.1 }>(s, self),
                }
            };
        }
        if S::REGISTER_COUNT >= 32 {
            go!(WIDE)
        } else {
            go!(NARROW)
        }
    }
}

/// `Middle` with tiles of up to `TB` blocks × `TU` units: every output tile, over the panel's blocks in tiles as
/// even as `TB` allows (5 blocks in tiles of 3 are 3 and 2), whose weights come from L1 after the first.
#[inline(always)]
fn middle<S: Lanes, const ACT: u8, const TB: usize, const TU: usize>(s: S, f: Middle) {
    let Middle { w, bias, inputs, nb, prev, next, .. } = f;
    let (prev, _) = S::as_simd_f32s(prev);
    let (next, _) = S::as_mut_simd_f32s(next);
    let (weights, _) = w.as_chunks::<TU>();
    let (biases, _) = bias.as_chunks::<TU>();
    let prev = &prev[..inputs * nb];
    let tiles = nb.div_ceil(TB);
    for ((wt, bt), out) in weights.chunks_exact(inputs).zip(biases).zip(next.chunks_exact_mut(TU * nb)) {
        let mut b0 = 0;
        for q in 0..tiles {
            let n = nb / tiles + usize::from(q < nb % tiles);
            // Tiles of 3 only where TB is 3: n ≤ TB.
            match n {
                1 => tile::<S, 1, TU>(s, wt, bt, prev, nb, b0, out),
                2 => tile::<S, 2, TU>(s, wt, bt, prev, nb, b0, out),
                _ => tile::<S, TB, TU>(s, wt, bt, prev, nb, b0, out),
            }
            b0 += n;
        }
        activate_all::<S, ACT>(s, out);
    }
}

/// Blocks `b0..b0 + T` of one tile of `TU` output units before the activation: `w` `[inputs][TU]`, `prev`
/// `[inputs][nb]` and `out` `[TU][nb]` registers.
#[inline(always)]
fn tile<S: Lanes, const T: usize, const TU: usize>(
    s: S,
    w: &[[f32; TU]],
    bias: &[f32; TU],
    prev: &[S::f32s],
    nb: usize,
    b0: usize,
    out: &mut [S::f32s],
) {
    let mut acc = [[s.splat_f32s(0.0); TU]; T];
    for a in acc.iter_mut() {
        for (a, &b) in a.iter_mut().zip(bias) {
            *a = s.splat_f32s(b);
        }
    }
    for (row, wq) in prev[b0..].chunks(nb).zip(w) {
        let v: &[S::f32s; T] = row.first_chunk().expect("a tile's blocks are within the panel");
        for (u, &wq) in wq.iter().enumerate() {
            let wv = s.splat_f32s(wq);
            for t in 0..T {
                acc[t][u] = fma(s, v[t], wv, acc[t][u]);
            }
        }
    }
    for (t, a) in acc.iter().enumerate() {
        for (u, &a) in a.iter().enumerate() {
            out[u * nb + b0 + t] = a;
        }
    }
}

/// The output layer of step `t`: each block's next states, clamped, into `state` and `out`.
struct Output<'a> {
    k: &'a FusedMlp,
    m: &'a Member,
    b: &'a Block<'a>,
    t: usize,
    nb: usize,
    p: &'a mut Buffers,
    out: &'a mut [f32],
}

impl Kernel for Output<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        match self.k.x_pad {
            2 => output::<S, 2>(s, self),
            4 => output::<S, 4>(s, self),
            _ => output::<S, 8>(s, self),
        }
    }
}

#[inline(always)]
fn output<S: Lanes, const X: usize>(s: S, f: Output) {
    let Output { k, m, b, t, nb, p, out } = f;
    let (nx, h, lanes) = (k.nx, b.h, S::F32_LANES);
    let last = k.widths[k.widths.len() - 1];
    let (w2, _) = m.w2.as_chunks::<X>();
    let (cur, _) = S::as_simd_f32s(p.cur.as_slice());
    let (state, _) = S::as_mut_simd_f32s(p.state.as_mut_slice());
    for (j, x) in state.chunks_exact_mut(X).enumerate() {
        let mut acc = [s.splat_f32s(0.0); X];
        for (row, wo) in cur[..last * nb].chunks_exact(nb).zip(w2) {
            let v = row[j];
            for o in 0..X {
                acc[o] = fma(s, v, s.splat_f32s(wo[o]), acc[o]);
            }
        }
        for o in 0..nx {
            x[o] = next_state(s, k, m, x[o], acc[o], o);
            for (r, v) in to_array(s, x[o]).iter().take(b.rows.saturating_sub(j * lanes).min(lanes)).enumerate() {
                out[((j * lanes + r) * h + t) * nx + o] = *v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_tiles_hold_each_weight_once_and_zeros_elsewhere() {
        // 3 inputs, 7 outputs in tiles of 4: the second tile holds outputs 4..7 and a zero column.
        let (inputs, outputs, units) = (3, 7, 4);
        let w: Vec<f32> = (0..inputs * outputs).map(|v| v as f32 + 1.0).collect();
        let b: Vec<f32> = (0..outputs).map(|v| -(v as f32)).collect();
        let (pw, pb) = pack(&w, &b, inputs, units);
        assert_eq!(pw.len(), inputs * 8);
        for tile in 0..2 {
            for i in 0..inputs {
                for u in 0..units {
                    let o = tile * units + u;
                    let want = if o < outputs { w[i * outputs + o] } else { 0.0 };
                    assert_eq!(pw[(tile * inputs + i) * units + u], want, "tile {tile} input {i} unit {u}");
                }
            }
        }
        assert_eq!(&pb[..outputs], &b[..]);
        assert_eq!(pb[7], 0.0);
    }

    /// Runs `middle` with the tile `TB` × `TU` on any path, whatever tile that path would choose.
    struct AnyTile<'a, const TB: usize, const TU: usize>(Middle<'a>);

    impl<const TB: usize, const TU: usize> Kernel for AnyTile<'_, TB, TU> {
        type Output = ();
        fn run<S: Lanes>(self, s: S) {
            middle::<S, RELU, TB, TU>(s, self.0)
        }
    }

    /// `prev` through packed weights on `path` with the tile `TB` × `TU`, against the ReLU of the plain product.
    fn check_tile<const TB: usize, const TU: usize>(path: SimdPath, inputs: usize, outputs: usize, nb: usize) {
        let mut rng = crate::fixtures::Lcg(inputs as u64 * 7 + nb as u64);
        let lanes = path.lanes();
        let (w, b) = (rng.vec(inputs * outputs, 0.5), rng.vec(outputs, 0.5));
        let (pw, pb) = pack(&w, &b, inputs, TU);
        let prev = Aligned::from_slice(&rng.vec(inputs * nb * lanes, 1.0));
        let padded = outputs.next_multiple_of(TU);
        let mut next = Aligned::from_slice(&vec![f32::NAN; padded * nb * lanes]);
        let (prev_s, next_s) = (prev.as_slice(), next.as_mut_slice());
        let m = Middle { activation: Activation::Relu, w: &pw, bias: &pb, inputs, nb, prev: prev_s, next: next_s };
        path.run(AnyTile::<TB, TU>(m));
        for o in 0..outputs {
            for c in 0..nb * lanes {
                let sum: f64 = b[o] as f64
                    + (0..inputs)
                        .map(|i| prev.as_slice()[i * nb * lanes + c] as f64 * w[i * outputs + o] as f64)
                        .sum::<f64>();
                let got = next.as_slice()[o * nb * lanes + c] as f64;
                assert!(
                    (got - sum.max(0.0)).abs() < 1e-5,
                    "{path} {TB}×{TU}, {inputs} → {outputs}, {nb} blocks: unit {o} candidate {c}: {got} for {sum}"
                );
            }
        }
    }

    #[test]
    fn every_register_tile_computes_the_layer_on_every_path() {
        // Both paths' tiles (and a third) on every path, so that the 32-register tile is checked on a CPU with 16;
        // panels of 1 to 7 blocks leave short last tiles of every size.
        for path in crate::testing::paths("rollout::deep::every_register_tile_computes_the_layer") {
            for nb in 1..=7 {
                check_tile::<{ NARROW.0 }, { NARROW.1 }>(path, 37, 29, nb);
                check_tile::<{ WIDE.0 }, { WIDE.1 }>(path, 37, 29, nb);
                check_tile::<3, 4>(path, 5, 9, nb);
            }
        }
    }

    #[test]
    fn panels_are_whole_register_tiles_within_their_budget() {
        for path in crate::testing::paths("rollout::deep::panels_are_whole_register_tiles") {
            let (tb, _) = register_tile(path.registers());
            for widths in [&[16, 16][..], &[128, 128], &[512, 512], &[1024, 1024, 1024], &[MAX_WIDTH, 8]] {
                let n = panel_blocks(path, widths);
                assert!(n.is_multiple_of(tb) && (tb..=MAX_PANEL).contains(&n), "{path} {widths:?}: {n}");
                let bytes = 3 * widths[0].next_multiple_of(units(path)) * path.lanes() * 4 * n;
                assert!(n == tb || bytes <= PANEL_BUDGET, "{path} {widths:?}: {n} blocks, {bytes} bytes");
            }
            // Narrow layers take more blocks than wide ones.
            assert!(panel_blocks(path, &[16, 16]) > panel_blocks(path, &[1024, 1024]), "{path}");
        }
    }
}
