//! The fused rollout against f64 steps of the same network, on every path, shape and activation.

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
            layers: self.layers.iter().map(|l| (&l[0].0[..], &l[0].1[..], &l[n - 1].0[..], &l[n - 1].1[..])).collect(),
            middle: self.layers.iter().map(|l| l[1..n - 1].iter().map(|(w, b)| (&w[..], &b[..])).collect()).collect(),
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
                let raw = if i < nx { x[i] } else { u[i - nx].clamp(self.bounds[2][i - nx], self.bounds[3][i - nx]) };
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

/// Asserts that `kernel` rolls `model` out within `tolerance` of the f64 steps, with held and per-step commands,
/// on one thread and on three, and that the states move.
fn assert_matches(model: &Model, kernel: &FusedMlp, p: usize, h: usize, tolerance: f64) {
    let what = |held| {
        format!(
            "{} {}+{} {:?} {:?} held {held}",
            kernel.path_name(),
            model.nx,
            model.nu,
            model.widths,
            model.activation
        )
    };
    for held in [false, true] {
        for threads in [1, 3] {
            let (worst, moved) = compare(model, kernel, p, h, held, threads);
            assert!(worst < tolerance, "{}: differs from f64 by {worst}", what(held));
            assert!(moved > 0.01, "{}: the states do not move ({moved})", what(held));
        }
    }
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
            assert_matches(&model, &kernel, 37, 6, 2e-5);
        }
    }
}

/// Depths 2 to 4 at widths that are no whole number of lanes or register tiles, every activation, with enough
/// candidates for several panels per member (their blocks split unevenly, their last register tile short).
#[test]
fn deep_networks_match_f64_steps_on_every_path_depth_and_activation() {
    let cases: &[(usize, usize, Activation, bool, &[usize])] = &[
        (8, 4, Activation::Tanh, true, &[129, 37]),
        (3, 2, Activation::Relu, false, &[37, 129, 21]),
        (2, 1, Activation::Sigmoid, true, &[33, 17, 29, 37]),
        (8, 4, Activation::LeakyRelu, true, &[61, 61, 61, 61]),
        (5, 3, Activation::Tanh, false, &[24, 130, 11]),
    ];
    for path in crate::testing::paths("rollout::deep_networks_match_f64_steps") {
        for &(nx, nu, a, delta, widths) in cases {
            let model = Model::random(nx, nu, widths, a, delta, 2);
            let kernel = model.kernel(Precision::F32(path)).expect("the kernel takes the shape");
            // 211 candidates: 27 blocks of 8 lanes, 14 of 16 or 53 of 4, in panels of up to 8 blocks.
            assert_matches(&model, &kernel, 211, 4, 2e-5);
        }
    }
}

/// A middle layer of 1024 × 1024 (the widest of MoLDy's search spaces) runs on the kernel, on every path.
#[test]
fn a_1024_wide_middle_layer_matches_f64_steps_on_every_path() {
    for path in crate::testing::paths("rollout::a_1024_wide_middle_layer_matches_f64_steps") {
        for (a, widths) in [(Activation::Tanh, &[1024, 1024][..]), (Activation::Relu, &[1024, 1024, 37])] {
            let model = Model::random(8, 4, widths, a, true, 1);
            let kernel = model.kernel(Precision::F32(path)).expect("the kernel takes 1024 × 1024");
            // 19 candidates: more than one panel of 1024-wide layers on every lane width.
            assert_matches(&model, &kernel, 19, 3, 5e-5);
        }
    }
}

#[test]
fn the_fp16_rollout_stays_close_to_f64() {
    let Some(token) = crate::isa::testing::avx512_fp16_or_skip("rollout::the_fp16_rollout_stays_close_to_f64") else {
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
    // A deeper network's layers go to MAX_WIDTH; one hidden layer may be wider.
    let wide = Model::random(2, 1, &[256, MAX_WIDTH + 1], Activation::Relu, true, 1);
    assert!(wide.kernel(Precision::F32(path)).is_none());
    assert!(Model::random(2, 1, &[MAX_WIDTH, 8], Activation::Relu, true, 1).kernel(Precision::F32(path)).is_some());
    assert!(Model::random(2, 1, &[MAX_WIDTH + 1], Activation::Relu, true, 1).kernel(Precision::F32(path)).is_some());
    let nine = Model::random(9, 1, &[8], Activation::Relu, true, 1);
    assert!(nine.kernel(Precision::F32(path)).is_none());
    if let Some(token) = crate::isa::Avx512Fp16::detect() {
        let deep = Model::random(2, 1, &[16, 16], Activation::Relu, true, 1);
        assert!(deep.kernel(Precision::Half(token)).is_none(), "fp16 takes one hidden layer only");
    }
}
