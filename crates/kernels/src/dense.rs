//! The dense training kernel: forward and backward of a feed-forward network of any depth over one chunk of rows,
//! with every layer's product a register-tiled matrix product written once over [`Lanes`]. Where the shallow kernel
//! (one hidden layer) keeps whole hidden units in registers, a deeper network's hidden-to-hidden products dominate,
//! and those are what this kernel tiles: a tile of `MR` rows by `NV` registers of output units accumulates in
//! registers over a block of the inner dimension, each loaded weight register serving `MR` rows and each broadcast
//! input `NV` registers. Blocks of `KC` inputs keep the weight panel a tile sweeps within the core's L1 and L2, so a
//! 1024 × 1024 layer streams from cache, not memory.
//!
//! Widths after the input are padded to whole registers inside the kernel; the padded units carry zero weights and
//! biases, are never read as inputs and get no gradient the caller sees. Hidden activations may be masked by dropout
//! multipliers the caller draws (0, or 1 / (1 − p)), so that the kernel and libtorch can train on the same masks.
//!
//! The caller (moldy's trainer) owns the losses, the chunking and the summation order of the partial gradients.

use crate::path::{fma, max_keep_nan, Kernel, Lanes, SimdPath};
use crate::{Activation, LEAKY_RELU_SLOPE};

/// Rows per chunk: the most one `forward` or `backward` call takes.
pub const CHUNK: usize = 128;

/// Inputs per block of a product's inner dimension: one tile's panel of weights (`KC` × `NV` registers) stays in L1
/// while the tile sweeps the rows, and the rows' inputs (`CHUNK` × `KC`) in L2.
const KC: usize = 256;

/// The kernel for one network shape and activation on one path.
#[derive(Clone, Debug)]
pub struct Dense {
    path: SimdPath,
    lanes: usize,
    /// Widths of every layer, input first: `[in, hidden…, out]`.
    sizes: Vec<usize>,
    /// The same widths after the input, padded to whole registers (index 0 holds the input's, unpadded).
    padded: Vec<usize>,
    /// Registers per panel of a product's right-hand side on this path (`panel_width`).
    panel: usize,
    activation: Activation,
}

/// One member's parameters in the kernel's layouts, per layer: the weights `[in][out padded]` for the forward pass
/// and the gradient of the weights, their transpose `[out][in padded]` for the backward pass (not for the first
/// layer, whose inputs need no gradient), and the biases `[out padded]`, all zero-padded.
#[derive(Clone, Debug, Default)]
pub struct DensePacked {
    /// The lane count of the path it was packed for.
    lanes: usize,
    layers: Vec<PackedLayer>,
}

#[derive(Clone, Debug)]
struct PackedLayer {
    w: Vec<f32>,
    wt: Vec<f32>,
    b: Vec<f32>,
}

/// One member's parameters as a `Linear` stack holds them, per layer: weights `[in, out]` row-major and biases
/// `[out]`.
pub type LayerParams<'a> = (&'a [f32], &'a [f32]);

impl Dense {
    /// The kernel for a network of layer widths `sizes` (`[in, hidden…, out]`, at least one hidden layer) on `path`;
    /// `None` for a width of 0 or no hidden layer.
    pub fn new(path: SimdPath, sizes: &[usize], activation: Activation) -> Option<Dense> {
        if sizes.len() < 3 || sizes.contains(&0) {
            return None;
        }
        let lanes = path.lanes();
        let padded =
            sizes.iter().enumerate().map(|(i, &w)| if i == 0 { w } else { w.next_multiple_of(lanes) }).collect();
        let panel = panel_width(path.registers());
        Some(Dense { path, lanes, sizes: sizes.to_vec(), padded, panel, activation })
    }

    pub fn path(&self) -> SimdPath {
        self.path
    }

    fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// Floats of one chunk's kept hidden activations (the `hid` of `forward` and `backward`).
    pub fn hidden_len(&self) -> usize {
        self.padded[1..self.layers()].iter().map(|w| w * CHUNK).sum()
    }

    /// Floats of one partial gradient: per layer `dW [in][out padded]` then `db [out padded]`.
    pub fn grad_len(&self) -> usize {
        self.grad_offset(self.layers())
    }

    /// Where layer `l`'s gradient starts in a partial gradient (`l` = the layer count: its length).
    fn grad_offset(&self, l: usize) -> usize {
        (0..l).map(|k| (self.sizes[k] + 1) * self.padded[k + 1]).sum()
    }

    /// One member's parameters (`layers[l]` is layer `l`'s weights `[in, out]` and biases `[out]`) in the kernel's
    /// layouts.
    pub fn pack(&self, layers: &[LayerParams]) -> DensePacked {
        let mut packed = DensePacked { lanes: self.lanes, layers: Vec::new() };
        self.pack_into(layers, &mut packed);
        packed
    }

    /// `pack` into `dst`, reusing its buffers (a trainer packs every member again after each optimizer step).
    pub fn pack_into(&self, layers: &[LayerParams], dst: &mut DensePacked) {
        assert_eq!(layers.len(), self.layers(), "dense kernel: one weight and bias per layer");
        dst.lanes = self.lanes;
        dst.layers.resize_with(layers.len(), || PackedLayer { w: Vec::new(), wt: Vec::new(), b: Vec::new() });
        let step = self.panel * self.lanes;
        for (l, (&(w, b), packed)) in layers.iter().zip(&mut dst.layers).enumerate() {
            let (n, o, po) = (self.sizes[l], self.sizes[l + 1], self.padded[l + 1]);
            assert!(w.len() == n * o && b.len() == o, "dense kernel: layer {l}'s shapes");
            // Straight into `to_panels`'s layout of the padded `[n][po]`, without the padded copy.
            packed.w.clear();
            packed.w.reserve(n * po);
            for j in (0..po).step_by(step) {
                let (width, real) = (step.min(po - j), o.min(j + step).saturating_sub(j));
                for row in w.chunks_exact(o) {
                    packed.w.extend_from_slice(&row[j..j + real]);
                    packed.w.extend(std::iter::repeat_n(0.0, width - real));
                }
            }
            // The transpose `[o][pi]` in panels, the same way; the first layer's inputs are the data, which need no
            // gradient.
            packed.wt.clear();
            if l > 0 {
                let pi = self.padded[l];
                packed.wt.resize(o * pi, 0.0);
                for (q, panel) in (0..pi).step_by(step).zip(packed.wt.chunks_mut(o * step)) {
                    let width = step.min(pi - q);
                    for (i, row) in w.chunks_exact(o).enumerate().skip(q).take(width) {
                        for (dst, &v) in panel[i - q..].iter_mut().step_by(width).zip(row) {
                            *dst = v;
                        }
                    }
                }
            }
            packed.b.clear();
            packed.b.extend_from_slice(b);
            packed.b.resize(po, 0.0);
        }
    }

    /// Layer `l`'s weight and bias gradients from a (summed) partial gradient `part`, without the padding: `dw`
    /// `[in, out]` and `db` `[out]`.
    pub fn unpack_grad(&self, part: &[f32], l: usize, dw: &mut [f32], db: &mut [f32]) {
        let (n, o, po) = (self.sizes[l], self.sizes[l + 1], self.padded[l + 1]);
        let at = self.grad_offset(l);
        let (w, b) = part[at..at + (n + 1) * po].split_at(n * po);
        for (dst, src) in dw.chunks_exact_mut(o).zip(w.chunks_exact(po)) {
            dst.copy_from_slice(&src[..o]);
        }
        db.copy_from_slice(&b[..o]);
    }

    fn check(&self, p: &DensePacked, x: &[f32], rows: &[usize], hid: &[f32], masks: Option<&[&[f32]]>) {
        assert!(rows.len() <= CHUNK && hid.len() >= self.hidden_len(), "dense kernel: chunk buffers");
        assert_eq!(p.lanes, self.lanes, "dense kernel: parameters packed for another path");
        assert!(rows.iter().all(|&r| (r + 1) * self.sizes[0] <= x.len()), "dense kernel: a row outside x");
        if let Some(masks) = masks {
            assert_eq!(masks.len(), self.layers() - 1, "dense kernel: a mask per hidden layer");
            for (m, &w) in masks.iter().zip(&self.sizes[1..self.layers()]) {
                assert!(m.len() >= rows.len() * w, "dense kernel: a mask's length");
            }
        }
    }

    /// Forward pass of up to `CHUNK` rows of `x` (`[rows, in]`, indexed by `rows`): hidden activations into `hid`
    /// (`hidden_len` floats, kept for `backward`), predictions into `pred` (`[rows.len(), out]`). `masks`, when
    /// given, holds one multiplier per row and unit of each hidden layer (`[rows.len(), width]`), applied after
    /// the activation.
    pub fn forward(
        &self,
        p: &DensePacked,
        x: &[f32],
        rows: &[usize],
        masks: Option<&[&[f32]]>,
        hid: &mut [f32],
        pred: &mut [f32],
    ) {
        self.check(p, x, rows, hid, masks);
        assert!(pred.len() >= rows.len() * self.sizes[self.layers()], "dense kernel: predictions' length");
        if rows.is_empty() {
            return;
        }
        self.path.run(Forward { k: self, p, x, rows, masks, hid, pred })
    }

    /// A chunk's partial gradient into `part` (`grad_len` floats) from its kept activations `hid` (and the same
    /// `masks` as its forward pass) and the loss gradient `g` (`[rows.len(), out]`).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        p: &DensePacked,
        x: &[f32],
        rows: &[usize],
        masks: Option<&[&[f32]]>,
        hid: &[f32],
        g: &[f32],
        part: &mut [f32],
    ) {
        self.check(p, x, rows, hid, masks);
        assert!(g.len() >= rows.len() * self.sizes[self.layers()], "dense kernel: loss gradient's length");
        assert_eq!(part.len(), self.grad_len(), "dense kernel: gradient length");
        if rows.is_empty() {
            part.fill(0.0);
            return;
        }
        self.path.run(Backward { k: self, p, x, rows, masks, hid, g, part })
    }
}

/// The input rows of a chunk, `[rows, n]`.
fn gather(x: &[f32], rows: &[usize], n: usize) -> Vec<f32> {
    rows.iter().flat_map(|&r| x[r * n..(r + 1) * n].iter().copied()).collect()
}

/// Where hidden layer `l`'s activations lie in `hid`: `[CHUNK][padded width]`.
fn hidden_range(k: &Dense, l: usize) -> std::ops::Range<usize> {
    let start: usize = k.padded[1..l + 1].iter().map(|w| w * CHUNK).sum();
    start..start + k.padded[l + 1] * CHUNK
}

/// One operand of a product: `a[i · row + k · col]` is element `(i, k)`.
#[derive(Clone, Copy)]
struct Operand<'a> {
    a: &'a [f32],
    row: usize,
    col: usize,
}

/// Registers of output per tile, and per panel of a product's right-hand side: four where 32 registers hold the
/// 6 × 4 sums of a tile, two where 16 hold 6 × 2. Four divides the register counts of the power-of-two widths
/// networks mostly have (8, 16 and 32 registers at 128, 256 and 512 units on AVX-512), where three left a panel of
/// one register, whose tiles wait on their loads (`moldy bench deep` has the training row that shows it).
const fn panel_width(registers: usize) -> usize {
    if registers >= 32 {
        4
    } else {
        2
    }
}

/// `src` (`[k][width]` row-major, `width` a whole number of registers of `lanes`) as panels of `panel` registers:
/// the panel of registers `q·panel..` holds its `k` rows one after another, each as wide as the panel (the last
/// panel may be narrower), so that a tile reads its weights from consecutive lines. A row-major matrix whose rows
/// are a power of two apart would put a tile's column of weights into a few sets of the L1 cache, which then holds
/// a fraction of them.
fn to_panels(src: &[f32], k: usize, width: usize, lanes: usize, panel: usize, dst: &mut Vec<f32>) {
    dst.clear();
    dst.reserve(k * width);
    let step = panel * lanes;
    for j in (0..width).step_by(step) {
        let w = step.min(width - j);
        for row in src.chunks_exact(width).take(k) {
            dst.extend_from_slice(&row[j..j + w]);
        }
    }
}

/// What a product's sums start from.
#[derive(Clone, Copy)]
enum Start<'a, V> {
    /// Zero.
    Zero,
    /// The same row of `nv` registers (a layer's biases) in every row.
    Rows(&'a [V]),
}

/// `c[m][nv registers] = start + a · b`, with `a` `[m, k]` (any strides, `k` at least 1), `b` `[k][nv registers]`
/// as panels (`to_panels`), `c` `[m][ldc registers]`; the products' sums go over `k` in order, in blocks of `KC`,
/// after the start (so `c` need not be cleared first).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm<S: Lanes>(
    s: S,
    m: usize,
    nv: usize,
    k: usize,
    a: Operand,
    b: &[S::f32s],
    start: Start<S::f32s>,
    c: &mut [S::f32s],
    ldc: usize,
) {
    const WIDE: usize = panel_width(32);
    const NARROW: usize = panel_width(16);
    if S::REGISTER_COUNT >= 32 {
        gemm_tiled::<S, 6, WIDE>(s, m, nv, k, a, b, start, c, ldc)
    } else {
        gemm_tiled::<S, 6, NARROW>(s, m, nv, k, a, b, start, c, ldc)
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_tiled<S: Lanes, const MR: usize, const NV: usize>(
    s: S,
    m: usize,
    nv: usize,
    k: usize,
    a: Operand,
    b: &[S::f32s],
    start: Start<S::f32s>,
    c: &mut [S::f32s],
    ldc: usize,
) {
    // Tiles read `a` where it lies, with no copy into a panel: one of its strides is 1 in every product of this
    // kernel. A short last tile repeats its last row.
    assert!(a.row == 1 || a.col == 1, "dense kernel: an operand with a stride of 1");
    let mut k0 = 0;
    while k0 < k {
        let kc = (k - k0).min(KC);
        let from = if k0 == 0 { Some(start) } else { None };
        let mut j = 0;
        while j < nv {
            let width = (nv - j).min(NV);
            // Every panel of `b` before this one is NV registers wide.
            let block = &b[j * k + k0 * width..j * k + (k0 + kc) * width];
            for i in (0..m).step_by(MR) {
                let at = Tile { i, rows: (m - i).min(MR), j, from };
                let inputs = if a.col == 1 {
                    TileInputs::Rows(std::array::from_fn(|r| &a.a[(i + r).min(m - 1) * a.row + k0..][..kc]))
                } else if at.rows == MR {
                    TileInputs::Strided { a: &a.a[i + k0 * a.col..], step: a.col }
                } else {
                    TileInputs::Short { a: &a.a[i + k0 * a.col..], step: a.col, rows: at.rows }
                };
                tile_of::<S, MR, NV>(s, width, at, inputs, block, c, ldc);
            }
            j += width;
        }
        k0 += kc;
    }
}

/// Where one tile lies: rows `i..i + rows` (at most `MR`), registers of output `j..j + W`; what its sums start
/// from in the first block of the inner dimension (`None`: what `c` holds, in a later block).
#[derive(Clone, Copy)]
struct Tile<'a, V> {
    i: usize,
    rows: usize,
    j: usize,
    from: Option<Start<'a, V>>,
}

/// Where a tile's inputs lie.
#[derive(Clone, Copy)]
enum TileInputs<'a, const MR: usize> {
    /// One slice per row, holding the block's inner indices in order (a row-major left-hand side).
    Rows([&'a [f32]; MR]),
    /// Inner index `kk`'s `MR` inputs at `a[kk · step..][..MR]` (a left-hand side stored transposed).
    Strided { a: &'a [f32], step: usize },
    /// The same for a short tile of `rows` rows, which repeats its last row rather than read past the operand.
    Short { a: &'a [f32], step: usize, rows: usize },
}

/// The tile of `width` registers (1 to `NV`) with its inputs where they lie, each case a loop of its own.
#[inline(always)]
fn tile_of<S: Lanes, const MR: usize, const NV: usize>(
    s: S,
    width: usize,
    t: Tile<S::f32s>,
    inputs: TileInputs<MR>,
    b: &[S::f32s],
    c: &mut [S::f32s],
    ldc: usize,
) {
    macro_rules! tiles {
        ($w:expr) => {
            match inputs {
                TileInputs::Rows(rows) => {
                    let kc = b.len() / $w;
                    let rows: [&[f32]; MR] = std::array::from_fn(|r| &rows[r][..kc]);
                    tile::<S, MR, $w>(s, t, |kk| gather_run(|r| rows[r][kk]), b, c, ldc)
                }
                TileInputs::Strided { a, step } => tile::<S, MR, $w>(
                    s,
                    t,
                    |kk| {
                        let run = &a[kk * step..][..MR];
                        gather_run(|r| run[r])
                    },
                    b,
                    c,
                    ldc,
                ),
                TileInputs::Short { a, step, rows } => tile::<S, MR, $w>(
                    s,
                    t,
                    |kk| {
                        let run = &a[kk * step..][..rows];
                        gather_run(|r| run[r.min(rows - 1)])
                    },
                    b,
                    c,
                    ldc,
                ),
            }
        };
    }
    match width {
        1 => tiles!(1),
        2 if NV >= 2 => tiles!(2),
        3 if NV >= 3 => tiles!(3),
        _ => tiles!(NV),
    }
}

/// A tile's `MR` inputs at one inner index, `value(r)` for row `r`: a plain loop, which the compiler unrolls into
/// the tile's loop (`std::array::from_fn` was left as a call per inner index).
#[inline(always)]
fn gather_run<const MR: usize>(value: impl Fn(usize) -> f32) -> [f32; MR] {
    let mut run = [0.0; MR];
    for (r, v) in run.iter_mut().enumerate() {
        *v = value(r);
    }
    run
}

/// `MR` rows by `W` registers of `c`, accumulated in registers over an inner block: `input(k)` gives the tile's
/// `MR` inputs at inner index `k` and `b` holds the block's rows of `W` registers of the right-hand side. The sums
/// of a short tile's repeated rows are dropped.
#[inline(always)]
fn tile<S: Lanes, const MR: usize, const W: usize>(
    s: S,
    t: Tile<S::f32s>,
    input: impl Fn(usize) -> [f32; MR],
    b: &[S::f32s],
    c: &mut [S::f32s],
    ldc: usize,
) {
    let Tile { i, rows, j, from } = t;
    let mut acc = [[s.splat_f32s(0.0); W]; MR];
    match from {
        Some(Start::Zero) => {}
        Some(Start::Rows(bias)) => acc.iter_mut().for_each(|acc| acc.copy_from_slice(&bias[j..j + W])),
        None => {
            for (r, acc) in acc.iter_mut().enumerate().take(rows) {
                acc.copy_from_slice(&c[(i + r) * ldc + j..(i + r) * ldc + j + W]);
            }
        }
    }
    let (b, _) = b.as_chunks::<W>();
    for (kk, bk) in b.iter().enumerate() {
        let ak = input(kk);
        for (acc, &av) in acc.iter_mut().zip(&ak) {
            let av = s.splat_f32s(av);
            for (acc, &bv) in acc.iter_mut().zip(bk) {
                *acc = fma(s, av, bv, *acc);
            }
        }
    }
    for (r, acc) in acc.iter().enumerate().take(rows) {
        c[(i + r) * ldc + j..(i + r) * ldc + j + W].copy_from_slice(acc);
    }
}

/// The hidden unit's activation. NaN propagates as in libtorch.
#[inline(always)]
fn activate<S: Lanes>(s: S, a: Activation, v: S::f32s) -> S::f32s {
    match a {
        Activation::Relu => max_keep_nan(s, s.splat_f32s(0.0), v),
        Activation::LeakyRelu => max_keep_nan(s, s.mul_f32s(v, s.splat_f32s(LEAKY_RELU_SLOPE)), v),
        Activation::Tanh => crate::math::tanh(s, v),
        Activation::Sigmoid => crate::math::sigmoid(s, v),
    }
}

/// `dh ·` the activation's derivative at output `y` (libtorch's backward formulas, in terms of the output).
#[inline(always)]
fn derivative(a: Activation, dh: f32, y: f32) -> f32 {
    match a {
        Activation::Relu => {
            if y > 0.0 {
                dh
            } else {
                0.0
            }
        }
        Activation::LeakyRelu => {
            if y > 0.0 {
                dh
            } else {
                dh * LEAKY_RELU_SLOPE
            }
        }
        Activation::Tanh => dh * (1.0 - y * y),
        Activation::Sigmoid => dh * (y * (1.0 - y)),
    }
}

/// `dh ·` the activation's derivative at outputs `y`, a register at a time: `derivative`'s arithmetic, each
/// activation's loop of its own.
#[inline(always)]
fn derivatives<S: Lanes>(s: S, a: Activation, dh: &mut [S::f32s], y: &[S::f32s]) {
    let (zero, one) = (s.splat_f32s(0.0), s.splat_f32s(1.0));
    let pairs = dh.iter_mut().zip(y);
    match a {
        Activation::Relu => pairs.for_each(|(d, &y)| *d = s.select_f32s(s.greater_than_f32s(y, zero), *d, zero)),
        Activation::LeakyRelu => pairs.for_each(|(d, &y)| {
            *d = s.select_f32s(s.greater_than_f32s(y, zero), *d, s.mul_f32s(*d, s.splat_f32s(LEAKY_RELU_SLOPE)))
        }),
        Activation::Tanh => pairs.for_each(|(d, &y)| *d = s.mul_f32s(*d, s.sub_f32s(one, s.mul_f32s(y, y)))),
        Activation::Sigmoid => pairs.for_each(|(d, &y)| *d = s.mul_f32s(*d, s.mul_f32s(y, s.sub_f32s(one, y)))),
    }
}

struct Forward<'a> {
    k: &'a Dense,
    p: &'a DensePacked,
    x: &'a [f32],
    rows: &'a [usize],
    masks: Option<&'a [&'a [f32]]>,
    hid: &'a mut [f32],
    pred: &'a mut [f32],
}

impl Kernel for Forward<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let Forward { k, p, x, rows, masks, hid, pred } = self;
        let count = rows.len();
        let n_in = k.sizes[0];
        let xs = gather(x, rows, n_in);
        let last = k.layers() - 1;
        let mut out = vec![0.0f32; count * k.padded[last + 1]];
        // Each hidden layer's `[CHUNK][padded width]` region of `hid`, then the output's.
        let mut targets: Vec<&mut [f32]> = Vec::with_capacity(k.layers());
        let mut rest = hid;
        for &width in &k.padded[1..k.layers()] {
            let (this, after) = std::mem::take(&mut rest).split_at_mut(width * CHUNK);
            targets.push(this);
            rest = after;
        }
        targets.push(&mut out);
        for (l, layer) in p.layers.iter().enumerate() {
            let width = k.padded[l + 1];
            let (done, todo) = targets.split_at_mut(l);
            let input = match done.last() {
                None => Operand { a: &xs, row: n_in, col: 1 },
                Some(prev) => Operand { a: prev, row: k.padded[l], col: 1 },
            };
            let (c, _) = S::as_mut_simd_f32s(&mut todo[0][..count * width]);
            let (bias, _) = S::as_simd_f32s(&layer.b);
            let nv = width / S::F32_LANES;
            let (w, _) = S::as_simd_f32s(&layer.w);
            gemm(s, count, nv, k.sizes[l], input, w, Start::Rows(bias), c, nv);
            if l == last {
                break;
            }
            for v in c.iter_mut() {
                *v = activate(s, k.activation, *v);
            }
            if let Some(masks) = masks {
                let real = k.sizes[l + 1];
                for (y, m) in todo[0].chunks_exact_mut(width).zip(masks[l].chunks_exact(real)).take(count) {
                    for (y, &m) in y.iter_mut().zip(m) {
                        *y *= m;
                    }
                }
            }
        }
        let (o, po) = (k.sizes[last + 1], k.padded[last + 1]);
        for (dst, src) in pred.chunks_exact_mut(o).zip(out.chunks_exact(po)).take(count) {
            dst.copy_from_slice(&src[..o]);
        }
    }
}

struct Backward<'a> {
    k: &'a Dense,
    p: &'a DensePacked,
    x: &'a [f32],
    rows: &'a [usize],
    masks: Option<&'a [&'a [f32]]>,
    hid: &'a [f32],
    g: &'a [f32],
    part: &'a mut [f32],
}

impl Kernel for Backward<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let Backward { k, p, x, rows, masks, hid, g, part } = self;
        let count = rows.len();
        let n_in = k.sizes[0];
        let xs = gather(x, rows, n_in);
        let last = k.layers() - 1;
        // The gradient with respect to the current layer's sums, `[count][padded width]`.
        let (o, po) = (k.sizes[last + 1], k.padded[last + 1]);
        let mut dz = vec![0.0f32; count * po];
        for (dst, src) in dz.chunks_exact_mut(po).zip(g.chunks_exact(o)) {
            dst[..o].copy_from_slice(src);
        }
        let mut panels = Vec::new();
        for l in (0..=last).rev() {
            let (n, width) = (k.sizes[l], k.padded[l + 1]);
            let nv = width / S::F32_LANES;
            let at = k.grad_offset(l);
            let grad = &mut part[at..at + (n + 1) * width];
            let (dw, db) = grad.split_at_mut(n * width);
            let (dzv, _) = S::as_simd_f32s(&dz);
            to_panels(&dz, count, width, S::F32_LANES, k.panel, &mut panels);
            let (dz_panels, _) = S::as_simd_f32s(&panels);
            // dW = inputsᵀ · dz over the chunk's rows; db = the sum of dz's rows, in row order.
            let inputs = if l == 0 {
                Operand { a: &xs, row: 1, col: n_in }
            } else {
                Operand { a: &hid[hidden_range(k, l - 1)], row: 1, col: k.padded[l] }
            };
            let (dwv, _) = S::as_mut_simd_f32s(dw);
            gemm(s, n, nv, count, inputs, dz_panels, Start::Zero, dwv, nv);
            let (dbv, _) = S::as_mut_simd_f32s(db);
            dbv.fill(s.splat_f32s(0.0));
            for row in dzv.chunks_exact(nv) {
                for (d, &v) in dbv.iter_mut().zip(row) {
                    *d = s.add_f32s(*d, v);
                }
            }
            if l == 0 {
                break;
            }
            // The previous layer's output gradient da = dz · Wᵀ, then its sums' gradient.
            let pw = k.padded[l];
            let mut da = vec![0.0f32; count * pw];
            let (dav, _) = S::as_mut_simd_f32s(&mut da);
            let (wt, _) = S::as_simd_f32s(&p.layers[l].wt);
            let pv = pw / S::F32_LANES;
            gemm(s, count, pv, k.sizes[l + 1], Operand { a: &dz, row: width, col: 1 }, wt, Start::Zero, dav, pv);
            let ys = &hid[hidden_range(k, l - 1)];
            let real = k.sizes[l];
            for (r, (da, y)) in da.chunks_exact_mut(pw).zip(ys.chunks_exact(pw)).enumerate() {
                match masks {
                    // The kept activation is y · m: its gradient reaches y times m, at y = kept / m.
                    Some(masks) => {
                        let m = &masks[l - 1][r * real..(r + 1) * real];
                        for ((d, &kept), &m) in da.iter_mut().zip(y).zip(m) {
                            let y = if m != 0.0 { kept / m } else { 0.0 };
                            *d = derivative(k.activation, *d * m, y);
                        }
                    }
                    None => {
                        let ((dv, _), (yv, _)) = (S::as_mut_simd_f32s(da), S::as_simd_f32s(y));
                        derivatives(s, k.activation, dv, yv);
                    }
                }
                da[real..].fill(0.0);
            }
            dz = da;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fixtures::{act, Lcg};

    /// Predictions and the gradient of Σ g · pred (weights `[in, out]` then biases, per layer), by the chain rule in
    /// f64, one row at a time.
    fn reference(
        sizes: &[usize],
        a: Activation,
        params: &[(Vec<f32>, Vec<f32>)],
        xs: &[f32],
        masks: Option<&[Vec<f32>]>,
        g: &[f32],
    ) -> (Vec<f64>, Vec<Vec<f64>>) {
        let layers = sizes.len() - 1;
        let rows = xs.len() / sizes[0];
        let o = sizes[layers];
        let mut pred = vec![0.0; rows * o];
        let mut grads: Vec<Vec<f64>> = (0..layers).map(|l| vec![0.0; (sizes[l] + 1) * sizes[l + 1]]).collect();
        for r in 0..rows {
            // Forward, keeping every layer's output (masked) and its activation's slope.
            let mut outs = vec![xs[r * sizes[0]..(r + 1) * sizes[0]].iter().map(|&v| v as f64).collect::<Vec<_>>()];
            let mut slopes = Vec::new();
            for (l, (w, b)) in params.iter().enumerate() {
                let (n, m) = (sizes[l], sizes[l + 1]);
                let prev = &outs[l];
                let z: Vec<f64> =
                    (0..m).map(|j| b[j] as f64 + (0..n).map(|i| prev[i] * w[i * m + j] as f64).sum::<f64>()).collect();
                if l == layers - 1 {
                    outs.push(z);
                    break;
                }
                let mask = |j: usize| masks.map_or(1.0, |ms| ms[l][r * m + j] as f64);
                let h = 1e-6;
                slopes.push((0..m).map(|j| (act(a, z[j] + h) - act(a, z[j] - h)) / (2.0 * h) * mask(j)).collect());
                outs.push((0..m).map(|j| act(a, z[j]) * mask(j)).collect());
            }
            pred[r * o..(r + 1) * o].copy_from_slice(&outs[layers]);
            let mut dz: Vec<f64> = g[r * o..(r + 1) * o].iter().map(|&v| v as f64).collect();
            for l in (0..layers).rev() {
                let (n, m) = (sizes[l], sizes[l + 1]);
                for i in 0..n {
                    for j in 0..m {
                        grads[l][i * m + j] += outs[l][i] * dz[j];
                    }
                }
                for j in 0..m {
                    grads[l][n * m + j] += dz[j];
                }
                if l > 0 {
                    let w = &params[l].0;
                    let slope: &Vec<f64> = &slopes[l - 1];
                    dz = (0..n).map(|i| (0..m).map(|j| dz[j] * w[i * m + j] as f64).sum::<f64>() * slope[i]).collect();
                }
            }
        }
        (pred, grads)
    }

    fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
        assert_eq!(got.len(), want.len(), "{what}: length");
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-3);
        for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
            assert!((g as f64 - w).abs() <= tol * scale, "{what}[{i}]: {g} against {w} (scale {scale})");
        }
    }

    fn check(path: SimdPath, sizes: &[usize], a: Activation, count: usize, dropout: bool, rng: &mut Lcg) {
        let layers = sizes.len() - 1;
        let k = Dense::new(path, sizes, a).expect("a network with hidden layers");
        let params: Vec<(Vec<f32>, Vec<f32>)> = (0..layers)
            .map(|l| {
                let scale = 1.5 / (sizes[l] as f32).sqrt();
                (rng.vec(sizes[l] * sizes[l + 1], scale), rng.vec(sizes[l + 1], 0.3))
            })
            .collect();
        let data = 300;
        let x = rng.vec(data * sizes[0], 1.0);
        let rows: Vec<usize> = (0..count).map(|r| (r * 37 + 5) % data).collect();
        let masks: Option<Vec<Vec<f32>>> = dropout.then(|| {
            (1..layers)
                .map(|l| (0..count * sizes[l]).map(|_| if rng.next() < -0.2 { 0.0 } else { 1.0 / 0.6 }).collect())
                .collect()
        });
        let g = rng.vec(count * sizes[layers], 1.0);
        let views: Vec<LayerParams> = params.iter().map(|(w, b)| (&w[..], &b[..])).collect();
        let packed = k.pack(&views);
        let mask_views: Option<Vec<&[f32]>> = masks.as_ref().map(|m| m.iter().map(|v| &v[..]).collect());
        let mut hid = vec![f32::NAN; k.hidden_len()];
        let mut pred = vec![0.0; count * sizes[layers]];
        k.forward(&packed, &x, &rows, mask_views.as_deref(), &mut hid, &mut pred);
        let mut part = vec![f32::NAN; k.grad_len()];
        k.backward(&packed, &x, &rows, mask_views.as_deref(), &hid, &g, &mut part);
        let xs = gather(&x, &rows, sizes[0]);
        let (want_pred, want_grads) = reference(sizes, a, &params, &xs, masks.as_deref(), &g);
        let what = format!("{path} {sizes:?} {a:?} ({count} rows, dropout {dropout})");
        assert_close(&format!("{what} pred"), &pred, &want_pred, 1e-5);
        for (l, want) in want_grads.iter().enumerate() {
            let (n, m) = (sizes[l], sizes[l + 1]);
            let (mut dw, mut db) = (vec![0.0; n * m], vec![0.0; m]);
            k.unpack_grad(&part, l, &mut dw, &mut db);
            let got: Vec<f32> = dw.into_iter().chain(db).collect();
            // ReLU's kink and the f64 slope's finite difference agree except within 1e-6 of 0, which random
            // sums do not hit.
            assert_close(&format!("{what} layer {l} grad"), &got, want, 1e-4);
        }
    }

    const ACTIVATIONS: [Activation; 4] =
        [Activation::Relu, Activation::LeakyRelu, Activation::Tanh, Activation::Sigmoid];

    #[test]
    fn forward_and_backward_match_the_chain_rule_in_f64_at_every_depth_path_and_activation() {
        // Depths 1–4, widths not multiples of any lane count, inputs beyond a tile's rows; row counts through full
        // and short tiles.
        let shapes: [&[usize]; 6] = [
            &[5, 37, 3],
            &[12, 19, 23, 8],
            &[3, 33, 9, 17, 2],
            &[7, 13, 29, 11, 21, 4],
            &[1, 1, 1, 1],
            &[16, 40, 40, 9],
        ];
        let mut rng = Lcg(11);
        for path in crate::testing::paths("dense::forward_and_backward") {
            for (si, sizes) in shapes.iter().enumerate() {
                for (ai, &a) in ACTIVATIONS.iter().enumerate() {
                    let count = [1, 7, 13, CHUNK, 100, 64][(si + ai) % 6];
                    check(path, sizes, a, count, (si + ai) % 2 == 0, &mut rng);
                }
            }
        }
    }

    #[test]
    fn wide_layers_span_several_blocks_of_the_inner_dimension() {
        // 300 inputs to the middle layer: two blocks of KC, the second partial.
        let mut rng = Lcg(3);
        for path in crate::testing::paths("dense::wide_layers") {
            check(path, &[6, 300, 70, 5], Activation::Tanh, 21, false, &mut rng);
        }
    }

    #[test]
    fn a_nan_input_reaches_the_predictions_on_every_path() {
        for path in crate::testing::paths("dense::a_nan_input_reaches_the_predictions") {
            for a in ACTIVATIONS {
                let k = Dense::new(path, &[2, 9, 5, 1], a).unwrap();
                let (w1, b1, w2, b2, w3, b3) = ([0.5; 18], [0.1; 9], [0.2; 45], [0.0; 5], [0.3; 5], [0.0]);
                let p = k.pack(&[(&w1, &b1), (&w2, &b2), (&w3, &b3)]);
                let (mut hid, mut pred) = (vec![0.0; k.hidden_len()], vec![0.0; 2]);
                k.forward(&p, &[1.0, 2.0, f32::NAN, 1.0], &[0, 1], None, &mut hid, &mut pred);
                assert!(pred[0].is_finite() && pred[1].is_nan(), "{path} {a:?}: {pred:?}");
            }
        }
    }

    fn view(p: &[(Vec<f32>, Vec<f32>)]) -> Vec<LayerParams<'_>> {
        p.iter().map(|(w, b)| (&w[..], &b[..])).collect()
    }

    #[test]
    fn packing_into_a_used_buffer_gives_a_fresh_packing() {
        let mut rng = Lcg(9);
        for path in crate::testing::paths("dense::packing_into_a_used_buffer") {
            let sizes = [5, 37, 19, 3];
            let k = Dense::new(path, &sizes, Activation::Tanh).unwrap();
            let params = |rng: &mut Lcg| -> Vec<(Vec<f32>, Vec<f32>)> {
                sizes.windows(2).map(|w| (rng.vec(w[0] * w[1], 1.0), rng.vec(w[1], 1.0))).collect()
            };
            let (first, second) = (params(&mut rng), params(&mut rng));
            let mut used = k.pack(&view(&first));
            k.pack_into(&view(&second), &mut used);
            let fresh = k.pack(&view(&second));
            for (u, f) in used.layers.iter().zip(&fresh.layers) {
                assert!(u.w == f.w && u.wt == f.wt && u.b == f.b, "{path}: a layer differs");
            }
        }
    }

    #[test]
    fn networks_without_a_hidden_layer_or_with_an_empty_one_are_refused() {
        let path = SimdPath::best();
        assert!(Dense::new(path, &[4, 2], Activation::Relu).is_none());
        assert!(Dense::new(path, &[4, 0, 2], Activation::Relu).is_none());
        assert!(Dense::new(path, &[4, 3, 5, 2], Activation::Relu).is_some());
    }
}

#[cfg(test)]
mod timing {
    use super::*;
    use crate::fixtures::Lcg;

    /// `cargo test -p moldy-kernels --release dense::timing -- --ignored --nocapture`: one thread's rate of a chunk's
    /// forward and backward against the path's FMA peak (not a pass/fail test).
    #[test]
    #[ignore]
    fn chunk_rates() {
        let mut rng = Lcg(5);
        for sizes in [&[12usize, 256, 256, 8][..], &[12, 1024, 1024, 8], &[6, 128, 128, 2]] {
            for path in SimdPath::all() {
                let k = Dense::new(path, sizes, Activation::Relu).unwrap();
                let params: Vec<(Vec<f32>, Vec<f32>)> =
                    sizes.windows(2).map(|w| (rng.vec(w[0] * w[1], 0.1), rng.vec(w[1], 0.1))).collect();
                let views: Vec<LayerParams> = params.iter().map(|(w, b)| (&w[..], &b[..])).collect();
                let p = k.pack(&views);
                let x = rng.vec(CHUNK * sizes[0], 1.0);
                let rows: Vec<usize> = (0..CHUNK).collect();
                let g = rng.vec(CHUNK * sizes[sizes.len() - 1], 1.0);
                let (mut hid, mut pred, mut part) =
                    (vec![0.0; k.hidden_len()], vec![0.0; CHUNK * 8], vec![0.0; k.grad_len()]);
                let macs: usize = sizes.windows(2).map(|w| w[0] * w[1]).sum();
                let reps = (2e9 / (6.0 * (macs * CHUNK) as f64)).ceil() as usize;
                // On the thread's CPU clock where it can be read: the other core's jobs do not count.
                let best = |f: &mut dyn FnMut()| crate::peak::best_seconds(5, true, || (0..reps).for_each(|_| f()));
                let fwd = best(&mut || k.forward(&p, &x, &rows, None, &mut hid, &mut pred));
                let bwd = best(&mut || k.backward(&p, &x, &rows, None, &hid, &g, &mut part));
                let peak = crate::peak::fma_peak(path, 1, 1 << 22, 3);
                let rate = |secs: f64, per_mac: f64| per_mac * (macs * CHUNK * reps) as f64 / secs / 1e9;
                eprintln!(
                    "{sizes:?} {path}: forward {:.1} GFLOP/s, backward {:.1} GFLOP/s, peak {peak:.1} GFLOP/s \
                     ({:.0} % and {:.0} %)",
                    rate(fwd, 2.0),
                    rate(bwd, 4.0),
                    100.0 * rate(fwd, 2.0) / peak,
                    100.0 * rate(bwd, 4.0) / peak
                );
            }
        }
    }
}
