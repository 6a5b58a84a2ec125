//! Closed-loop scores: the IAE of paper eq. 5 over a trial, and statistics of the controller's per-step solve time.

use serde::{Deserialize, Serialize};

/// Integrated absolute error over the control steps of one trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Iae {
    /// Σ over steps of |x − x_desired|, per state of interest, rad (the paper's sum: no dt factor).
    pub per_state: Vec<f64>,
    /// Sum of `per_state`, rad.
    pub total: f64,
    /// `per_state` × control period, rad·s: comparable across control rates.
    pub per_state_seconds: Vec<f64>,
    /// `total` × control period, rad·s.
    pub total_seconds: f64,
    /// Steps summed.
    pub steps: usize,
}

/// The IAE of `actual` against `desired`, both rows × `n` row-major (one row per control step), at `period` s.
pub fn iae(actual: &[f64], desired: &[f64], n: usize, period: f64) -> Iae {
    assert_eq!(actual.len(), desired.len(), "IAE needs as many desired values as actual ones");
    assert!(n > 0 && actual.len().is_multiple_of(n), "IAE rows must have {n} values");
    let mut per_state = vec![0.0; n];
    for (a, d) in actual.chunks_exact(n).zip(desired.chunks_exact(n)) {
        for ((sum, x), r) in per_state.iter_mut().zip(a).zip(d) {
            *sum += (x - r).abs();
        }
    }
    let total = per_state.iter().sum::<f64>();
    let per_state_seconds = per_state.iter().map(|v| v * period).collect();
    Iae { per_state, total, per_state_seconds, total_seconds: total * period, steps: actual.len() / n }
}

/// How long the controller took per step, s.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    pub mean: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
    /// Fraction of steps that finished within the control period (could have run in real time).
    pub within_period: f64,
    pub steps: usize,
}

/// Statistics of per-step solve times `seconds` against the control `period`; all zero for no steps.
pub fn solve_stats(seconds: &[f64], period: f64) -> SolveStats {
    if seconds.is_empty() {
        return SolveStats { mean: 0.0, p50: 0.0, p99: 0.0, max: 0.0, within_period: 0.0, steps: 0 };
    }
    let mut sorted = seconds.to_vec();
    sorted.sort_by(f64::total_cmp);
    let n = sorted.len();
    let within = sorted.iter().filter(|&&s| s <= period).count();
    SolveStats {
        mean: sorted.iter().sum::<f64>() / n as f64,
        p50: quantile(&sorted, 0.5),
        p99: quantile(&sorted, 0.99),
        max: sorted[n - 1],
        within_period: within as f64 / n as f64,
        steps: n,
    }
}

/// Quantile `q` of sorted values, linear between the closest ranks (NumPy's default).
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, frac) = (pos.floor() as usize, pos - pos.floor());
    match sorted.get(lo + 1) {
        Some(hi) => sorted[lo] + frac * (hi - sorted[lo]),
        None => sorted[lo],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iae_sums_absolute_errors_per_state_without_dt() {
        // Two states over three steps; errors by hand: state 0: 0.5 + 0.25 + 1 = 1.75, state 1: 1 + 0 + 2 = 3.
        let actual = [0.5, 1.0, -0.25, 2.0, 1.0, -1.0];
        let desired = [0.0, 0.0, 0.0, 2.0, 0.0, 1.0];
        let m = iae(&actual, &desired, 2, 0.04);
        assert_eq!(m.per_state, vec![1.75, 3.0]);
        assert_eq!(m.total, 4.75);
        assert_eq!(m.steps, 3);
        assert!((m.total_seconds - 0.19).abs() < 1e-15 && (m.per_state_seconds[1] - 0.12).abs() < 1e-15);
        // A constant error e over N steps is N e whatever the rate; the time-normalized value is e × duration.
        for rate in [25.0, 100.0] {
            let steps = (rate * 2.0) as usize;
            let m = iae(&vec![0.1; steps], &vec![0.0; steps], 1, 1.0 / rate);
            assert!((m.total - 0.1 * steps as f64).abs() < 1e-9 && (m.total_seconds - 0.2).abs() < 1e-12);
        }
    }

    #[test]
    fn solve_stats_match_hand_computed_quantiles() {
        // Unsorted on purpose; sorted: 1..=10 ms.
        let times: Vec<f64> = [7, 3, 10, 1, 5, 9, 2, 8, 4, 6].iter().map(|&ms| ms as f64 * 1e-3).collect();
        let s = solve_stats(&times, 0.0065);
        assert!((s.mean - 5.5e-3).abs() < 1e-15);
        assert!((s.p50 - 5.5e-3).abs() < 1e-15); // between the 5th and 6th values
        assert!((s.p99 - (9e-3 + 0.91 * 1e-3)).abs() < 1e-15); // position 0.99 × 9 = 8.91
        assert_eq!(s.max, 10e-3);
        assert_eq!((s.within_period, s.steps), (0.6, 10)); // 1..=6 ms fit in 6.5 ms
        let one = solve_stats(&[0.02], 0.01);
        assert_eq!((one.p50, one.p99, one.max, one.within_period), (0.02, 0.02, 0.02, 0.0));
        assert_eq!(solve_stats(&[], 0.01).steps, 0);
    }

    #[test]
    fn metrics_round_trip_through_json() {
        let m = iae(&[0.3, 0.1], &[0.0, 0.0], 2, 0.01);
        let back: Iae = serde_json::from_str(&serde_json::to_string(&m).unwrap()).unwrap();
        assert_eq!(back, m);
        let s = solve_stats(&[0.001, 0.003], 0.01);
        let back: SolveStats = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
    }
}
