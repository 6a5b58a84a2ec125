//! tanh (a rational function) and the logistic sigmoid (on e^x) for the kernels: libm's scalar calls cost several
//! times the layer they follow. On every path both are within a few units in the last place of the exact value
//! (sigmoid for x > −80; below it returns about 1e-35), keep NaN (a diverging model must still be seen to diverge)
//! and saturate cleanly.

use crate::path::{fma, max_keep_nan, min_keep_nan, Kernel, Lanes, SimdPath};

/// ln 2 split so that `k · LN2_HI` is exact for every `k` `exp_parts` meets (LN2_HI has 9 significant bits).
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;

/// 1/(n + 1)! for n = 6 down to 1: Horner's order for (e^r − 1) / r = 1 + r/2! + r²/3! + … + r⁶/7!.
const EXPM1_TAYLOR: [f32; 6] = [1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5];

/// 1.5 · 2^23: adding it to a float under 2^22 in magnitude rounds it to the nearest integer k, which then sits in
/// the sum's low mantissa bits (its last bit is worth 1).
const ROUNDING: f32 = 12_582_912.0;

/// `(2^k, e^r − 1)` with `e^x = 2^k · e^r`, for x in [-87, 80] (the callers clamp): k = round(x / ln 2),
/// |r| ≤ ln 2 / 2, and e^r − 1 = r · (its Taylor series to r^7), truncated under 1e-8 relative. Keeping the − 1
/// apart is what spares tanh near 0 the cancellation of `e^x − 1`.
#[inline(always)]
fn exp_parts<S: Lanes>(s: S, x: S::f32s) -> (S::f32s, S::f32s) {
    let rounding = s.splat_f32s(ROUNDING);
    let shifted = fma(s, x, s.splat_f32s(std::f32::consts::LOG2_E), rounding);
    let k = s.sub_f32s(shifted, rounding);
    let r = fma(s, k, s.splat_f32s(-LN2_HI), x);
    let r = fma(s, k, s.splat_f32s(-LN2_LO), r);
    let mut p = s.splat_f32s(EXPM1_TAYLOR[0]);
    for &c in &EXPM1_TAYLOR[1..] {
        p = fma(s, p, r, s.splat_f32s(c));
    }
    let p = fma(s, p, r, s.splat_f32s(1.0));
    // 2^k from its bits: k's integer sits in the low bits of `shifted`, so bits(shifted) − bits(ROUNDING) = k, and
    // (k + 127) << 23 is 2^k for the k in range. A NaN x gives some 2^k, but a NaN e^r − 1 beside it.
    let k_bits = s.sub_u32s(s.transmute_u32s_f32s(shifted), s.splat_u32s(ROUNDING.to_bits()));
    let biased = s.add_u32s(k_bits, s.splat_u32s(127));
    let two_k = s.transmute_f32s_u32s(s.wrapping_dyn_shl_u32s(biased, s.splat_u32s(23)));
    (two_k, s.mul_f32s(p, r))
}

/// tanh x = x · P(x²) / Q(x²) on |x| ≤ [`TANH_CLAMP`], with P of degree 6 and Q of degree 3 (`TANH_P`, `TANH_Q`,
/// fitted by `scripts/fit-tanh.py`): fewer operations than e^x's route (two thirds), and no bit tricks. P(0) = 1
/// keeps tanh x = x for tiny x (subnormals too), and the product x · P / Q keeps tanh odd.
#[inline(always)]
pub fn tanh<S: Lanes>(s: S, x: S::f32s) -> S::f32s {
    // Past |x| = 9.02, tanh is ±1 in f32; the clamp keeps P and Q finite and a NaN a NaN.
    let c = s.splat_f32s(TANH_CLAMP);
    let x = max_keep_nan(s, s.splat_f32s(-TANH_CLAMP), min_keep_nan(s, c, x));
    let x2 = s.mul_f32s(x, x);
    let mut p = s.splat_f32s(TANH_P[TANH_P.len() - 1]);
    for &k in TANH_P[..TANH_P.len() - 1].iter().rev() {
        p = fma(s, p, x2, s.splat_f32s(k));
    }
    let mut q = s.splat_f32s(TANH_Q[TANH_Q.len() - 1]);
    for &k in TANH_Q[..TANH_Q.len() - 1].iter().rev() {
        q = fma(s, q, x2, s.splat_f32s(k));
    }
    let t = s.div_f32s(s.mul_f32s(x, p), q);
    // Rounding may leave the ratio a unit past ±1 near the clamp.
    let one = s.splat_f32s(1.0);
    max_keep_nan(s, s.splat_f32s(-1.0), min_keep_nan(s, one, t))
}

/// Where `tanh` stops following x: tanh 10 is 1 − 4e-9, which is 1 in f32.
const TANH_CLAMP: f32 = 10.0;
/// P's coefficients from x⁰ up, fitted for the least worst relative error over [0, 10] (Lawson's weighting of
/// least squares on the linearized error), with P(0) fixed at 1.
const TANH_P: [f32; 7] =
    [1.0, 0.130_415_71, 0.003_056_670_5, 1.066_486_9e-5, -1.828_405_5e-8, 4.375_52e-11, -6.273_847e-14];
/// Q's coefficients from x⁰ up.
const TANH_Q: [f32; 4] = [1.0, 0.463_748_93, 0.024_306_513, 2.477_555_2e-4];

/// 1 / (1 + e^{-x}) of every lane.
#[inline(always)]
pub fn sigmoid<S: Lanes>(s: S, x: S::f32s) -> S::f32s {
    // Past these bounds the result is 0 or 1 to within 2e-35 absolute.
    let neg = s.sub_f32s(s.splat_f32s(0.0), x);
    let clamped = max_keep_nan(s, s.splat_f32s(-87.0), min_keep_nan(s, s.splat_f32s(80.0), neg));
    let (two_k, em1) = exp_parts(s, clamped);
    // 1 + e^{-x} = 2^k (e^r − 1) + (2^k + 1).
    let denominator = fma(s, two_k, em1, s.add_f32s(two_k, s.splat_f32s(1.0)));
    s.div_f32s(s.splat_f32s(1.0), denominator)
}

/// Which function `apply` computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Function {
    Tanh,
    Sigmoid,
}

struct Apply<'a> {
    function: Function,
    values: &'a mut [f32],
}

impl Kernel for Apply<'_> {
    type Output = ();
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) {
        let (body, tail) = S::as_mut_simd_f32s(self.values);
        for v in body {
            *v = match self.function {
                Function::Tanh => tanh(s, *v),
                Function::Sigmoid => sigmoid(s, *v),
            };
        }
        if !tail.is_empty() {
            let v = s.partial_load_f32s(tail);
            let y = match self.function {
                Function::Tanh => tanh(s, v),
                Function::Sigmoid => sigmoid(s, v),
            };
            s.partial_store_f32s(tail, y);
        }
    }
}

/// `function` of every value in place, on `path`.
pub fn apply(path: SimdPath, function: Function, values: &mut [f32]) {
    path.run(Apply { function, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dense sweep of [-30, 30], every power of two down to the smallest normal, and the edges.
    fn inputs() -> Vec<f32> {
        let mut xs: Vec<f32> = (-300_000..=300_000).map(|i| i as f32 * 1e-4).collect();
        for e in -126..5 {
            let p = 2f32.powi(e);
            xs.extend([p, -p, p * 1.37, -p * 1.37]);
        }
        xs.extend([0.0, -0.0, 0.5, -0.5, 0.4999999, 0.5000001, 9.9, 10.1, 80.0, 200.0, -200.0]);
        xs.extend([f32::MAX, f32::MIN, f32::INFINITY, f32::NEG_INFINITY]);
        xs
    }

    /// The worst error in units of the exact value's last place (f32 spacing at |exact|, the smallest normal's
    /// spacing below it), against f64's libm.
    fn worst_ulps(got: &[f32], xs: &[f32], exact: impl Fn(f64) -> f64) -> f64 {
        let mut worst: f64 = 0.0;
        for (&g, &x) in got.iter().zip(xs) {
            let e = exact(x as f64);
            let ulp = (e.abs().max(f32::MIN_POSITIVE as f64) as f32).to_bits();
            let spacing = (f32::from_bits(ulp + 1) - f32::from_bits(ulp)) as f64;
            let err = (g as f64 - e).abs() / spacing;
            assert!(err.is_finite(), "{x}: got {g}, exact {e}");
            worst = worst.max(err);
        }
        worst
    }

    fn on(path: SimdPath, function: Function, xs: &[f32]) -> Vec<f32> {
        let mut v = xs.to_vec();
        apply(path, function, &mut v);
        v
    }

    #[test]
    fn tanh_is_within_a_few_ulps_odd_saturating_and_keeps_nan_on_every_path() {
        for path in crate::testing::paths("math::tanh") {
            let xs = inputs();
            let got = on(path, Function::Tanh, &xs);
            let ulps = worst_ulps(&got, &xs, f64::tanh);
            // The rational function's own error is a third of a unit; the rest is rounding in P, Q and the
            // division, largest near tanh x = 1 (scripts/fit-tanh.py shows where), and largest on the paths
            // without a fused multiply-add. A 128-term f32 dot product before it rounds more.
            assert!(ulps <= 6.0, "{path} tanh: {ulps} ulps");
            for (&g, &x) in got.iter().zip(&xs) {
                assert_eq!(g.to_bits() >> 31, x.to_bits() >> 31, "{path}: tanh({x}) = {g} has the wrong sign");
                assert!(g.abs() <= 1.0);
            }
            let t = on(path, Function::Tanh, &[f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e-30, 0.3]);
            assert_eq!(&t[..2], &[1.0, -1.0], "{path}");
            assert!(t[2].is_nan(), "{path}");
            assert_eq!(t[3], 1e-30, "{path}");
        }
    }

    #[test]
    fn sigmoid_is_within_a_few_ulps_and_keeps_nan_on_every_path() {
        for path in crate::testing::paths("math::sigmoid") {
            // Below -80 the result is left at about 1e-35 (the clamp), which is a rounding error next to any
            // other hidden unit's output.
            let xs: Vec<f32> = inputs().into_iter().filter(|x| *x > -80.0).collect();
            let got = on(path, Function::Sigmoid, &xs);
            let ulps = worst_ulps(&got, &xs, |x| 1.0 / (1.0 + (-x).exp()));
            assert!(ulps <= 3.0, "{path} sigmoid: {ulps} ulps");
            let s = on(path, Function::Sigmoid, &[f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 0.0, 1.0]);
            assert_eq!(s[0], 1.0, "{path}");
            assert!(s[1] >= 0.0 && s[1] < 1e-34, "{path}");
            assert!(s[2].is_nan(), "{path}");
            assert_eq!(s[3], 0.5, "{path}");
        }
    }
}
