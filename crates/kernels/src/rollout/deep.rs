//! The fused rollout for networks of more than one hidden layer, any width up to [`MAX_WIDTH`].
//!
//! A panel of several candidate blocks (one register of candidates each) runs the horizon together, so that each
//! weight read from L2 or L3 serves every block of the panel, and within the panel a register tile of `TB` blocks
//! × `TU` units serves each broadcast weight to `TB` FMAs and each loaded activation to `TU`: the tile of BLAS's
//! microkernels (2 × 6 on 16 registers, 3 × 8 on 32). A matrix between hidden layers is packed for that tile,
//! `[output tile][input][TU]`, so that the tile reads its weights in one forward stream.
//!
//! The panel's layer values, `[unit][block]` registers, stay in L2 (the panel's size is chosen for it): each step
//! reads a matrix once per panel. Each layer is its own dispatch onto the path, so the middle layers, which are
//! most of the work, are compiled once per activation rather than once per padded state and command width too.

use super::{activate, commands, first_layer_units, gather, next_state, normalize, Block, FusedMlp, Member};
use super::{LEAKY_RELU, RELU, SIGMOID, TANH};
use crate::path::{fma, to_array, Aligned, Kernel, Lanes, SimdPath};
use crate::Activation;

/// The widest hidden layer the deep kernel takes. MoLDy's search spaces go to 1024; up to this width one register
/// tile's panel keeps its layer values within a core's L2, beyond it they would spill to L3, where a library's
/// blocked matrix product does better.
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
const MAX_PANEL: usize = 12;

/// Bytes of a panel's layer values (two layers and the first layer's fixed part) meant to stay in a core's L2
/// (512 KiB to 2 MiB on the CPUs moldy runs on), leaving room for the weights streaming through.
const PANEL_BUDGET: usize = 320 << 10;

/// The path's register count, as `tile` takes it.
struct Registers;

impl Kernel for Registers {
    type Output = usize;
    #[inline(always)]
    fn run<S: Lanes>(self, _: S) -> usize {
        S::REGISTER_COUNT
    }
}

/// Output units of a register tile on `path`: what the middle matrices are packed for.
pub(super) fn units(path: SimdPath) -> usize {
    register_tile(path.run(Registers)).1
}

/// Candidate blocks per panel for `widths` on `path`: as many whole register tiles as keep the panel's layer
/// values within `PANEL_BUDGET` (at least one tile, at most `MAX_PANEL` blocks).
pub(super) fn panel_blocks(path: SimdPath, widths: &[usize]) -> usize {
    let (tb, tu) = register_tile(path.run(Registers));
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
        // Unit q of block j goes to cur[q · nb + j].
        let (fg, f1) = fixed.as_chunks::<4>();
        let (wg, w1) = wx[..w0].as_chunks::<4>();
        for (q, (c, wq)) in fg.iter().zip(wg).enumerate() {
            let v = first_layer_units::<S, X, ACT, 4>(s, c, wq, &inp);
            for (g, v) in v.into_iter().enumerate() {
                cur[(4 * q + g) * nb + j] = v;
            }
        }
        for (q, (c, wq)) in f1.iter().zip(w1).enumerate() {
            let [v] = first_layer_units::<S, X, ACT, 1>(s, std::array::from_ref(c), std::array::from_ref(wq), &inp);
            cur[(4 * fg.len() + q) * nb + j] = v;
        }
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
                1 => tile::<S, ACT, 1, TU>(s, wt, bt, prev, nb, b0, out),
                2 => tile::<S, ACT, 2, TU>(s, wt, bt, prev, nb, b0, out),
                _ => tile::<S, ACT, TB, TU>(s, wt, bt, prev, nb, b0, out),
            }
            b0 += n;
        }
    }
}

/// Blocks `b0..b0 + T` of one tile of `TU` output units: `w` `[inputs][TU]`, `prev` `[inputs][nb]` and `out`
/// `[TU][nb]` registers.
#[inline(always)]
fn tile<S: Lanes, const ACT: u8, const T: usize, const TU: usize>(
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
            out[u * nb + b0 + t] = activate::<S, ACT>(s, a);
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

    #[test]
    fn panels_are_whole_register_tiles_within_their_budget() {
        for path in crate::testing::paths("rollout::deep::panels_are_whole_register_tiles") {
            let (tb, _) = register_tile(path.run(Registers));
            for widths in [&[16, 16][..], &[128, 128], &[512, 512], &[1024, 1024, 1024], &[MAX_WIDTH, 8]] {
                let n = panel_blocks(path, widths);
                assert!(n.is_multiple_of(tb) && (tb..=MAX_PANEL).contains(&n), "{path} {widths:?}: {n}");
                let bytes = 3 * widths[0].next_multiple_of(units(path)) * path.lanes() * 4 * n;
                assert!(n == tb || bytes <= PANEL_BUDGET, "{path} {widths:?}: {n} blocks, {bytes} bytes");
            }
            // The study's 128-wide layers take the most blocks; 1024-wide ones fewer.
            assert!(panel_blocks(path, &[128, 128]) > panel_blocks(path, &[1024, 1024]), "{path}");
        }
    }
}
