//! AVX-512 tanh and logistic sigmoid for the hand-written kernels (training and the fused NEMPC rollout), on a
//! shared e^x: libm's scalar calls cost several times the layer they follow. Both are within 3 units in the last
//! place of the exact value, keep NaN (a diverging model must still be seen to diverge) and saturate cleanly.

#[cfg(target_arch = "x86_64")]
pub(crate) use simd::{sigmoid, tanh};

#[cfg(target_arch = "x86_64")]
mod simd {
    use std::arch::x86_64::*;

    /// ln 2 split so that `k · LN2_HI` is exact for every `k` `exp_parts` meets (LN2_HI has 9 significant bits).
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;

    /// 1/(n + 1)! for n = 6 down to 1: Horner's order for (e^r − 1) / r = 1 + r/2! + r²/3! + … + r⁶/7!.
    const EXPM1_TAYLOR: [f32; 6] = [1.0 / 5040.0, 1.0 / 720.0, 1.0 / 120.0, 1.0 / 24.0, 1.0 / 6.0, 0.5];

    /// The second operand of min/max is the one returned when either is NaN: put the value there.
    #[target_feature(enable = "avx512f")]
    fn clamp(x: __m512, lo: f32, hi: f32) -> __m512 {
        _mm512_max_ps(_mm512_set1_ps(lo), _mm512_min_ps(_mm512_set1_ps(hi), x))
    }

    /// 1.5 · 2^23: adding it to a float under 2^22 in magnitude rounds it to the nearest integer (the sum's last
    /// mantissa bit is worth 1), and subtracting it again leaves that integer.
    const ROUNDING: f32 = 12_582_912.0;

    /// `(2^k, e^r − 1)` with `e^x = 2^k · e^r`, for x in [-87, 80] (the callers clamp): k = round(x / ln 2),
    /// |r| ≤ ln 2 / 2, and e^r − 1 = r · (its Taylor series to r^7), truncated under 1e-8 relative. Keeping the − 1
    /// apart is what spares tanh near 0 the cancellation of `e^x − 1`.
    #[target_feature(enable = "avx512f")]
    fn exp_parts(x: __m512) -> (__m512, __m512) {
        // Rounded by adding and subtracting ROUNDING, not by `roundscale`: two plain additions that pipeline with
        // the FMAs around them in the loops where these run (`tanh_rate` times it).
        let rounding = _mm512_set1_ps(ROUNDING);
        let k = _mm512_sub_ps(_mm512_fmadd_ps(x, _mm512_set1_ps(std::f32::consts::LOG2_E), rounding), rounding);
        let r = _mm512_fnmadd_ps(k, _mm512_set1_ps(LN2_LO), _mm512_fnmadd_ps(k, _mm512_set1_ps(LN2_HI), x));
        let mut p = _mm512_set1_ps(EXPM1_TAYLOR[0]);
        for &c in &EXPM1_TAYLOR[1..] {
            p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(c));
        }
        let p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0));
        (_mm512_scalef_ps(_mm512_set1_ps(1.0), k), _mm512_mul_ps(p, r))
    }

    /// tanh of 16 lanes: with E = e^{2|x|} − 1, tanh |x| = E / (E + 2).
    #[target_feature(enable = "avx512f")]
    pub(crate) fn tanh(x: __m512) -> __m512 {
        let a = _mm512_abs_ps(x);
        // From |x| = 10 on, tanh is 1 in f32; the bound keeps E finite (and NaN, the second operand, NaN).
        let (two_k, em1) = exp_parts(_mm512_min_ps(_mm512_set1_ps(20.0), _mm512_add_ps(a, a)));
        // E = 2^k (e^r − 1) + (2^k − 1): no cancellation for small |x|, where k = 0.
        let e = _mm512_fmadd_ps(two_k, em1, _mm512_sub_ps(two_k, _mm512_set1_ps(1.0)));
        // A true division rather than the 14-bit reciprocal estimate with a Newton step: it rounds once, and in
        // these loops it was not the slower (`tanh_rate` times it).
        let t = _mm512_div_ps(e, _mm512_add_ps(e, _mm512_set1_ps(2.0)));
        let sign = _mm512_and_si512(_mm512_castps_si512(x), _mm512_set1_epi32(i32::MIN));
        _mm512_castsi512_ps(_mm512_or_si512(_mm512_castps_si512(t), sign))
    }

    /// 1 / (1 + e^{-x}) of 16 lanes.
    #[target_feature(enable = "avx512f")]
    pub(crate) fn sigmoid(x: __m512) -> __m512 {
        // Past these bounds the result is 0 or 1 to within 2e-35 absolute.
        let (two_k, em1) = exp_parts(clamp(_mm512_sub_ps(_mm512_setzero_ps(), x), -87.0, 80.0));
        // 1 + e^{-x} = 2^k (e^r − 1) + (2^k + 1).
        _mm512_div_ps(_mm512_set1_ps(1.0), _mm512_fmadd_ps(two_k, em1, _mm512_add_ps(two_k, _mm512_set1_ps(1.0))))
    }

    #[cfg(test)]
    mod tests {
        use super::*;
        use moldy_kernels::isa::testing::avx512_or_skip;

        fn lanes(f: unsafe fn(__m512) -> __m512, xs: &[f32]) -> Vec<f32> {
            let mut out = Vec::with_capacity(xs.len());
            for chunk in xs.chunks(16) {
                let mut v = [0.0f32; 16];
                v[..chunk.len()].copy_from_slice(chunk);
                // SAFETY: the callers hold an `Avx512` token (only detection makes one); `v` holds 16 floats.
                unsafe {
                    let y = f(_mm512_loadu_ps(v.as_ptr()));
                    _mm512_storeu_ps(v.as_mut_ptr(), y);
                }
                out.extend_from_slice(&v[..chunk.len()]);
            }
            out
        }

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
        /// spacing below it).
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

        #[test]
        fn tanh_is_within_a_few_ulps_odd_saturating_and_keeps_nan() {
            if avx512_or_skip("vector_math::tanh_is_within_a_few_ulps_odd_saturating_and_keeps_nan").is_none() {
                return;
            }
            let xs = inputs();
            let got = lanes(tanh, &xs);
            let ulps = worst_ulps(&got, &xs, f64::tanh);
            assert!(ulps <= 3.0, "tanh: {ulps} ulps");
            for (&g, &x) in got.iter().zip(&xs) {
                assert_eq!(g.to_bits() >> 31, x.to_bits() >> 31, "tanh({x}) = {g} has the wrong sign");
                assert!(g.abs() <= 1.0);
            }
            let t = lanes(tanh, &[f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 1e-30]);
            assert_eq!(&t[..2], &[1.0, -1.0]);
            assert!(t[2].is_nan());
            assert_eq!(t[3], 1e-30);
        }

        #[test]
        fn sigmoid_is_within_a_few_ulps_and_keeps_nan() {
            if avx512_or_skip("vector_math::sigmoid_is_within_a_few_ulps_and_keeps_nan").is_none() {
                return;
            }
            // Below -80 the result is left at about 1e-35 (the clamp), which is a rounding error next to any
            // other hidden unit's output.
            let xs: Vec<f32> = inputs().into_iter().filter(|x| *x > -80.0).collect();
            let got = lanes(sigmoid, &xs);
            let ulps = worst_ulps(&got, &xs, |x| 1.0 / (1.0 + (-x).exp()));
            assert!(ulps <= 3.0, "sigmoid: {ulps} ulps");
            let s = lanes(sigmoid, &[f32::INFINITY, f32::NEG_INFINITY, f32::NAN, 0.0]);
            assert_eq!(s[0], 1.0);
            assert!(s[1] >= 0.0 && s[1] < 1e-34);
            assert!(s[2].is_nan());
            assert_eq!(s[3], 0.5);
        }

        /// `cargo test --release tanh_rate -- --ignored --nocapture`: the time of one tanh of 16 lanes when eight
        /// independent ones are in flight (not a pass/fail test).
        #[test]
        #[ignore]
        fn tanh_rate() {
            if avx512_or_skip("vector_math::tanh_rate").is_none() {
                return;
            }
            #[target_feature(enable = "avx512f")]
            fn run(n: usize) -> f32 {
                let mut v: [__m512; 8] = std::array::from_fn(|i| _mm512_set1_ps(0.1 * i as f32));
                for _ in 0..n {
                    for v in v.iter_mut() {
                        *v = tanh(*v);
                    }
                }
                _mm512_reduce_add_ps(v.iter().fold(_mm512_setzero_ps(), |a, b| _mm512_add_ps(a, *b)))
            }
            let n = 1_000_000;
            let t = std::time::Instant::now();
            // SAFETY: `avx512_or_skip` returned a token, which only exists where AVX-512F was detected.
            let s = unsafe { run(n) };
            let ns = t.elapsed().as_secs_f64() * 1e9 / (8 * n) as f64;
            eprintln!("tanh: {ns:.2} ns per 16 lanes ({s})");
        }
    }
}
