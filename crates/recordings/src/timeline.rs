//! The time-series work that turns a recording's signals, each sampled at its own rate with jitter, into evenly
//! sampled sessions: find the spans every signal covers ([`common_spans`]), lay an even [`grid`] over each, resample
//! every signal onto it ([`interpolate`]), then smooth or differentiate the even samples ([`savitzky_golay`],
//! [`derivative`]) and flag suspicious samples ([`outliers`]).
//!
//! Everything here is plain `f64` slices in and out, so the caller decides what a signal is (a joint angle, a pressure)
//! and this module never needs to know.
//!
//! Functions whose result cannot fail for valid input ([`interpolate`], [`grid`], [`derivative`], [`common_spans`])
//! panic on input that breaks their documented preconditions: those are programming errors of the caller (unsorted
//! stamps, a query outside the data), not properties of a recording. [`savitzky_golay`] returns a [`TimelineError`],
//! because its parameters come from a user's configuration.

/// How [`interpolate`] fills in values between samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Interpolation {
    /// Straight lines between consecutive samples: never overshoots, but its derivative jumps at every sample.
    Linear,
    /// Fritsch–Carlson monotone piecewise cubic Hermite interpolation, as scipy's `PchipInterpolator`: continuously
    /// differentiable, exact on straight lines, and it never overshoots the data (it is monotone wherever the samples
    /// are, and flat at local extrema of the samples). The default, because learned dynamics need smooth derivatives
    /// but must not see ringing that the robot never did.
    #[default]
    Pchip,
}

/// Why a time-series operation refused its input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimelineError {
    /// The Savitzky–Golay window has an even number of samples, so it has no centre sample.
    #[error("savitzky-golay window of {window} samples is even: it must be odd so that it is centred on a sample")]
    EvenWindow {
        /// The window asked for.
        window: usize,
    },
    /// The Savitzky–Golay window is too short for the polynomial to smooth anything.
    #[error(
        "savitzky-golay window of {window} samples is too short for polynomial order {order}: it needs at least {} \
         samples, or the fit passes through every sample and smooths nothing",
        order.saturating_add(2)
    )]
    WindowTooShort {
        /// The window asked for.
        window: usize,
        /// The polynomial order asked for.
        order: usize,
    },
    /// The derivative asked of the Savitzky–Golay fit is above the polynomial's order, so it would be zero.
    #[error("savitzky-golay derivative {derivative} is above the polynomial order {order}, where it is always zero")]
    DerivativeAboveOrder {
        /// The derivative asked for.
        derivative: usize,
        /// The polynomial order asked for.
        order: usize,
    },
    /// The signal has fewer samples than one window, so no polynomial can be fitted to a full window.
    #[error("signal of {len} samples is shorter than the savitzky-golay window of {window} samples")]
    SignalShorterThanWindow {
        /// Samples in the signal.
        len: usize,
        /// The window asked for.
        window: usize,
    },
    /// The sample period is zero, negative or not finite.
    #[error("sample period {period} s is not a positive, finite number of seconds")]
    BadPeriod {
        /// The period given, in seconds.
        period: f64,
    },
}

/// The values at the times `at` of a series with values `v` sampled at the strictly increasing times `t`.
///
/// `at` must be sorted ascending, which lets one forward sweep find every interval: the cost is
/// O(`t.len()` + `at.len()`). A time in `at` equal to a sample time gets that sample's value exactly.
///
/// # Panics
///
/// When `t` and `v` differ in length, `t` has fewer than 2 samples or is not strictly increasing, `at` is not sorted
/// ascending, or a time in `at` lies outside [`t[0]`, `t[last]`] (or is NaN). These are errors of the caller:
/// [`common_spans`] and [`grid`] produce times that satisfy them, and extrapolating a recording would invent data.
pub fn interpolate(t: &[f64], v: &[f64], at: &[f64], method: Interpolation) -> Vec<f64> {
    assert_eq!(t.len(), v.len(), "interpolate: {} sample times but {} values", t.len(), v.len());
    assert!(t.len() >= 2, "interpolate: needs at least 2 samples, got {}", t.len());
    if let Some(i) = t.windows(2).position(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater)) {
        let (a, b) = (t[i], t[i + 1]);
        panic!("interpolate: sample times must increase strictly, but t[{i}] = {a} is followed by {b}");
    }
    let (first, last) = (t[0], t[t.len() - 1]);
    // PCHIP slopes are computed once for all knots; that is O(len) and keeps the sweep below simple.
    let slopes = match method {
        Interpolation::Linear => Vec::new(),
        Interpolation::Pchip => pchip_slopes(t, v),
    };
    let mut out = Vec::with_capacity(at.len());
    let mut k = 0; // the interval [t[k], t[k + 1]] holding the current query
    let mut previous = f64::NEG_INFINITY;
    for &x in at {
        assert!(x >= first && x <= last, "interpolate: time {x} lies outside the samples' [{first}, {last}]");
        assert!(x >= previous, "interpolate: query times must be sorted ascending, but {x} follows {previous}");
        previous = x;
        while k + 2 < t.len() && t[k + 1] <= x {
            k += 1;
        }
        // Exact values at the knots, whatever rounding the polynomial evaluation would add.
        let value = if x == t[k] {
            v[k]
        } else if x == t[k + 1] {
            v[k + 1]
        } else {
            let h = t[k + 1] - t[k];
            let s = x - t[k];
            let slope = (v[k + 1] - v[k]) / h;
            match method {
                Interpolation::Linear => v[k] + slope * s,
                Interpolation::Pchip => {
                    // The cubic Hermite piece in power form about t[k]: it matches the values and slopes at both ends.
                    let (d0, d1) = (slopes[k], slopes[k + 1]);
                    let c2 = (3.0 * slope - 2.0 * d0 - d1) / h;
                    let c3 = (d0 + d1 - 2.0 * slope) / (h * h);
                    v[k] + s * (d0 + s * (c2 + s * c3))
                }
            }
        };
        out.push(value);
    }
    out
}

/// The Fritsch–Carlson slopes at every knot, with scipy's `PchipInterpolator` rules so that results agree with it.
fn pchip_slopes(t: &[f64], v: &[f64]) -> Vec<f64> {
    let n = t.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let delta: Vec<f64> = v.windows(2).zip(&h).map(|(w, &h)| (w[1] - w[0]) / h).collect();
    if n == 2 {
        // One interval: the only shape-preserving cubic through two points is the straight line.
        return vec![delta[0]; 2];
    }
    let mut d = vec![0.0; n];
    for k in 1..n - 1 {
        let (before, after) = (delta[k - 1], delta[k]);
        // A local extremum or a flat stretch of the data: any non-zero slope would overshoot it.
        if before == 0.0 || after == 0.0 || before.signum() != after.signum() {
            continue;
        }
        // Weighted harmonic mean of the neighbouring secant slopes (Brodlie's weights, as scipy): it lies between
        // them, which keeps the piece monotone, and favours the slope of the shorter interval.
        let w1 = 2.0 * h[k] + h[k - 1];
        let w2 = h[k] + 2.0 * h[k - 1];
        d[k] = (w1 + w2) / (w1 / before + w2 / after);
    }
    d[0] = pchip_end_slope(h[0], h[1], delta[0], delta[1]);
    d[n - 1] = pchip_end_slope(h[n - 2], h[n - 3], delta[n - 2], delta[n - 3]);
    d
}

/// The slope at an end knot: the three-point one-sided estimate, clamped so that the end piece keeps the data's shape.
///
/// `h0` and `m0` are the width and secant slope of the end interval, `h1` and `m1` those of its neighbour.
fn pchip_end_slope(h0: f64, h1: f64, m0: f64, m1: f64) -> f64 {
    let d = ((2.0 * h0 + h1) * m0 - h0 * m1) / (h0 + h1);
    if d.signum() != m0.signum() || m0 == 0.0 {
        // A slope against the data's direction would overshoot at once.
        0.0
    } else if m0.signum() != m1.signum() && d.abs() > 3.0 * m0.abs() {
        // Beyond three times the secant slope the cubic overshoots the end interval (Fritsch–Carlson's bound).
        3.0 * m0
    } else {
        d
    }
}

/// The spans `(start, end)`, in time order, over which every signal has samples no further apart than `max_gap`.
///
/// Each signal covers [`t[0]`, `t[last]`] cut wherever two consecutive samples are more than `max_gap` apart (a gap of
/// exactly `max_gap` does not cut); the result is the intersection of what all signals cover. Spans of zero length
/// (a lone sample between two gaps, or two signals that only touch) are dropped, since nothing can be resampled on
/// them. No signals, or any signal with fewer than 2 samples, gives no spans. The cost is linear in the samples.
///
/// # Panics
///
/// When a signal's times decrease: recordings may store messages out of stamp order, and the caller must sort them
/// first, or gaps would be measured between the wrong samples.
pub fn common_spans(times: &[&[f64]], max_gap: f64) -> Vec<(f64, f64)> {
    let Some((first, rest)) = times.split_first() else {
        return Vec::new();
    };
    let mut common = covered_spans(first, max_gap);
    for t in rest {
        if common.is_empty() {
            break;
        }
        common = intersect_spans(&common, &covered_spans(t, max_gap));
    }
    common
}

/// The spans one signal covers, cut at gaps above `max_gap`, without zero-length spans.
fn covered_spans(t: &[f64], max_gap: f64) -> Vec<(f64, f64)> {
    let mut spans = Vec::new();
    let Some(&t0) = t.first() else {
        return spans;
    };
    let mut start = t0;
    for (i, w) in t.windows(2).enumerate() {
        assert!(
            w[1] >= w[0],
            "common_spans: times must be sorted ascending, but {} follows {} at sample {}",
            w[1],
            w[0],
            i + 1
        );
        if w[1] - w[0] > max_gap {
            if w[0] > start {
                spans.push((start, w[0]));
            }
            start = w[1];
        }
    }
    let end = t[t.len() - 1];
    if end > start {
        spans.push((start, end));
    }
    spans
}

/// The intersection of two sorted lists of disjoint spans, by one merge-like sweep over both.
fn intersect_spans(a: &[(f64, f64)], b: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        let start = a[i].0.max(b[j].0);
        let end = a[i].1.min(b[j].1);
        if end > start {
            out.push((start, end));
        }
        // The span that ends first cannot overlap anything further in the other list.
        if a[i].1 < b[j].1 {
            i += 1;
        } else {
            j += 1;
        }
    }
    out
}

/// An even grid `start`, `start + period`, … up to `end` inclusive; empty when `end < start`.
///
/// Each point is `start + k·period`, never a running sum, so rounding does not build up over a long session. An `end`
/// that is a whole number of periods after `start` up to rounding (a billionth of a period) gets its point, clamped
/// to `end`: the grid never leaves [`start`, `end`], so it can be passed straight to [`interpolate`] over a span.
///
/// # Panics
///
/// When `period` is not positive and finite, or `start` or `end` is not finite.
pub fn grid(start: f64, end: f64, period: f64) -> Vec<f64> {
    assert!(period > 0.0 && period.is_finite(), "grid: period {period} must be positive and finite");
    assert!(start.is_finite() && end.is_finite(), "grid: span [{start}, {end}] must be finite");
    if end < start {
        return Vec::new();
    }
    // The slack keeps `end` on the grid when (end - start) / period rounds just below a whole number.
    let mut steps = ((end - start) / period + 1e-9).floor() as usize;
    // For very long grids the division's rounding can exceed the slack; the explicit check settles it.
    while start + (steps + 1) as f64 * period <= end {
        steps += 1;
    }
    (0..=steps).map(|k| (start + k as f64 * period).min(end)).collect()
}

/// The Savitzky–Golay filter of an evenly spaced signal `v`: each output is the value (`derivative` 0) or the
/// `derivative`-th time derivative, per second given the sample `period` in seconds, of the polynomial of degree `order`
/// fitted by least squares to the `window` samples around it.
///
/// Interior samples use the fit centred on them (a convolution); the first and last `window / 2` samples use the fit to
/// the first and last `window` samples, evaluated at their positions (scipy's `savgol_filter` with `mode="interp"`), so
/// polynomials of degree up to `order` come out exactly everywhere, ends included. The cost is O(`v.len()`·`window`)
/// plus the O(`window`²·`order`) coefficient setup.
///
/// # Errors
///
/// When `window` is even or below `order + 2`, `derivative` is above `order`, `period` is not positive and finite, or
/// `v` is shorter than `window`.
pub fn savitzky_golay(
    v: &[f64],
    window: usize,
    order: usize,
    derivative: usize,
    period: f64,
) -> Result<Vec<f64>, TimelineError> {
    if window.is_multiple_of(2) {
        return Err(TimelineError::EvenWindow { window });
    }
    if window < order.saturating_add(2) {
        return Err(TimelineError::WindowTooShort { window, order });
    }
    if derivative > order {
        return Err(TimelineError::DerivativeAboveOrder { derivative, order });
    }
    if !(period > 0.0 && period.is_finite()) {
        return Err(TimelineError::BadPeriod { period });
    }
    if v.len() < window {
        return Err(TimelineError::SignalShorterThanWindow { len: v.len(), window });
    }
    let fit = PolynomialFit::new(window, order);
    let half = window / 2;
    let n = v.len();
    let dot = |weights: &[f64], samples: &[f64]| weights.iter().zip(samples).map(|(w, x)| w * x).sum::<f64>();
    let mut out = vec![0.0; n];
    let centre = fit.weights(0, derivative, period);
    for (i, y) in out.iter_mut().enumerate().take(n - half).skip(half) {
        *y = dot(&centre, &v[i - half..=i + half]);
    }
    let (head, tail) = (&v[..window], &v[n - window..]);
    for i in 0..half {
        // Sample i sits i - half samples from the centre of the first window; the last window mirrors that.
        let offset = i as isize - half as isize;
        out[i] = dot(&fit.weights(offset, derivative, period), head);
        out[n - 1 - i] = dot(&fit.weights(-offset, derivative, period), tail);
    }
    Ok(out)
}

/// The least-squares fit of a polynomial to one window of evenly spaced samples, as the linear map from the samples to
/// the polynomial's coefficients.
struct PolynomialFit {
    /// `coefficients[j][k]`: how much sample `k` of the window contributes to the coefficient of `u^j`.
    coefficients: Vec<Vec<f64>>,
    /// Samples either side of the centre.
    half: usize,
}

impl PolynomialFit {
    /// The fit of degree `order` to `window` samples (odd, more than `order`).
    ///
    /// Positions are scaled to u = offset / half in [−1, 1] so that the powers stay of order one: with raw offsets a
    /// 51-sample quartic would mix entries from 1 to 25⁸ and lose most of its digits. The least-squares problem is
    /// solved by QR (modified Gram–Schmidt, orthogonalised twice), which never forms the worse-conditioned normal
    /// equations.
    fn new(window: usize, order: usize) -> Self {
        let half = window / 2;
        let columns = order + 1;
        let u: Vec<f64> = (0..window).map(|k| (k as f64 - half as f64) / half as f64).collect();
        // q[j] is column j of Q (orthonormal) and r[j] column j of the upper-triangular R, with Vandermonde = Q·R.
        let mut q: Vec<Vec<f64>> = Vec::with_capacity(columns);
        let mut r: Vec<Vec<f64>> = Vec::with_capacity(columns);
        for power in 0..columns {
            let mut column: Vec<f64> = u.iter().map(|&x| x.powi(power as i32)).collect();
            let mut r_column = vec![0.0; columns];
            // The second pass restores the orthogonality that rounding erodes in the first.
            for _ in 0..2 {
                for (qi, ri) in q.iter().zip(r_column.iter_mut()) {
                    let projection: f64 = qi.iter().zip(&column).map(|(a, b)| a * b).sum();
                    *ri += projection;
                    column.iter_mut().zip(qi).for_each(|(c, a)| *c -= projection * a);
                }
            }
            let norm = column.iter().map(|c| c * c).sum::<f64>().sqrt();
            r_column[power] = norm;
            column.iter_mut().for_each(|c| *c /= norm);
            q.push(column);
            r.push(r_column);
        }
        // The pseudo-inverse R⁻¹·Qᵀ, by back-substitution one sample (one column of Qᵀ) at a time.
        let mut coefficients = vec![vec![0.0; window]; columns];
        for k in 0..window {
            for j in (0..columns).rev() {
                let known: f64 = (j + 1..columns).map(|l| r[l][j] * coefficients[l][k]).sum();
                coefficients[j][k] = (q[j][k] - known) / r[j][j];
            }
        }
        PolynomialFit { coefficients, half }
    }

    /// The weights that turn the window's samples into the `derivative`-th time derivative of the fitted polynomial at
    /// `offset` samples from the window's centre, with samples `period` seconds apart.
    fn weights(&self, offset: isize, derivative: usize, period: f64) -> Vec<f64> {
        let u = offset as f64 / self.half as f64;
        // d/dt = d/du · du/dt, and du/dt = 1 / (half·period) on the scaled axis.
        let scale = (self.half as f64 * period).powi(derivative as i32).recip();
        let window = 2 * self.half + 1;
        let mut weights = vec![0.0; window];
        for (j, row) in self.coefficients.iter().enumerate().skip(derivative) {
            // The derivative-th derivative of u^j is j!/(j − derivative)! · u^(j − derivative).
            let falling: f64 = (j - derivative + 1..=j).map(|f| f as f64).product();
            let basis = falling * u.powi((j - derivative) as i32) * scale;
            weights.iter_mut().zip(row).for_each(|(w, c)| *w += basis * c);
        }
        weights
    }
}

/// The first time derivative of an evenly spaced signal `v` with samples `period` seconds apart: central differences
/// inside, the one-sided second-order formula at the two ends, so the result is exact on quadratics everywhere. A
/// signal of 2 samples gets its one secant slope at both.
///
/// # Panics
///
/// When `v` has fewer than 2 samples (no slope exists), or `period` is not positive and finite.
pub fn derivative(v: &[f64], period: f64) -> Vec<f64> {
    assert!(v.len() >= 2, "derivative: needs at least 2 samples, got {}", v.len());
    assert!(period > 0.0 && period.is_finite(), "derivative: period {period} must be positive and finite");
    let n = v.len();
    if n == 2 {
        let slope = (v[1] - v[0]) / period;
        return vec![slope; 2];
    }
    let mut out = Vec::with_capacity(n);
    out.push((-3.0 * v[0] + 4.0 * v[1] - v[2]) / (2.0 * period));
    out.extend(v.windows(3).map(|w| (w[2] - w[0]) / (2.0 * period)));
    out.push((3.0 * v[n - 1] - 4.0 * v[n - 2] + v[n - 3]) / (2.0 * period));
    out
}

/// The indices, ascending, of the samples whose z-score |v − mean| / std exceeds `k`, with the population standard
/// deviation (as scipy's `zscore`).
///
/// A constant or empty signal has none (every z-score would be 0/0). A signal holding NaN or infinity has none
/// either, since its mean and deviation are not numbers: check finiteness first when a recording may hold them.
pub fn outliers(v: &[f64], k: f64) -> Vec<usize> {
    if v.is_empty() {
        return Vec::new();
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    // Two passes (mean, then spread about it) rather than Σx² − n·mean², which cancels badly for offset signals.
    let std = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    if !(std > 0.0 && std.is_finite()) {
        return Vec::new();
    }
    v.iter().enumerate().filter(|(_, x)| (*x - mean).abs() / std > k).map(|(i, _)| i).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64: a few lines of deterministic randomness, so the tests need no crate and never flake.
    struct Rng(u64);

    impl Rng {
        fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^ (z >> 31)
        }

        /// Uniform in [0, 1).
        fn uniform(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }

        /// Standard normal, by Box–Muller.
        fn normal(&mut self) -> f64 {
            let u1 = 1.0 - self.uniform(); // in (0, 1], so the log is finite
            let u2 = self.uniform();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// Times 0..=len-1 times `h`, each interior one moved by up to ±`jitter`·h, ends fixed.
    fn jittered(len: usize, h: f64, jitter: f64, rng: &mut Rng) -> Vec<f64> {
        (0..len)
            .map(|k| {
                let shift = if k == 0 || k == len - 1 { 0.0 } else { jitter * (2.0 * rng.uniform() - 1.0) };
                (k as f64 + shift) * h
            })
            .collect()
    }

    fn assert_close(actual: f64, expected: f64, tolerance: f64, what: &str) {
        assert!(
            (actual - expected).abs() <= tolerance,
            "{what}: got {actual}, expected {expected} (difference {}, tolerance {tolerance})",
            (actual - expected).abs()
        );
    }

    const METHODS: [Interpolation; 2] = [Interpolation::Linear, Interpolation::Pchip];

    #[test]
    fn interpolation_reproduces_a_straight_line_with_both_methods() {
        let mut rng = Rng(1);
        let t = jittered(30, 0.1, 0.4, &mut rng);
        let line = |x: f64| 2.5 * x - 1.0;
        let v: Vec<f64> = t.iter().map(|&x| line(x)).collect();
        let at = grid(t[0], t[29], 0.0037);
        for method in METHODS {
            for (x, y) in at.iter().zip(interpolate(&t, &v, &at, method)) {
                assert_close(y, line(*x), 1e-12, &format!("{method:?} at {x}"));
            }
        }
    }

    #[test]
    fn interpolation_returns_the_samples_at_the_knots() {
        let mut rng = Rng(2);
        let t = jittered(25, 0.3, 0.4, &mut rng);
        let v: Vec<f64> = (0..25).map(|_| rng.normal()).collect();
        for method in METHODS {
            assert_eq!(interpolate(&t, &v, &t, method), v, "{method:?}");
        }
    }

    #[test]
    fn two_samples_interpolate_as_a_straight_line() {
        let y = interpolate(&[1.0, 3.0], &[2.0, 6.0], &[1.0, 1.5, 2.0, 3.0], Interpolation::Pchip);
        for (got, want) in y.iter().zip([2.0, 3.0, 4.0, 6.0]) {
            assert_close(*got, want, 1e-12, "pchip on two samples");
        }
    }

    #[test]
    fn pchip_does_not_overshoot_a_step() {
        // A step with flat shoulders and an uneven rise: any cubic spline with free slopes rings around it.
        let t = [0.0, 1.0, 2.0, 2.2, 2.4, 5.0, 6.0, 7.0, 7.5, 9.0];
        let v = [0.0, 0.0, 0.0, 0.1, 0.9, 1.0, 1.0, 1.0, 1.0, 1.0];
        let at = grid(0.0, 9.0, 0.001);
        let y = interpolate(&t, &v, &at, Interpolation::Pchip);
        for (i, pair) in y.windows(2).enumerate() {
            assert!(pair[1] >= pair[0] - 1e-15, "not monotone at {}: {} then {}", at[i + 1], pair[0], pair[1]);
        }
        assert!(y.iter().all(|&y| (0.0..=1.0).contains(&y)), "overshoots [0, 1]");
        // Each piece stays within its two samples, which is what "no overshoot" means between knots.
        for (x, y) in at.iter().zip(&y) {
            let k = t.windows(2).position(|w| w[0] <= *x && *x <= w[1]).unwrap();
            assert!(*y >= v[k].min(v[k + 1]) - 1e-15 && *y <= v[k].max(v[k + 1]) + 1e-15, "leaves its piece at {x}");
        }
    }

    /// The largest jump in the one-sided difference quotients across the interior knots.
    fn largest_slope_jump(t: &[f64], v: &[f64], method: Interpolation) -> f64 {
        let eps = 1e-6;
        let mut worst: f64 = 0.0;
        for &knot in &t[1..t.len() - 1] {
            let y = interpolate(t, v, &[knot - eps, knot, knot + eps], method);
            let left = (y[1] - y[0]) / eps;
            let right = (y[2] - y[1]) / eps;
            worst = worst.max((left - right).abs());
        }
        worst
    }

    #[test]
    fn pchip_is_continuously_differentiable_at_the_knots() {
        let mut rng = Rng(3);
        let t = jittered(40, 0.25, 0.4, &mut rng);
        let v: Vec<f64> = t.iter().map(|&x| (1.3 * x).sin() + 0.3 * rng.normal()).collect();
        // The difference quotients differ from the slope by O(eps·curvature) ≈ 1e-5 here; a kink is of order 1.
        let pchip = largest_slope_jump(&t, &v, Interpolation::Pchip);
        assert!(pchip < 1e-3, "pchip slope jumps by {pchip} at a knot");
        // The same check does see the kinks of linear interpolation, so it has the power to fail.
        let linear = largest_slope_jump(&t, &v, Interpolation::Linear);
        assert!(linear > 0.1, "the check misses linear interpolation's kinks ({linear})");
    }

    /// The order p of PCHIP's convergence on sin over [0.3, 0.3 + 2π], as error ≈ C·h^p: the least-squares slope of
    /// log(error) against log(h) over 50 to 800 intervals (nine grids, each √2 finer). `jitter` moves each interior
    /// knot by up to ±that fraction of a step, and each error is averaged over `grids` such grids. One halving alone
    /// is a noisy measure, because where the sine's extrema fall between knots changes from grid to grid.
    /// Returns the orders of the max error and of the mean absolute error.
    fn pchip_sine_orders(jitter: f64, grids: usize, seed: u64) -> (f64, f64) {
        let mut rng = Rng(seed);
        let mut points = Vec::new(); // (log h, log max error, log mean error)
        for i in 0..9 {
            let intervals = (50.0 * 2f64.powf(i as f64 / 2.0)).round() as usize;
            let h = std::f64::consts::TAU / intervals as f64;
            let (mut max, mut mean) = (0.0, 0.0);
            for _ in 0..grids {
                let t: Vec<f64> = jittered(intervals + 1, h, jitter, &mut rng).into_iter().map(|x| x + 0.3).collect();
                let v: Vec<f64> = t.iter().map(|x| x.sin()).collect();
                let at = grid(t[0], t[intervals], 2e-4);
                let y = interpolate(&t, &v, &at, Interpolation::Pchip);
                let errors: Vec<f64> = at.iter().zip(&y).map(|(x, y)| (y - x.sin()).abs()).collect();
                max += errors.iter().cloned().fold(0.0, f64::max) / grids as f64;
                mean += errors.iter().sum::<f64>() / errors.len() as f64 / grids as f64;
            }
            points.push((h.ln(), max.ln(), mean.ln()));
        }
        let slope = |y: fn(&(f64, f64, f64)) -> f64| {
            let n = points.len() as f64;
            let (mx, my) = (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(y).sum::<f64>() / n);
            let covariance: f64 = points.iter().map(|p| (p.0 - mx) * (y(p) - my)).sum();
            covariance / points.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>()
        };
        (slope(|p| p.1), slope(|p| p.2))
    }

    #[test]
    fn pchip_converges_on_a_sine_like_h_cubed_on_an_even_grid_in_the_mean() {
        // The mean error goes like h³. The max error only like h²: beside an extremum f' is O(h), the harmonic mean of
        // the two secant slopes is off by O(h) there, and that costs O(h²) over a stretch of a few steps, PCHIP's price
        // for never overshooting (scipy's PchipInterpolator behaves the same).
        let (max_order, mean_order) = pchip_sine_orders(0.0, 1, 4);
        assert!(mean_order > 2.6, "mean error converges with order {mean_order}");
        assert!(max_order > 1.8, "max error converges with order {max_order}");
    }

    #[test]
    fn pchip_converges_on_a_sine_like_h_squared_on_a_jittered_grid() {
        // When neighbouring steps differ by O(h), as with random jitter, the Fritsch–Carlson slope (weights
        // 2h_k + h_(k−1) on δ_(k−1) and h_k + 2h_(k−1) on δ_k) is off by O(h) everywhere: with
        // δ_(k−1) ≈ f' − h_(k−1)·f''/2 and δ_k ≈ f' + h_k·f''/2 the weighted mean leaves
        // f''·(h_k² − h_(k−1)²) / (2·(3h_k + 3h_(k−1))) = f''·(h_k − h_(k−1))/6. So values converge like h², not h³,
        // on such a grid; scipy's PchipInterpolator, with the same weights, does the same. Jitter here: ±30% of a step.
        let (max_order, mean_order) = pchip_sine_orders(0.3, 8, 5);
        assert!(mean_order > 1.8, "mean error converges with order {mean_order}");
        assert!(max_order > 1.8, "max error converges with order {max_order}");
    }

    #[test]
    fn pchip_matches_the_fritsch_carlson_formulas_worked_by_hand() {
        // t = [0, 1, 3, 4], v = [0, 1, 2, 4]: widths h = [1, 2, 1], secant slopes δ = [1, 1/2, 2].
        // Interior slopes, weighted harmonic mean with w1 = 2h_k + h_(k−1) (on δ_(k−1)), w2 = h_k + 2h_(k−1) (on δ_k):
        //   d1: w1 = 2·2 + 1 = 5, w2 = 2 + 2·1 = 4, d1 = 9 / (5/1 + 4/(1/2)) = 9/13
        //   d2: w1 = 2·1 + 2 = 4, w2 = 1 + 2·2 = 5, d2 = 9 / (4/(1/2) + 5/2) = 9/10.5 = 6/7
        // End slopes, three-point formula ((2h0 + h1)·m0 − h0·m1) / (h0 + h1), no clamp as all δ share a sign:
        //   d0 = ((2 + 2)·1 − 1·(1/2)) / 3 = 7/6;   d3 = ((2 + 2)·2 − 1·(1/2)) / 3 = 5/2
        // At a midpoint (u = 1/2) the Hermite basis is h00 = h01 = 1/2, h10 = 1/8, h11 = −1/8, so
        // p = (y_k + y_(k+1))/2 + h·(d_k − d_(k+1))/8:
        //   p(0.5) = 1/2 + (7/6 − 9/13)/8 = 1/2 + 37/624;   p(2) = 3/2 + 2·(9/13 − 6/7)/8 = 3/2 − 15/364;
        //   p(3.5) = 3 + (6/7 − 5/2)/8 = 3 − 23/112
        let t = [0.0, 1.0, 3.0, 4.0];
        let y = interpolate(&t, &[0.0, 1.0, 2.0, 4.0], &[0.5, 2.0, 3.5], Interpolation::Pchip);
        assert_close(y[0], 0.5 + 37.0 / 624.0, 1e-14, "p(0.5)");
        assert_close(y[1], 1.5 - 15.0 / 364.0, 1e-14, "p(2)");
        assert_close(y[2], 3.0 - 23.0 / 112.0, 1e-14, "p(3.5)");

        // t = [0, 1, 2, 3], v = [0, 1, −4, −5]: h = 1, δ = [1, −5, −1]; this one exercises every clamp.
        //   d1 = 0 (δ changes sign: a local maximum);   d2 = 2 / (1/(−5) + 1/(−1)) = 2/(−1.2) = −5/3
        //   d0 = (3·1 − 1·(−5)) / 2 = 4 > 3·|δ0| while δ0, δ1 differ in sign → clamped to 3·δ0 = 3
        //   d3 = (3·(−1) − 1·(−5)) / 2 = +1, against the sign of δ2 = −1 → 0
        // Midpoints, p = (y_k + y_(k+1))/2 + (d_k − d_(k+1))/8:
        //   p(0.5) = 1/2 + 3/8 = 7/8;   p(1.5) = −3/2 + 5/24;   p(2.5) = −9/2 − 5/24
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = interpolate(&t, &[0.0, 1.0, -4.0, -5.0], &[0.5, 1.5, 2.5], Interpolation::Pchip);
        assert_close(y[0], 7.0 / 8.0, 1e-14, "clamped end p(0.5)");
        assert_close(y[1], -1.5 + 5.0 / 24.0, 1e-14, "p(1.5)");
        assert_close(y[2], -4.5 - 5.0 / 24.0, 1e-14, "zeroed end p(2.5)");
    }

    #[test]
    #[should_panic(expected = "outside")]
    fn interpolation_refuses_to_extrapolate() {
        interpolate(&[0.0, 1.0], &[0.0, 1.0], &[1.5], Interpolation::Linear);
    }

    #[test]
    #[should_panic(expected = "sorted ascending")]
    fn interpolation_refuses_unsorted_queries() {
        interpolate(&[0.0, 1.0, 2.0], &[0.0, 1.0, 0.0], &[1.5, 0.5], Interpolation::Pchip);
    }

    #[test]
    #[should_panic(expected = "increase strictly")]
    fn interpolation_refuses_repeated_sample_times() {
        interpolate(&[0.0, 1.0, 1.0], &[0.0, 1.0, 2.0], &[0.5], Interpolation::Pchip);
    }

    /// Times start, start + step, … for `count` samples; steps are powers of two so the sums are exact.
    fn even(start: f64, step: f64, count: usize) -> Vec<f64> {
        (0..count).map(|k| start + k as f64 * step).collect()
    }

    #[test]
    fn a_gap_in_one_signal_splits_the_common_span() {
        let dense = even(0.0, 0.0625, 33); // 0 ..= 2
        let gappy: Vec<f64> = even(0.0, 0.125, 17).into_iter().filter(|&t| !(0.5 < t && t < 1.25)).collect();
        // gappy jumps from 0.5 to 1.25, more than 0.25 apart.
        assert_eq!(common_spans(&[&dense, &gappy], 0.25), vec![(0.0, 0.5), (1.25, 2.0)]);
        assert_eq!(common_spans(&[&gappy, &dense], 0.25), vec![(0.0, 0.5), (1.25, 2.0)], "order of signals");
    }

    #[test]
    fn signals_starting_and_ending_at_different_times_share_their_overlap() {
        let early = even(0.0, 0.25, 9); // 0 ..= 2
        let late = even(0.5, 0.125, 25); // 0.5 ..= 3.5
        let middle = even(0.75, 0.5, 3); // 0.75 ..= 1.75
        assert_eq!(common_spans(&[&early, &late], 0.3), vec![(0.5, 2.0)]);
        assert_eq!(common_spans(&[&early, &late, &middle], 0.5), vec![(0.75, 1.75)]);
    }

    #[test]
    fn a_gap_of_exactly_max_gap_does_not_split() {
        let t = [0.0, 0.25, 0.5, 1.0, 1.25];
        assert_eq!(common_spans(&[&t], 0.5), vec![(0.0, 1.25)]);
        assert_eq!(common_spans(&[&t], 0.499), vec![(0.0, 0.5), (1.0, 1.25)]);
    }

    #[test]
    fn zero_length_spans_are_dropped() {
        // A lone sample between two gaps covers no time.
        let lone = [0.0, 0.25, 1.0, 2.0, 2.25];
        assert_eq!(common_spans(&[&lone], 0.5), vec![(0.0, 0.25), (2.0, 2.25)]);
        // Two signals that only touch at one instant share nothing.
        assert_eq!(common_spans(&[&[0.0, 1.0], &[1.0, 2.0]], 2.0), vec![]);
        assert_eq!(common_spans(&[&[3.0]], 1.0), vec![]);
        assert_eq!(common_spans(&[&[0.0, 1.0], &[]], 1.0), vec![]);
        assert_eq!(common_spans(&[], 1.0), vec![]);
    }

    #[test]
    fn grid_has_the_right_length_and_last_point() {
        let g = grid(0.0, 1.0, 0.1);
        assert_eq!(g.len(), 11);
        assert_eq!(g[10], 1.0);
        // 0.3 / 0.1 rounds to 2.9999999999999996: the end must still be on the grid, and not beyond it.
        let g = grid(0.0, 0.3, 0.1);
        assert_eq!(g.len(), 4);
        assert!(g[3] <= 0.3 && 0.3 - g[3] < 1e-12, "last point {}", g[3]);
        let g = grid(2.0, 2.95, 0.1);
        assert_eq!(g.len(), 10);
        assert_close(g[9], 2.9, 1e-12, "last point short of the end");
        // Multiplied, not accumulated: point k is start + k·period to the last bit.
        let g = grid(0.5, 1000.5, 0.001);
        assert_eq!(g.len(), 1_000_001);
        assert_eq!(g[1_000_000], 1000.5);
        assert_eq!(g[123_457], 0.5 + 123_457.0 * 0.001);
        assert_eq!(grid(5.0, 5.0, 0.1), vec![5.0]);
        assert!(grid(5.0, 4.0, 0.1).is_empty());
    }

    #[test]
    fn grid_never_leaves_its_span() {
        let mut rng = Rng(5);
        for _ in 0..2000 {
            let start = 100.0 * rng.uniform();
            let period = 0.001 + 0.1 * rng.uniform();
            // Ends a whole number of periods away, computed with rounding, and arbitrary ends.
            let whole = start + (1 + (rng.next_u64() % 500)) as f64 * period;
            for end in [whole, start + 20.0 * rng.uniform()] {
                let g = grid(start, end, period);
                assert!(g[0] == start && *g.last().unwrap() <= end, "grid({start}, {end}, {period})");
                assert!(end - g.last().unwrap() < period * (1.0 + 1e-9), "grid({start}, {end}, {period}) stops early");
            }
        }
    }

    /// Evaluates the polynomial with coefficients `c` (constant first) and its first derivative at `x`.
    fn polynomial(c: &[f64], x: f64) -> (f64, f64) {
        let value = c.iter().rev().fold(0.0, |acc, &a| acc * x + a);
        let slope = c.iter().enumerate().skip(1).rev().fold(0.0, |acc, (j, &a)| acc * x + j as f64 * a);
        (value, slope)
    }

    #[test]
    fn savitzky_golay_preserves_polynomials_up_to_its_order() {
        let period = 0.05;
        for order in 0..=4 {
            // A polynomial of degree `order` with every coefficient in play.
            let c: Vec<f64> = [1.5, -2.0, 0.7, 0.3, -0.05][..=order].to_vec();
            let v: Vec<f64> = (0..60).map(|i| polynomial(&c, i as f64 * period - 1.0).0).collect();
            for window in [order + 2 + (order + 1) % 2, 7, 11, 21, 59] {
                let y = savitzky_golay(&v, window, order, 0, period).unwrap();
                for (i, (got, want)) in y.iter().zip(&v).enumerate() {
                    assert_close(*got, *want, 1e-10, &format!("order {order}, window {window}, sample {i}"));
                }
            }
        }
    }

    #[test]
    fn savitzky_golay_derivative_of_a_cubic_is_the_analytic_derivative() {
        let c = [0.4, -1.0, 2.0, 3.0];
        let period = 0.01;
        let times: Vec<f64> = (0..200).map(|i| i as f64 * period - 1.0).collect();
        let v: Vec<f64> = times.iter().map(|&x| polynomial(&c, x).0).collect();
        for (window, order) in [(5, 3), (11, 3), (31, 3), (9, 4), (51, 5)] {
            let y = savitzky_golay(&v, window, order, 1, period).unwrap();
            for (i, (got, x)) in y.iter().zip(&times).enumerate() {
                let want = polynomial(&c, *x).1;
                assert_close(*got, want, 1e-8, &format!("window {window}, order {order}, sample {i}"));
            }
        }
        // A quadratic filter's derivative is exact on quadratics.
        let v: Vec<f64> = times.iter().map(|&x| polynomial(&c[..3], x).0).collect();
        let y = savitzky_golay(&v, 7, 2, 1, period).unwrap();
        for (got, x) in y.iter().zip(&times) {
            assert_close(*got, polynomial(&c[..3], *x).1, 1e-8, "order 2 derivative");
        }
    }

    /// The response at every output to a unit impulse at sample `at` of a signal of `len` zeros.
    fn impulse_response(len: usize, at: usize, window: usize, order: usize, derivative: usize) -> Vec<f64> {
        let mut v = vec![0.0; len];
        v[at] = 1.0;
        savitzky_golay(&v, window, order, derivative, 1.0).unwrap()
    }

    #[test]
    fn savitzky_golay_has_the_classic_five_point_quadratic_coefficients() {
        // Smoothing: an impulse spreads into the kernel itself, (−3, 12, 17, 12, −3)/35 (symmetric, so the direction of
        // the convolution does not matter).
        let y = impulse_response(9, 4, 5, 2, 0);
        for (got, want) in y[2..7].iter().zip([-3.0, 12.0, 17.0, 12.0, -3.0]) {
            assert_close(*got, want / 35.0, 1e-14, "smoothing coefficient");
        }
        // First derivative: Σ z·y / Σ z² = (−2, −1, 0, 1, 2)/10 over offsets z; output i sees the impulse at offset
        // 4 − i, so outputs 2..=6 read the kernel backwards.
        let y = impulse_response(9, 4, 5, 2, 1);
        for (got, want) in y[2..7].iter().zip([2.0, 1.0, 0.0, -1.0, -2.0]) {
            assert_close(*got, want / 10.0, 1e-14, "derivative coefficient");
        }
        // The first sample is the quadratic fit to the first window evaluated at z = −2: with the orthogonal basis
        // 1, z, z² − 2 the fit is c0 = Σ(−3, 12, 17, 12, −3)·y/35, c1 = Σ z·y/10, c2 = Σ(z² − 2)·y/14, and
        // p(−2) = c0 − 2·c1 + 4·c2 gives the weights (31, 9, −3, −5, 3)/35.
        for (j, want) in [31.0, 9.0, -3.0, -5.0, 3.0].into_iter().enumerate() {
            assert_close(impulse_response(9, j, 5, 2, 0)[0], want / 35.0, 1e-14, &format!("edge weight {j}"));
        }
    }

    /// Σ c² of the centre smoothing kernel, from the normal equations: with design matrix A (rows 1, z, …, z^order
    /// at the raw integer offsets z) the kernel is the first row of (AᵀA)⁻¹Aᵀ, so Σ c² = [(AᵀA)⁻¹]₀₀. Solved by
    /// Gaussian elimination on AᵀA, a different route from the filter's scaled QR.
    fn variance_factor_from_normal_equations(window: usize, order: usize) -> f64 {
        let half = (window / 2) as i64;
        let p = order + 1;
        // AᵀA[i][j] = Σ z^(i+j), with e0 as the right-hand side.
        let mut m: Vec<Vec<f64>> = (0..p)
            .map(|i| {
                let mut row: Vec<f64> =
                    (0..p).map(|j| (-half..=half).map(|z| (z as f64).powi((i + j) as i32)).sum()).collect();
                row.push(if i == 0 { 1.0 } else { 0.0 });
                row
            })
            .collect();
        for col in 0..p {
            let pivot = (col..p).max_by(|&a, &b| m[a][col].abs().total_cmp(&m[b][col].abs())).unwrap();
            m.swap(col, pivot);
            let (upper, lower) = m.split_at_mut(col + 1);
            let pivot_row = &upper[col];
            for row in lower {
                let factor = row[col] / pivot_row[col];
                row[col..].iter_mut().zip(&pivot_row[col..]).for_each(|(a, b)| *a -= factor * b);
            }
        }
        let mut x = vec![0.0; p];
        for row in (0..p).rev() {
            x[row] = (m[row][p] - (row + 1..p).map(|k| m[row][k] * x[k]).sum::<f64>()) / m[row][row];
        }
        x[0]
    }

    #[test]
    fn savitzky_golay_reduces_white_noise_variance_by_the_known_factor() {
        // The closed form for quadratic (and cubic) smoothing over m points, 3(3m² − 7) / (4m(m² − 4)), checks the
        // normal-equations route first: 17/35 for m = 5.
        for m in [5usize, 7, 11, 21] {
            let mf = m as f64;
            let closed = 3.0 * (3.0 * mf * mf - 7.0) / (4.0 * mf * (mf * mf - 4.0));
            assert_close(variance_factor_from_normal_equations(m, 2), closed, 1e-12, &format!("order 2, m = {m}"));
            assert_close(variance_factor_from_normal_equations(m, 3), closed, 1e-12, &format!("order 3, m = {m}"));
        }
        let mut rng = Rng(6);
        let noise: Vec<f64> = (0..200_000).map(|_| rng.normal()).collect();
        let variance = |x: &[f64]| {
            let mean = x.iter().sum::<f64>() / x.len() as f64;
            x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / x.len() as f64
        };
        let input = variance(&noise);
        for (window, order) in [(5, 2), (11, 2), (21, 3), (9, 3)] {
            let y = savitzky_golay(&noise, window, order, 0, 0.01).unwrap();
            // Interior only: the edge fits are not the centre kernel.
            let ratio = variance(&y[window..y.len() - window]) / input;
            let expected = variance_factor_from_normal_equations(window, order);
            assert!(
                (ratio / expected - 1.0).abs() < 0.03,
                "window {window}, order {order}: variance fell to {ratio}, expected {expected}"
            );
        }
    }

    #[test]
    fn savitzky_golay_refuses_bad_parameters_with_clear_messages() {
        let v = [0.0; 10];
        let cases: [(usize, usize, usize, f64, usize, &str); 6] = [
            (4, 2, 0, 0.1, 10, "savitzky-golay window of 4 samples is even: it must be odd so that it is centred on a sample"),
            (3, 2, 0, 0.1, 10, "savitzky-golay window of 3 samples is too short for polynomial order 2: it needs at least 4 samples, or the fit passes through every sample and smooths nothing"),
            (5, 2, 3, 0.1, 10, "savitzky-golay derivative 3 is above the polynomial order 2, where it is always zero"),
            (5, 2, 1, 0.0, 10, "sample period 0 s is not a positive, finite number of seconds"),
            (5, 2, 1, f64::NAN, 10, "sample period NaN s is not a positive, finite number of seconds"),
            (11, 2, 0, 0.1, 10, "signal of 10 samples is shorter than the savitzky-golay window of 11 samples"),
        ];
        for (window, order, derivative, period, len, message) in cases {
            let err = savitzky_golay(&v[..len], window, order, derivative, period).unwrap_err();
            assert_eq!(err.to_string(), message);
        }
        // A signal exactly one window long is enough.
        assert!(savitzky_golay(&v[..5], 5, 2, 0, 0.1).is_ok());
    }

    #[test]
    fn derivative_is_exact_on_quadratics() {
        let c = [0.3, -1.2, 4.0];
        let period = 0.02;
        let times: Vec<f64> = (0..50).map(|i| i as f64 * period - 0.4).collect();
        let v: Vec<f64> = times.iter().map(|&x| polynomial(&c, x).0).collect();
        for (i, (got, x)) in derivative(&v, period).iter().zip(&times).enumerate() {
            assert_close(*got, polynomial(&c, *x).1, 1e-10, &format!("sample {i}"));
        }
        assert_eq!(derivative(&[1.0, 2.0], 0.5), vec![2.0, 2.0]);
    }

    #[test]
    fn outliers_finds_an_injected_spike_and_nothing_in_a_clean_sine() {
        let sine: Vec<f64> = (0..1000).map(|i| (i as f64 * 0.05).sin()).collect();
        // A sine's z-scores stay below √2.
        assert_eq!(outliers(&sine, 3.0), Vec::<usize>::new());
        let mut spiked = sine.clone();
        spiked[321] += 8.0;
        assert_eq!(outliers(&spiked, 3.0), vec![321]);
        assert_eq!(outliers(&[2.0; 10], 3.0), Vec::<usize>::new());
        assert_eq!(outliers(&[], 3.0), Vec::<usize>::new());
    }
}
