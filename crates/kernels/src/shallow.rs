//! The shallow training kernel: forward and backward of a one-hidden-layer network over one chunk of rows, written
//! out by hand so that a chunk's hidden activations stay in the core's cache and a block of each weight in
//! registers, instead of streaming `[B, hidden]` tensors through memory once per op. Written once over [`Lanes`]:
//! a register holds one value of `L` consecutive hidden units (16 on AVX-512, 8 on AVX2, 4 on NEON and the
//! portable path), hidden units outer and rows inner.
//!
//! The caller (moldy's trainer) owns the losses, the chunking and the summation order of the partial gradients.

use crate::path::{aligned, aligned_len, aligned_mut, fma, max_keep_nan, Aligned, Kernel, Lanes, SimdPath};
use crate::{Activation, LEAKY_RELU_SLOPE};

/// Rows per chunk: the most one `forward` or `backward` call takes.
pub const CHUNK: usize = 128;

/// Registers between the starts of two hidden blocks in a chunk's activations: one more than a chunk, so that a
/// row's blocks fall into different L1 sets (at a stride of whole 4 KiB pages they would all share one set).
const BLOCK_ROWS: usize = CHUNK + 1;

/// The widest input and output the kernel's register tiles hold.
pub const MAX_IN: usize = 16;
pub const MAX_OUT: usize = 8;

/// The smallest of `pads` that holds `n`.
fn pad(n: usize, pads: &[usize]) -> usize {
    *pads.iter().find(|&&p| p >= n).expect("`Shallow::new` bounds the shapes")
}

/// Outputs the register tiles hold: `n_out` rounded up to 2, 4 or 8.
fn out_tile(o: usize) -> usize {
    pad(o, &[2, 4, MAX_OUT])
}

/// The kernel for one network shape and activation on one path.
#[derive(Clone, Copy, Debug)]
pub struct Shallow {
    path: SimdPath,
    lanes: usize,
    n_in: usize,
    hidden: usize,
    n_out: usize,
    activation: Activation,
}

/// One member's parameters as the kernel reads them: the first layer and the biases where they lie (`w1 [in,
/// hidden]` row-major: a block of `L` hidden units of one input is contiguous), the second layer rearranged by
/// block of hidden units, `w2 [blocks][out tile][L]`, zero-padded, so that a block's output weights sit at fixed
/// offsets.
#[derive(Clone, Debug)]
pub struct Packed<'a> {
    /// The lane count of the path it was packed for.
    lanes: usize,
    w1: &'a [f32],
    b1: &'a [f32],
    w2: Aligned,
    b2: &'a [f32],
}

impl Shallow {
    /// The kernel for `n_in → hidden → n_out` on `path`; `None` for shapes its tiles do not hold.
    pub fn new(path: SimdPath, n_in: usize, hidden: usize, n_out: usize, activation: Activation) -> Option<Shallow> {
        let fits = (1..=MAX_IN).contains(&n_in) && (1..=MAX_OUT).contains(&n_out) && hidden > 0;
        fits.then(|| Shallow { path, lanes: path.lanes(), n_in, hidden, n_out, activation })
    }

    pub fn path(&self) -> SimdPath {
        self.path
    }

    fn blocks(&self) -> usize {
        self.hidden.div_ceil(self.lanes)
    }

    /// Floats of one chunk's kept hidden activations (the `hid` of `forward` and `backward`), with room to start
    /// them on a cache line.
    pub fn hidden_len(&self) -> usize {
        aligned_len(self.blocks() * BLOCK_ROWS * self.lanes)
    }

    /// Floats of one partial gradient: `dW1 [in, hidden]`, `db1 [hidden]`, `dW2ᵀ [out, hidden]`, `db2 [out]`.
    pub fn grad_len(&self) -> usize {
        (self.n_in + 1 + self.n_out) * self.hidden + self.n_out
    }

    /// One member's parameters, row-major as a `Linear` stack holds them: `w1 [in, hidden]`, `b1 [hidden]`,
    /// `w2 [hidden, out]`, `b2 [out]`.
    pub fn pack<'a>(&self, w1: &'a [f32], b1: &'a [f32], w2: &[f32], b2: &'a [f32]) -> Packed<'a> {
        let (n, h, o, l) = (self.n_in, self.hidden, self.n_out, self.lanes);
        assert!(w1.len() == n * h && b1.len() == h && w2.len() == h * o && b2.len() == o, "shallow kernel: shapes");
        let t = out_tile(o);
        let mut pw2 = Aligned::zeros(self.blocks() * t * l);
        let packed = pw2.as_mut_slice();
        for (block, rows) in w2.chunks(l * o).enumerate() {
            let at = block * t * l;
            for (lane, row) in rows.chunks_exact(o).enumerate() {
                for (k, &w) in row.iter().enumerate() {
                    packed[at + k * l + lane] = w;
                }
            }
        }
        Packed { lanes: l, w1, b1, w2: pw2, b2 }
    }

    /// Forward pass of up to `CHUNK` rows of `x` (`[rows, n_in]`, indexed by `rows`): hidden activations into
    /// `hid` (`hidden_len` floats, kept for `backward`), predictions into `pred` (`[rows.len(), n_out]`). The
    /// activations start at the first cache line of `hid`: `backward` must get the same buffer, not a copy.
    pub fn forward(&self, p: &Packed, x: &[f32], rows: &[usize], hid: &mut [f32], pred: &mut [f32]) {
        assert!(rows.len() <= CHUNK && pred.len() >= rows.len() * self.n_out && hid.len() >= self.hidden_len());
        assert_eq!(p.lanes, self.lanes, "shallow kernel: parameters packed for another path");
        assert!(rows.iter().all(|&r| (r + 1) * self.n_in <= x.len()), "shallow kernel: a row outside x");
        self.path.run(Forward { k: *self, p, x, rows, hid, pred })
    }

    /// A chunk's partial gradient into `part` (`grad_len` floats) from its kept activations `hid` and the loss
    /// gradient `g` (`[rows.len(), n_out]`).
    pub fn backward(&self, p: &Packed, x: &[f32], rows: &[usize], hid: &[f32], g: &[f32], part: &mut [f32]) {
        assert!(rows.len() <= CHUNK && g.len() >= rows.len() * self.n_out && hid.len() >= self.hidden_len());
        assert!(part.len() == self.grad_len(), "shallow kernel: gradient length");
        assert_eq!(p.lanes, self.lanes, "shallow kernel: parameters packed for another path");
        assert!(rows.iter().all(|&r| (r + 1) * self.n_in <= x.len()), "shallow kernel: a row outside x");
        self.path.run(Backward { k: *self, p, x, rows, hid, g, part })
    }
}

/// The input rows of a chunk, `[rows, N]`, zero-padded from `n` to `N` inputs.
fn gather<const N: usize>(x: &[f32], rows: &[usize], n: usize) -> Vec<[f32; N]> {
    rows.iter()
        .map(|&row| {
            let mut v = [0.0; N];
            v[..n].copy_from_slice(&x[row * n..(row + 1) * n]);
            v
        })
        .collect()
}

/// Calls `$f::<S, N, O>` for the register-tile sizes that hold the kernel's inputs and outputs: the tiles are
/// compile-time sizes so that the weights and sums they hold live in registers.
macro_rules! tiled {
    ($k:expr, $f:ident::<$s:ty>($($arg:expr),*)) => {
        match (pad($k.n_in, &[4, 8, 12, MAX_IN]), out_tile($k.n_out)) {
            (4, 2) => $f::<$s, 4, 2>($($arg),*),
            (4, 4) => $f::<$s, 4, 4>($($arg),*),
            (4, _) => $f::<$s, 4, MAX_OUT>($($arg),*),
            (8, 2) => $f::<$s, 8, 2>($($arg),*),
            (8, 4) => $f::<$s, 8, 4>($($arg),*),
            (8, _) => $f::<$s, 8, MAX_OUT>($($arg),*),
            (12, 2) => $f::<$s, 12, 2>($($arg),*),
            (12, 4) => $f::<$s, 12, 4>($($arg),*),
            (12, _) => $f::<$s, 12, MAX_OUT>($($arg),*),
            (_, 2) => $f::<$s, MAX_IN, 2>($($arg),*),
            (_, 4) => $f::<$s, MAX_IN, 4>($($arg),*),
            (_, _) => $f::<$s, MAX_IN, MAX_OUT>($($arg),*),
        }
    };
}

struct Forward<'a> {
    k: Shallow,
    p: &'a Packed<'a>,
    x: &'a [f32],
    rows: &'a [usize],
    hid: &'a mut [f32],
    pred: &'a mut [f32],
}

impl Kernel for Forward<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let k = self.k;
        tiled!(k, forward_tiled::<S>(s, self))
    }
}

/// The activation applied inside the first layer's loop: ReLU and leaky ReLU. Tanh and sigmoid, whose polynomials
/// would evict the weights from registers, get a pass of their own.
#[inline(always)]
fn inline_activation<S: Lanes>(s: S, a: Activation, v: S::f32s) -> S::f32s {
    match a {
        Activation::Relu => max_keep_nan(s, s.splat_f32s(0.0), v),
        Activation::LeakyRelu => max_keep_nan(s, s.mul_f32s(v, s.splat_f32s(LEAKY_RELU_SLOPE)), v),
        Activation::Tanh | Activation::Sigmoid => v,
    }
}

/// The first layer runs hidden units outer and rows inner, four rows at a time (four independent chains of FMAs in
/// flight), so that a block of its weights stays in registers for every row; the second runs rows outer with
/// their output sums in registers.
#[inline(always)]
fn forward_tiled<S: Lanes, const N: usize, const O: usize>(s: S, f: Forward) {
    let Forward { k, p, x, rows, hid, pred } = f;
    let (n, h, l) = (k.n_in, k.hidden, S::F32_LANES);
    let blocks = k.blocks();
    let xs = gather::<N>(x, rows, n);
    let count = rows.len();
    let (hid, _) = S::as_mut_simd_f32s(aligned_mut(hid, blocks * BLOCK_ROWS * l));
    let zero = s.splat_f32s(0.0);
    for block in 0..blocks {
        // The last block's lanes past `h` load zeros: their units compute nothing the output layer reads.
        let (j, width) = (block * l, l.min(h - block * l));
        let bias = s.partial_load_f32s(&p.b1[j..j + width]);
        let mut w = [zero; N];
        for (i, w) in w.iter_mut().enumerate().take(n) {
            *w = s.partial_load_f32s(&p.w1[i * h + j..i * h + j + width]);
        }
        let out = &mut hid[block * BLOCK_ROWS..block * BLOCK_ROWS + count];
        let (quads, rest) = xs.as_chunks::<4>();
        let (out_quads, out_rest) = out.as_chunks_mut::<4>();
        for (xq, oq) in quads.iter().zip(out_quads) {
            let mut a = [bias; 4];
            for (i, w) in w.iter().enumerate() {
                for (a, x) in a.iter_mut().zip(xq) {
                    *a = fma(s, s.splat_f32s(x[i]), *w, *a);
                }
            }
            for (o, a) in oq.iter_mut().zip(a) {
                *o = inline_activation(s, k.activation, a);
            }
        }
        for (x, o) in rest.iter().zip(out_rest) {
            let mut a = bias;
            for (w, &x) in w.iter().zip(x) {
                a = fma(s, s.splat_f32s(x), *w, a);
            }
            *o = inline_activation(s, k.activation, a);
        }
    }
    if matches!(k.activation, Activation::Tanh | Activation::Sigmoid) {
        for block in 0..blocks {
            for v in &mut hid[block * BLOCK_ROWS..block * BLOCK_ROWS + count] {
                *v = match k.activation {
                    Activation::Tanh => crate::math::tanh(s, *v),
                    _ => crate::math::sigmoid(s, *v),
                };
            }
        }
    }
    // Rows at a time in the second layer: three where 32 registers hold 3 · O sums, three rows' hidden blocks and
    // a weight (each weight load then serves three rows); one where there are 16.
    if S::REGISTER_COUNT >= 32 {
        output_layer::<S, O, 3>(s, k, p, hid, count, pred);
    } else {
        output_layer::<S, O, 1>(s, k, p, hid, count, pred);
    }
}

/// The second layer: predictions `pred` from the kept activations, `R` rows at a time with their `R · O` sums in
/// registers.
#[inline(always)]
fn output_layer<S: Lanes, const O: usize, const R: usize>(
    s: S,
    k: Shallow,
    p: &Packed<'_>,
    hid: &[S::f32s],
    count: usize,
    pred: &mut [f32],
) {
    let o = k.n_out;
    let (w2, _) = S::as_simd_f32s(p.w2.as_slice());
    let zero = s.splat_f32s(0.0);
    let mut r = 0;
    while r < count {
        let group = (count - r).min(R);
        let mut sums = [[zero; O]; R];
        for block in 0..k.blocks() {
            // A short group rereads its last row; its sums are dropped.
            let mut hs = [zero; R];
            for (q, h) in hs.iter_mut().enumerate() {
                *h = hid[block * BLOCK_ROWS + r + q.min(group - 1)];
            }
            let w = &w2[block * O..(block + 1) * O];
            for (out, w) in w.iter().enumerate() {
                for (sums, h) in sums.iter_mut().zip(&hs) {
                    sums[out] = fma(s, *h, *w, sums[out]);
                }
            }
        }
        for (q, sums) in sums.iter().enumerate().take(group) {
            for (out, sum) in sums.iter().enumerate().take(o) {
                pred[(r + q) * o + out] = p.b2[out] + s.reduce_sum_f32s(*sum);
            }
        }
        r += group;
    }
}

struct Backward<'a> {
    k: Shallow,
    p: &'a Packed<'a>,
    x: &'a [f32],
    rows: &'a [usize],
    hid: &'a [f32],
    g: &'a [f32],
    part: &'a mut [f32],
}

impl Kernel for Backward<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let k = self.k;
        tiled!(k, backward_tiled::<S>(s, self))
    }
}

/// `dh ·` the activation's derivative at output `y` (libtorch's backward formulas, in terms of the output).
#[inline(always)]
fn derivative<S: Lanes>(s: S, a: Activation, dh: S::f32s, y: S::f32s) -> S::f32s {
    let one = s.splat_f32s(1.0);
    match a {
        Activation::Relu => s.select_f32s(s.greater_than_f32s(y, s.splat_f32s(0.0)), dh, s.splat_f32s(0.0)),
        Activation::LeakyRelu => {
            s.select_f32s(s.greater_than_f32s(y, s.splat_f32s(0.0)), dh, s.mul_f32s(dh, s.splat_f32s(LEAKY_RELU_SLOPE)))
        }
        Activation::Tanh => s.mul_f32s(dh, s.sub_f32s(one, s.mul_f32s(y, y))),
        Activation::Sigmoid => s.mul_f32s(dh, s.mul_f32s(y, s.sub_f32s(one, y))),
    }
}

/// Hidden units outer, rows inner: a block of every weight gradient is accumulated in registers over all the
/// chunk's rows and written once. With 32 registers one pass over the rows holds every accumulator (up to 12
/// inputs and 8 outputs: the paper's shape); with 16 the same sums run in three passes (the hidden gradient, then
/// dW2, then dW1 and db1), each within the registers up to 12 inputs.
#[inline(always)]
fn backward_tiled<S: Lanes, const N: usize, const O: usize>(s: S, b: Backward) {
    let Backward { k, p, x, rows, hid, g, part } = b;
    let (n, h, o, l) = (k.n_in, k.hidden, k.n_out, S::F32_LANES);
    let xs = gather::<N>(x, rows, n);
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
    let (hid, _) = S::as_simd_f32s(aligned(hid, k.blocks() * BLOCK_ROWS * l));
    let (w2, _) = S::as_simd_f32s(p.w2.as_slice());
    let (dw1, rest) = part.split_at_mut(n * h);
    let (db1, rest) = rest.split_at_mut(h);
    let (dw2t, db2) = rest.split_at_mut(o * h);
    for (out, d) in db2.iter_mut().enumerate() {
        *d = gs.iter().fold(0.0f32, |s, g| s + g[out]);
    }
    let zero = s.splat_f32s(0.0);
    let mut dhs = vec![zero; if S::REGISTER_COUNT >= 32 { 0 } else { rows.len() }];
    for block in 0..k.blocks() {
        let j = block * l;
        let width = l.min(h - j);
        let mut w = [zero; O];
        w.copy_from_slice(&w2[block * O..(block + 1) * O]);
        let ys = &hid[block * BLOCK_ROWS..block * BLOCK_ROWS + rows.len()];
        let mut acc1 = [zero; N];
        let mut acc2 = [zero; O];
        let mut bias = zero;
        if S::REGISTER_COUNT >= 32 {
            for ((x, g), &y) in xs.iter().zip(&gs).zip(ys) {
                let mut dh = zero;
                for ((w, a), &g) in w.iter().zip(acc2.iter_mut()).zip(g) {
                    let gk = s.splat_f32s(g);
                    dh = fma(s, gk, *w, dh);
                    *a = fma(s, gk, y, *a);
                }
                let dh = derivative(s, k.activation, dh, y);
                bias = s.add_f32s(bias, dh);
                for (a, &x) in acc1.iter_mut().zip(x) {
                    *a = fma(s, s.splat_f32s(x), dh, *a);
                }
            }
        } else {
            for ((g, &y), d) in gs.iter().zip(ys).zip(dhs.iter_mut()) {
                let mut dh = zero;
                for (w, &g) in w.iter().zip(g) {
                    dh = fma(s, s.splat_f32s(g), *w, dh);
                }
                *d = derivative(s, k.activation, dh, y);
                bias = s.add_f32s(bias, *d);
            }
            for (g, &y) in gs.iter().zip(ys) {
                for (a, &g) in acc2.iter_mut().zip(g) {
                    *a = fma(s, s.splat_f32s(g), y, *a);
                }
            }
            for (x, &dh) in xs.iter().zip(&dhs) {
                for (a, &x) in acc1.iter_mut().zip(x) {
                    *a = fma(s, s.splat_f32s(x), dh, *a);
                }
            }
        }
        for (i, a) in acc1.iter().enumerate().take(n) {
            s.partial_store_f32s(&mut dw1[i * h + j..i * h + j + width], *a);
        }
        for (out, a) in acc2.iter().enumerate().take(o) {
            s.partial_store_f32s(&mut dw2t[out * h + j..out * h + j + width], *a);
        }
        s.partial_store_f32s(&mut db1[j..j + width], bias);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{act, Lcg};

    fn slope(a: Activation, pre: f64) -> f64 {
        match a {
            Activation::Relu => (pre > 0.0) as u8 as f64,
            Activation::LeakyRelu => {
                if pre > 0.0 {
                    1.0
                } else {
                    LEAKY_RELU_SLOPE as f64
                }
            }
            Activation::Tanh => 1.0 - pre.tanh().powi(2),
            Activation::Sigmoid => {
                let y = act(a, pre);
                y * (1.0 - y)
            }
        }
    }

    /// Predictions and the gradient of Σ g · pred, by the chain rule in f64 one row and unit at a time.
    #[allow(clippy::type_complexity)]
    fn reference(
        (n, h, o): (usize, usize, usize),
        a: Activation,
        (w1, b1, w2, b2): (&[f32], &[f32], &[f32], &[f32]),
        x: &[f32],
        rows: &[usize],
        g: &[f32],
    ) -> (Vec<f64>, Vec<f64>) {
        let mut pred = vec![0.0; rows.len() * o];
        let mut grad = vec![0.0; (n + 1 + o) * h + o];
        for (r, &row) in rows.iter().enumerate() {
            let xr = &x[row * n..(row + 1) * n];
            for j in 0..h {
                let pre = b1[j] as f64 + (0..n).map(|i| xr[i] as f64 * w1[i * h + j] as f64).sum::<f64>();
                let y = act(a, pre);
                let mut dh = 0.0;
                for k in 0..o {
                    pred[r * o + k] += y * w2[j * o + k] as f64;
                    dh += g[r * o + k] as f64 * w2[j * o + k] as f64;
                    grad[(n + 1 + k) * h + j] += g[r * o + k] as f64 * y;
                }
                let dpre = dh * slope(a, pre);
                for i in 0..n {
                    grad[i * h + j] += xr[i] as f64 * dpre;
                }
                grad[n * h + j] += dpre;
            }
            for k in 0..o {
                pred[r * o + k] += b2[k] as f64;
                grad[(n + 1 + o) * h + k] += g[r * o + k] as f64;
            }
        }
        (pred, grad)
    }

    fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-3);
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!((g as f64 - w).abs() <= tol * scale, "{what}[{i}]: {g} against {w} (scale {scale})");
        }
    }

    #[test]
    fn forward_and_backward_match_the_chain_rule_in_f64_on_every_path_and_shape() {
        let activations = [Activation::Relu, Activation::LeakyRelu, Activation::Tanh, Activation::Sigmoid];
        // Shapes that reach every tile and partial blocks of hidden units on every lane width.
        let shapes = [(3, 37, 2), (12, 64, 8), (5, 19, 3), (16, 33, 7), (8, 16, 4), (1, 1, 1)];
        let mut rng = Lcg(7);
        for path in crate::testing::paths("shallow::forward_and_backward") {
            for (si, &(n, h, o)) in shapes.iter().enumerate() {
                for &a in &activations {
                    let k = Shallow::new(path, n, h, o, a).expect("the shape fits");
                    let (w1, b1) = (rng.vec(n * h, 0.5), rng.vec(h, 0.3));
                    let (w2, b2) = (rng.vec(h * o, 0.3), rng.vec(o, 0.1));
                    let data = 200;
                    let x = rng.vec(data * n, 1.0);
                    // Every count from 1 to a chunk goes through the four-row and the one-row loops.
                    let count = [1, 3, 4, 5, 77, CHUNK][si % 6];
                    let rows: Vec<usize> = (0..count).map(|r| (r * 37 + si) % data).collect();
                    let g = rng.vec(count * o, 1.0);
                    let packed = k.pack(&w1, &b1, &w2, &b2);
                    let mut hid = vec![f32::NAN; k.hidden_len()];
                    let mut pred = vec![0.0; count * o];
                    k.forward(&packed, &x, &rows, &mut hid, &mut pred);
                    let mut part = vec![f32::NAN; k.grad_len()];
                    k.backward(&packed, &x, &rows, &hid, &g, &mut part);
                    let (want_pred, want_grad) = reference((n, h, o), a, (&w1, &b1, &w2, &b2), &x, &rows, &g);
                    let what = format!("{path} {n}→{h}→{o} {a:?} ({count} rows)");
                    assert_close(&format!("{what} pred"), &pred, &want_pred, 1e-5);
                    assert_close(&format!("{what} grad"), &part, &want_grad, 1e-5);
                }
            }
        }
    }

    #[test]
    fn a_nan_input_reaches_the_predictions_on_every_path() {
        for path in crate::testing::paths("shallow::a_nan_input_reaches_the_predictions") {
            for a in [Activation::Relu, Activation::LeakyRelu, Activation::Tanh, Activation::Sigmoid] {
                let k = Shallow::new(path, 2, 20, 1, a).unwrap();
                let p = k.pack(&[0.5; 40], &[0.1; 20], &[0.2; 20], &[0.0]);
                let (mut hid, mut pred) = (vec![0.0; k.hidden_len()], vec![0.0; 2]);
                k.forward(&p, &[1.0, 2.0, f32::NAN, 1.0], &[0, 1], &mut hid, &mut pred);
                assert!(pred[0].is_finite() && pred[1].is_nan(), "{path} {a:?}: {pred:?}");
            }
        }
    }

    #[test]
    fn shapes_beyond_the_tiles_are_refused() {
        let path = SimdPath::best();
        assert!(Shallow::new(path, MAX_IN + 1, 8, 2, Activation::Relu).is_none());
        assert!(Shallow::new(path, 4, 8, MAX_OUT + 1, Activation::Relu).is_none());
        assert!(Shallow::new(path, 4, 0, 2, Activation::Relu).is_none());
        assert!(Shallow::new(path, MAX_IN, 8, MAX_OUT, Activation::Relu).is_some());
    }
}
