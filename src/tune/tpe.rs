//! The tree-structured Parzen estimator sampler (Bergstra et al. 2011) with Optuna's defaults: split the history
//! into good and bad trials, fit a Parzen mixture to each, and propose the candidate from the good density with the
//! largest density ratio.

use std::collections::BTreeMap;

use super::error::TuneError;
use super::sampler::{SampleContext, Sampler};
use super::space::{Param, ParamValue, SearchSpace};
use super::trial::{Direction, TrialRecord, TrialResult, TrialState};
use crate::util::rng::Rng;

/// Weight of the prior component (the whole-range kernel) relative to one trial's kernel.
const PRIOR_WEIGHT: f64 = 1.0;
/// At most this many trials form the good density, and the newest this many trials keep full weight.
const GOOD_CAP: usize = 25;

/// TPE settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TpeConfig {
    /// Finished (complete or pruned) trials drawn at random before the model is used.
    pub startup_trials: usize,
    /// Candidates drawn from the good density per suggestion.
    pub candidates: usize,
    /// One joint kernel per trial over all parameters instead of independent per-parameter mixtures.
    pub multivariate: bool,
}

impl Default for TpeConfig {
    fn default() -> Self {
        Self { startup_trials: 10, candidates: 24, multivariate: true }
    }
}

/// TPE over the whole search space.
///
/// Pending trials (asked, not told) join the bad density as a constant liar, so parallel workers asking at once do
/// not all propose the same point; they do not count towards the size of the good set.
#[derive(Debug, Clone, Default)]
pub struct TpeSampler {
    config: TpeConfig,
}

impl TpeSampler {
    pub fn new(config: TpeConfig) -> Result<Self, TuneError> {
        if config.candidates == 0 {
            return Err(TuneError::InvalidConfig {
                what: "TPE sampler",
                message: "it needs at least 1 candidate".into(),
            });
        }
        Ok(Self { config })
    }
}

/// Size of the good set among `n` finished trials: ⌈n / 10⌉, at most 25.
fn good_count(n: usize) -> usize {
    n.div_ceil(10).min(GOOD_CAP)
}

/// Kernel weights of `n` trials ordered oldest first: all 1 up to 25 trials, then the oldest `n − 25` ramp
/// linearly from `1 / n` up to 1 so that stale history fades.
fn trial_weights(n: usize) -> Vec<f64> {
    if n < GOOD_CAP {
        return vec![1.0; n];
    }
    let ramp = n - GOOD_CAP;
    let start = 1.0 / n as f64;
    let mut w: Vec<f64> = (0..ramp)
        .map(|i| if ramp == 1 { start } else { start + (1.0 - start) * i as f64 / (ramp - 1) as f64 })
        .collect();
    w.extend(std::iter::repeat_n(1.0, GOOD_CAP));
    w
}

/// Splits finished and pending trials into (good, bad), each ordered by trial number.
///
/// The good set takes the best complete trials, topped up with the pruned trials that got furthest (ties by their
/// last reported value); everything else, running trials included, is bad. Failed trials are left out.
fn split<'a>(trials: &[&'a TrialRecord], direction: Direction) -> (Vec<&'a TrialRecord>, Vec<&'a TrialRecord>) {
    let mut complete = Vec::new();
    let mut pruned = Vec::new();
    let mut bad = Vec::new();
    for &t in trials {
        match t.state() {
            TrialState::Complete => complete.push(t),
            TrialState::Pruned => pruned.push(t),
            TrialState::Running => bad.push(t),
            TrialState::Failed => {}
        }
    }
    let mut n_good = good_count(complete.len() + pruned.len());
    let loss = |t: &TrialRecord| direction.loss(t.value().unwrap_or(f64::NAN));
    // Stable sorts: equal keys keep trial-number order.
    complete.sort_by(|a, b| loss(a).total_cmp(&loss(b)));
    let pruned_key = |t: &TrialRecord| match t.intermediate.iter().max_by_key(|p| p.step) {
        Some(p) => (-(p.step as f64), direction.loss(p.value)),
        // Never reported: behind every trial that got anywhere.
        None => (1.0, loss(t)),
    };
    pruned.sort_by(|a, b| {
        let (ka, kb) = (pruned_key(a), pruned_key(b));
        ka.0.total_cmp(&kb.0).then(ka.1.total_cmp(&kb.1))
    });
    let mut good = Vec::new();
    for group in [complete, pruned] {
        let take = n_good.min(group.len());
        n_good -= take;
        good.extend_from_slice(&group[..take]);
        bad.extend_from_slice(&group[take..]);
    }
    good.sort_by_key(|t| t.number);
    bad.sort_by_key(|t| t.number);
    (good, bad)
}

/// How TPE models one parameter. Numeric kernels live in an internal space (log of the value on log scales) and
/// are truncated to `[lo, hi]`; integer kernels widen the bounds by half a step and give each integer the mass of
/// its rounding cell.
#[derive(Debug, Clone)]
enum Axis {
    Real { lo: f64, hi: f64, log: bool, low: f64, high: f64 },
    Int { lo: f64, hi: f64, log: bool, low: i64, high: i64 },
    Cat { values: Vec<ParamValue> },
}

impl Axis {
    fn new(param: &Param) -> Option<Self> {
        Some(match param {
            Param::Uniform { low, high } => Axis::Real { lo: *low, hi: *high, log: false, low: *low, high: *high },
            Param::LogUniform { low, high } => {
                Axis::Real { lo: low.ln(), hi: high.ln(), log: true, low: *low, high: *high }
            }
            Param::Int { low, high, log } => {
                let (a, b) = (*low as f64 - 0.5, *high as f64 + 0.5);
                let (lo, hi) = if *log { (a.ln(), b.ln()) } else { (a, b) };
                Axis::Int { lo, hi, log: *log, low: *low, high: *high }
            }
            Param::Choice(values) => Axis::Cat { values: values.clone() },
            Param::Fixed(_) => return None,
        })
    }

    /// Where a trial's value puts its kernel: the internal coordinate, or the index of a choice.
    fn center(&self, value: &ParamValue) -> f64 {
        match self {
            Axis::Real { log, .. } | Axis::Int { log, .. } => {
                let x = value.as_f64().expect("only trials inside the space are modelled");
                if *log {
                    x.ln()
                } else {
                    x
                }
            }
            Axis::Cat { values } => {
                values.iter().position(|v| v == value).expect("only trials inside the space") as f64
            }
        }
    }

    /// A candidate coordinate (internal for floats, the integer itself for ints, an index for choices) as a value.
    fn value(&self, x: f64) -> ParamValue {
        match self {
            Axis::Real { log: true, low, high, .. } => ParamValue::Float(x.exp().clamp(*low, *high)),
            Axis::Real { log: false, low, high, .. } => ParamValue::Float(x.clamp(*low, *high)),
            Axis::Int { .. } => ParamValue::Int(x as i64),
            Axis::Cat { values } => values[x as usize].clone(),
        }
    }
}

/// Bandwidth of each kernel from the gaps to its neighbours (the bounds count as neighbours, except that the
/// outermost kernels look inwards only), clipped to `[range / min(100, n + 2), range]` (Optuna's magic clip).
fn bandwidths(mus: &[f64], lo: f64, hi: f64) -> Vec<f64> {
    let n = mus.len();
    let range = hi - lo;
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| mus[a].total_cmp(&mus[b]));
    let s: Vec<f64> = order.iter().map(|&i| mus[i]).collect();
    let at = |j: usize| {
        if j == 0 {
            lo
        } else if j > n {
            hi
        } else {
            s[j - 1]
        }
    };
    let mut sorted_sigma: Vec<f64> = (1..=n).map(|j| (at(j) - at(j - 1)).max(at(j + 1) - at(j))).collect();
    if n >= 2 {
        sorted_sigma[0] = s[1] - s[0];
        sorted_sigma[n - 1] = s[n - 1] - s[n - 2];
    }
    let min_sigma = range / (n as f64 + 2.0).min(100.0);
    let mut sigma = vec![0.0; n];
    for (j, &i) in order.iter().enumerate() {
        sigma[i] = sorted_sigma[j].clamp(min_sigma, range);
    }
    sigma
}

/// One parameter's kernels across the mixture's components (the prior last).
#[derive(Debug, Clone)]
enum Kernels {
    /// Truncated normals; `log_norm` folds −ln σ, −ln Z and −½ ln 2π.
    Real { lo: f64, hi: f64, mu: Vec<f64>, sigma: Vec<f64>, log_norm: Vec<f64> },
    /// Truncated normals discretized to integer cells; `log_z` is the log mass inside `[lo, hi]`.
    Int { lo: f64, hi: f64, log: bool, low: i64, high: i64, mu: Vec<f64>, sigma: Vec<f64>, log_z: Vec<f64> },
    /// One probability row per component.
    Cat { probs: Vec<Vec<f64>> },
}

/// A Parzen mixture: one component per trial plus the prior, each a product over the modelled parameters.
#[derive(Debug, Clone)]
struct Parzen {
    weights: Vec<f64>,
    log_weights: Vec<f64>,
    kernels: Vec<Kernels>,
}

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

impl Parzen {
    /// Fits kernels on `axes` to `trials` (oldest first), weighted by recency.
    fn fit(axes: &[(&str, Axis)], trials: &[&TrialRecord]) -> Self {
        let n = trials.len();
        let mut weights = trial_weights(n);
        weights.push(PRIOR_WEIGHT);
        let total: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= total);
        let kernels = axes
            .iter()
            .map(|(name, axis)| {
                let mut centers: Vec<f64> = trials.iter().map(|t| axis.center(&t.params[*name])).collect();
                match axis {
                    Axis::Real { lo, hi, .. } | Axis::Int { lo, hi, .. } => {
                        let mut sigma = bandwidths(&centers, *lo, *hi);
                        centers.push(0.5 * (lo + hi));
                        sigma.push(hi - lo);
                        let log_z: Vec<f64> = centers
                            .iter()
                            .zip(&sigma)
                            .map(|(m, s)| ln_gauss_mass((lo - m) / s, (hi - m) / s))
                            .collect();
                        match *axis {
                            Axis::Int { log, low, high, .. } => {
                                Kernels::Int { lo: *lo, hi: *hi, log, low, high, mu: centers, sigma, log_z }
                            }
                            _ => {
                                let log_norm =
                                    sigma.iter().zip(&log_z).map(|(s, z)| -s.ln() - z - LN_SQRT_2PI).collect();
                                Kernels::Real { lo: *lo, hi: *hi, mu: centers, sigma, log_norm }
                            }
                        }
                    }
                    Axis::Cat { values } => {
                        let k = values.len();
                        let smooth = PRIOR_WEIGHT / (n + 1) as f64;
                        let mut probs: Vec<Vec<f64>> = centers
                            .iter()
                            .map(|&c| {
                                let mut row = vec![smooth; k];
                                row[c as usize] += 1.0;
                                let sum: f64 = row.iter().sum();
                                row.iter_mut().for_each(|p| *p /= sum);
                                row
                            })
                            .collect();
                        probs.push(vec![1.0 / k as f64; k]);
                        Kernels::Cat { probs }
                    }
                }
            })
            .collect();
        let log_weights = weights.iter().map(|w| w.ln()).collect();
        Self { weights, log_weights, kernels }
    }

    /// One draw: a component by weight, then each parameter from that component's kernel.
    fn sample(&self, rng: &mut Rng) -> Vec<f64> {
        let k = pick(&self.weights, rng);
        self.kernels
            .iter()
            .map(|kern| match kern {
                Kernels::Real { lo, hi, mu, sigma, .. } => truncated_normal(mu[k], sigma[k], *lo, *hi, rng),
                Kernels::Int { lo, hi, log, low, high, mu, sigma, .. } => {
                    let y = truncated_normal(mu[k], sigma[k], *lo, *hi, rng);
                    let x = if *log { y.exp() } else { y };
                    x.round().clamp(*low as f64, *high as f64)
                }
                Kernels::Cat { probs } => pick(&probs[k], rng) as f64,
            })
            .collect()
    }

    /// Log density (log mass for integers and choices) of each candidate.
    fn log_pdf(&self, candidates: &[Vec<f64>]) -> Vec<f64> {
        let k_count = self.weights.len();
        let mut acc: Vec<f64> = candidates.iter().flat_map(|_| self.log_weights.iter().copied()).collect();
        let mut cell_cache: Vec<(f64, Vec<f64>)> = Vec::new();
        for (d, kern) in self.kernels.iter().enumerate() {
            match kern {
                Kernels::Real { mu, sigma, log_norm, .. } => {
                    for (c, x) in candidates.iter().enumerate() {
                        let row = &mut acc[c * k_count..(c + 1) * k_count];
                        for k in 0..k_count {
                            let z = (x[d] - mu[k]) / sigma[k];
                            row[k] += log_norm[k] - 0.5 * z * z;
                        }
                    }
                }
                Kernels::Int { log, mu, sigma, log_z, .. } => {
                    // Candidates repeat integers often; each distinct one is evaluated once.
                    cell_cache.clear();
                    for (c, x) in candidates.iter().enumerate() {
                        let v = x[d];
                        let i = match cell_cache.iter().position(|(u, _)| *u == v) {
                            Some(i) => i,
                            None => {
                                let (a, b) = if *log { ((v - 0.5).ln(), (v + 0.5).ln()) } else { (v - 0.5, v + 0.5) };
                                let masses = (0..k_count)
                                    .map(|k| ln_gauss_mass((a - mu[k]) / sigma[k], (b - mu[k]) / sigma[k]) - log_z[k])
                                    .collect();
                                cell_cache.push((v, masses));
                                cell_cache.len() - 1
                            }
                        };
                        let row = &mut acc[c * k_count..(c + 1) * k_count];
                        row.iter_mut().zip(&cell_cache[i].1).for_each(|(r, m)| *r += m);
                    }
                }
                Kernels::Cat { probs } => {
                    for (c, x) in candidates.iter().enumerate() {
                        let row = &mut acc[c * k_count..(c + 1) * k_count];
                        for k in 0..k_count {
                            row[k] += probs[k][x[d] as usize].ln();
                        }
                    }
                }
            }
        }
        acc.chunks(k_count).map(log_sum_exp).collect()
    }
}

/// An index drawn with probability proportional to `weights` (which sum to about 1).
fn pick(weights: &[f64], rng: &mut Rng) -> usize {
    let mut u = rng.uniform() * weights.iter().sum::<f64>();
    for (i, w) in weights.iter().enumerate() {
        if u < *w {
            return i;
        }
        u -= w;
    }
    weights.len() - 1
}

/// Draws N(μ, σ²) conditioned on `[lo, hi]` by rejection. Every kernel is centred inside its interval with σ at
/// most the interval's width, so at least 19% of draws land inside; the clamp after many misses never matters in
/// practice but bounds the loop.
fn truncated_normal(mu: f64, sigma: f64, lo: f64, hi: f64, rng: &mut Rng) -> f64 {
    for _ in 0..1000 {
        let x = mu + sigma * rng.normal();
        if (lo..=hi).contains(&x) {
            return x;
        }
    }
    mu.clamp(lo, hi)
}

fn log_sum_exp(xs: &[f64]) -> f64 {
    let max = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return max;
    }
    max + xs.iter().map(|x| (x - max).exp()).sum::<f64>().ln()
}

/// ln P(a ≤ Z ≤ b) for a standard normal Z, computed on the side of zero where the tails keep their precision.
fn ln_gauss_mass(a: f64, b: f64) -> f64 {
    // Beyond this the mass underflows anyway; integer kernels with narrow bandwidths hit it constantly.
    if a > 38.9 || b < -38.9 {
        return f64::NEG_INFINITY;
    }
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let mass = if a >= 0.0 {
        0.5 * (erfc(a * s) - erfc(b * s))
    } else if b <= 0.0 {
        0.5 * (erfc(-b * s) - erfc(-a * s))
    } else {
        1.0 - 0.5 * (erfc(-a * s) + erfc(b * s))
    };
    mass.ln()
}

/// The complementary error function, about 1e-15 relative: e^(−x²) · erfcx(x), with the scaled function erfcx
/// from piecewise Chebyshev fits (fitted once to [`erfcx_reference`]). Integer kernels call this for every
/// candidate cell and component, so it has to be cheap.
fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x > 27.5 {
        return 0.0; // e^(−x²) underflows
    }
    let fits = ERFCX_FITS.get_or_init(fit_erfcx);
    let mut piece = 0;
    while piece + 1 < ERFCX_PIECES && x >= erfcx_piece(piece).1 {
        piece += 1;
    }
    let (a, b) = erfcx_piece(piece);
    (-x * x).exp() * chebyshev(&fits[piece], (2.0 * x - a - b) / (b - a))
}

/// Degree of each Chebyshev piece; erfcx is entire and each piece spans at most a doubling, so this reaches the
/// reference's own precision.
const ERFCX_DEGREE: usize = 20;
/// Pieces [0, ½], [½, 1], [1, 2], …, [16, 32].
const ERFCX_PIECES: usize = 7;
const ERFCX_FIRST: f64 = 0.5;

static ERFCX_FITS: std::sync::OnceLock<[[f64; ERFCX_DEGREE + 1]; ERFCX_PIECES]> = std::sync::OnceLock::new();

fn erfcx_piece(i: usize) -> (f64, f64) {
    if i == 0 {
        (0.0, ERFCX_FIRST)
    } else {
        (ERFCX_FIRST * (1 << (i - 1)) as f64, ERFCX_FIRST * (1 << i) as f64)
    }
}

/// Chebyshev coefficients of erfcx on each piece, by interpolation at the Chebyshev points.
fn fit_erfcx() -> [[f64; ERFCX_DEGREE + 1]; ERFCX_PIECES] {
    let n = ERFCX_DEGREE + 1;
    let mut fits = [[0.0; ERFCX_DEGREE + 1]; ERFCX_PIECES];
    for (i, fit) in fits.iter_mut().enumerate() {
        let (a, b) = erfcx_piece(i);
        let theta: Vec<f64> = (0..n).map(|k| std::f64::consts::PI * (k as f64 + 0.5) / n as f64).collect();
        let values: Vec<f64> = theta
            .iter()
            .map(|t| {
                let x = 0.5 * (a + b) + 0.5 * (b - a) * t.cos();
                erfcx_reference(x)
            })
            .collect();
        for (j, c) in fit.iter_mut().enumerate() {
            *c = 2.0 / n as f64 * values.iter().zip(&theta).map(|(v, t)| v * (j as f64 * t).cos()).sum::<f64>();
        }
    }
    fits
}

/// Σ' c_j T_j(t) (first coefficient halved) by Clenshaw's recurrence.
fn chebyshev(c: &[f64], t: f64) -> f64 {
    let (mut b1, mut b2) = (0.0, 0.0);
    for &cj in c[1..].iter().rev() {
        let b0 = 2.0 * t * b1 - b2 + cj;
        b2 = b1;
        b1 = b0;
    }
    t * b1 - b2 + 0.5 * c[0]
}

/// Slow, accurate scaled erfc, erfcx x = e^(x²) erfc x for x ≥ 0 (about 1e-15 relative). Below 1 from the
/// all-positive series erf x = 2/√π e^(−x²) Σ 2ⁿ x^(2n+1) / (2n+1)!!, which cannot cancel; above from the
/// continued fraction erfcx x = 1/√π · 1/(x + (1/2)/(x + (2/2)/(x + (3/2)/(x + …)))) by Lentz's method.
fn erfcx_reference(x: f64) -> f64 {
    if x < 1.0 {
        let (mut term, mut sum) = (x, x);
        for n in 1..200 {
            term *= 2.0 * x * x / (2 * n + 1) as f64;
            sum += term;
            if term < 1e-17 * sum {
                break;
            }
        }
        return (1.0 - std::f64::consts::FRAC_2_SQRT_PI * (-x * x).exp() * sum) * (x * x).exp();
    }
    let mut f = x;
    let (mut c, mut d) = (x, 0.0);
    for j in 1..1000 {
        let a = j as f64 * 0.5;
        d = 1.0 / (x + a * d);
        c = x + a / c;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    1.0 / (f * std::f64::consts::PI.sqrt())
}

impl TpeSampler {
    /// The best of the candidates drawn from the good density, by log l(x) − log g(x).
    fn suggest(&self, axes: &[(&str, Axis)], good: &[&TrialRecord], bad: &[&TrialRecord], rng: &mut Rng) -> Vec<f64> {
        let l = Parzen::fit(axes, good);
        let g = Parzen::fit(axes, bad);
        let candidates: Vec<Vec<f64>> = (0..self.config.candidates).map(|_| l.sample(rng)).collect();
        let score: Vec<f64> = l.log_pdf(&candidates).iter().zip(g.log_pdf(&candidates)).map(|(a, b)| a - b).collect();
        let best = (0..candidates.len())
            .fold(0, |best, i| if score[i] > score[best] || score[best].is_nan() { i } else { best });
        candidates.into_iter().nth(best).expect("at least one candidate")
    }
}

impl Sampler for TpeSampler {
    fn sample(&mut self, ctx: &SampleContext<'_>) -> Result<BTreeMap<String, ParamValue>, TuneError> {
        let mut rng = ctx.rng();
        let finished = ctx
            .trials
            .iter()
            .filter(|t| matches!(t.result, Some(TrialResult::Complete(_) | TrialResult::Pruned(_))))
            .count();
        if finished < self.config.startup_trials {
            return Ok(ctx.space.sample(&mut rng));
        }
        // Trials from outside the space (a caller's own records) carry no usable kernel; Optuna skips them too.
        let inside: Vec<&TrialRecord> = ctx
            .trials
            .iter()
            .filter(|t| ctx.space.params().all(|(n, p)| t.params.get(n).is_some_and(|v| p.contains(v))))
            .collect();
        let (good, bad) = split(&inside, ctx.direction);
        let mut params = fixed_params(ctx.space);
        let axes: Vec<(&str, Axis)> = ctx.space.params().filter_map(|(n, p)| Axis::new(p).map(|a| (n, a))).collect();
        if self.config.multivariate {
            let point = self.suggest(&axes, &good, &bad, &mut rng);
            for ((name, axis), x) in axes.iter().zip(point) {
                params.insert(name.to_string(), axis.value(x));
            }
        } else {
            for axis in &axes {
                let x = self.suggest(std::slice::from_ref(axis), &good, &bad, &mut rng)[0];
                params.insert(axis.0.to_string(), axis.1.value(x));
            }
        }
        Ok(params)
    }
}

fn fixed_params(space: &SearchSpace) -> BTreeMap<String, ParamValue> {
    space
        .params()
        .filter_map(|(n, p)| match p {
            Param::Fixed(v) => Some((n.to_string(), v.clone())),
            _ => None,
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::{Intermediate, RandomSampler, SearchSpace};

    fn record(number: usize, params: &[(&str, ParamValue)], result: Option<TrialResult>) -> TrialRecord {
        TrialRecord {
            number,
            params: params.iter().map(|(n, v)| (n.to_string(), v.clone())).collect(),
            intermediate: vec![],
            result,
        }
    }

    #[test]
    fn good_set_size_and_recency_weights_follow_optuna() {
        for (n, g) in [(0, 0), (1, 1), (10, 1), (11, 2), (100, 10), (241, 25), (1000, 25)] {
            assert_eq!(good_count(n), g, "n = {n}");
        }
        assert_eq!(trial_weights(3), [1.0; 3]);
        assert_eq!(trial_weights(25), [1.0; 25]);
        // n = 27: a two-point ramp from 1/27 to 1, then 25 ones.
        let w = trial_weights(27);
        assert_eq!(w.len(), 27);
        assert!((w[0] - 1.0 / 27.0).abs() < 1e-15 && w[1] == 1.0 && w[2..].iter().all(|&x| x == 1.0));
        // n = 30: ramp 1/30, …, 1 over five points, evenly spaced.
        let w = trial_weights(30);
        let step = (1.0 - 1.0 / 30.0) / 4.0;
        for (i, x) in w[..5].iter().enumerate() {
            assert!((x - (1.0 / 30.0 + step * i as f64)).abs() < 1e-15, "{w:?}");
        }
    }

    #[test]
    fn bandwidths_are_the_larger_neighbour_gap_with_inward_ends_and_magic_clip() {
        // On [0, 1]: sorted centres 0.1, 0.3, 0.8 (given out of order). Ends look inwards: 0.2 and 0.5; the middle
        // takes max(0.2, 0.5) = 0.5. The clip floor is 1 / min(100, 3 + 2) = 0.2.
        let s = bandwidths(&[0.8, 0.1, 0.3], 0.0, 1.0);
        assert_eq!(s, [0.5, 0.2, 0.5]);
        let s = bandwidths(&[0.1, 0.12, 0.14, 0.9], 0.0, 1.0);
        let floor = 1.0 / 6.0;
        assert!((s[0] - floor).abs() < 1e-15 && (s[1] - floor).abs() < 1e-15, "{s:?}");
        assert!((s[2] - 0.76).abs() < 1e-12 && (s[3] - 0.76).abs() < 1e-12, "{s:?}");
        // A lone centre sees both bounds: max(0.25, 0.75) on [0, 1], clipped to at most the range.
        assert_eq!(bandwidths(&[0.25], 0.0, 1.0), [0.75]);
        assert_eq!(bandwidths(&[0.0], 0.0, 2.0), [2.0]);
        // With many centres the floor stops at range / 100.
        let many: Vec<f64> = (0..500).map(|i| 0.5 + 1e-6 * i as f64).collect();
        assert!(bandwidths(&many, 0.0, 10.0).iter().all(|&x| (x - 0.1).abs() < 1e-12));
    }

    #[test]
    fn erfc_matches_reference_values() {
        // Reference values of erfc from tables (computed with arbitrary precision).
        for (x, want) in [
            (0.0, 1.0),
            (0.3, 0.671_373_240_540_872_6),
            (0.5, 0.479_500_122_186_953_5),
            (0.75, 0.288_844_366_346_484_86),
            (1.0, 0.157_299_207_050_285_1),
            (1.999, 0.004_698_443_348_629_488),
            (1.497, 0.034_253_253_701_177_66),
            (1.881, 0.007_810_917_190_156_858),
            (2.0, 0.004_677_734_981_047_266),
            (3.0, 2.209_049_699_858_544e-5),
            (5.0, 1.537_459_794_428_035e-12),
            (4.0, 1.541_725_790_028_002e-8),
            (7.5, 2.776_649_386_030_569e-26),
            (10.0, 2.088_487_583_762_545e-45),
            (20.0, 5.395_865_611_607_900_5e-176),
            (26.0, 5.663_192_408_856_143e-296),
            (-1.0, 1.842_700_792_949_715),
        ] {
            let got = erfc(x);
            assert!((got - want).abs() <= 2e-14 * want, "erfc({x}) = {got}, want {want}");
        }
        // The fast pieces agree with the slow reference everywhere they are used, piece boundaries included.
        for i in 0..=27_000 {
            let x = i as f64 * 1e-3;
            let (fast, slow) = (erfc(x), (-x * x).exp() * erfcx_reference(x));
            assert!((fast - slow).abs() <= 3e-14 * slow, "erfc({x}): {fast} vs {slow}");
        }
        // Masses of the standard normal: P(−1 ≤ Z ≤ 1) and a far tail P(8 ≤ Z ≤ 9) = Φ(−8) − Φ(−9).
        assert!((ln_gauss_mass(-1.0, 1.0).exp() - 0.682_689_492_137_086).abs() < 1e-14);
        let tail: f64 = 6.220_960_574_271_819e-16 - 1.128_588_405_953_842_2e-19;
        assert!((ln_gauss_mass(8.0, 9.0) - tail.ln()).abs() < 1e-12);
        assert!((ln_gauss_mass(-9.0, -8.0) - tail.ln()).abs() < 1e-12);
    }

    fn axis_space() -> SearchSpace {
        SearchSpace::builder()
            .uniform("x", -1.0, 2.0)
            .loguniform("lr", 1e-4, 1.0)
            .int("n", 0, 6)
            .int_log("m", 1, 40)
            .choice("c", ["a", "b", "c"])
            .build()
            .unwrap()
    }

    fn axes(space: &SearchSpace) -> Vec<(&str, Axis)> {
        space.params().filter_map(|(n, p)| Axis::new(p).map(|a| (n, a))).collect()
    }

    #[test]
    fn each_kernel_density_is_normalized_over_its_domain() {
        let space = axis_space();
        let mut rng = Rng::new(2);
        let trials: Vec<TrialRecord> = (0..7)
            .map(|i| record(i, &[], None))
            .map(|mut r| {
                r.params = space.sample(&mut rng);
                r
            })
            .collect();
        let refs: Vec<&TrialRecord> = trials.iter().collect();
        let all = axes(&space);
        for axis in &all {
            let p = Parzen::fit(std::slice::from_ref(axis), &refs);
            let total = match &axis.1 {
                // Midpoint rule on the internal interval.
                Axis::Real { lo, hi, .. } => {
                    let m = 20_000;
                    let h = (hi - lo) / m as f64;
                    let xs: Vec<Vec<f64>> = (0..m).map(|i| vec![lo + (i as f64 + 0.5) * h]).collect();
                    p.log_pdf(&xs).iter().map(|l| l.exp() * h).sum::<f64>()
                }
                Axis::Int { low, high, .. } => {
                    let xs: Vec<Vec<f64>> = (*low..=*high).map(|v| vec![v as f64]).collect();
                    p.log_pdf(&xs).iter().map(|l| l.exp()).sum()
                }
                Axis::Cat { values } => {
                    let xs: Vec<Vec<f64>> = (0..values.len()).map(|i| vec![i as f64]).collect();
                    p.log_pdf(&xs).iter().map(|l| l.exp()).sum()
                }
            };
            assert!((total - 1.0).abs() < 1e-6, "{}: total mass {total}", axis.0);
        }
        // The joint mixture over a float and a choice sums (over choices) and integrates (over the float) to 1 too.
        let joint: Vec<(&str, Axis)> = all.iter().filter(|(n, _)| *n == "x" || *n == "c").cloned().collect();
        let p = Parzen::fit(&joint, &refs);
        let m = 20_000;
        let h = 3.0 / m as f64;
        let xs: Vec<Vec<f64>> =
            (0..3).flat_map(|c| (0..m).map(move |i| vec![-1.0 + (i as f64 + 0.5) * h, c as f64])).collect();
        let total: f64 = p.log_pdf(&xs).iter().map(|l| l.exp() * h).sum();
        assert!((total - 1.0).abs() < 1e-6, "joint total mass {total}");
    }

    #[test]
    fn a_joint_component_pairs_its_own_kernels() {
        // Five trials near (x = 0, c = a), five near (x = 1.5, c = b): the choices are equally likely overall, but
        // near x = 0 the joint density favours `a`, which a product of per-parameter mixtures could not.
        let space = SearchSpace::builder().uniform("x", -1.0, 2.0).choice("c", ["a", "b", "c"]).build().unwrap();
        let trials: Vec<TrialRecord> = (0..10)
            .map(|i| {
                let (x, c) = if i % 2 == 0 { (0.01 * i as f64, "a") } else { (1.5 + 0.01 * i as f64, "b") };
                record(i, &[("x", x.into()), ("c", c.into())], None)
            })
            .collect();
        let refs: Vec<&TrialRecord> = trials.iter().collect();
        let all = axes(&space);
        let joint = Parzen::fit(&all, &refs);
        let d = joint.log_pdf(&[vec![0.0, 0.0], vec![0.0, 1.0], vec![1.5, 0.0], vec![1.5, 1.0]]);
        assert!(d[0] - d[1] > 1.0 && d[3] - d[2] > 1.0, "{d:?}");
        let marginal = Parzen::fit(&all[1..], &refs).log_pdf(&[vec![0.0], vec![1.0]]);
        assert!((marginal[0] - marginal[1]).abs() < 1e-12, "{marginal:?}");
    }

    #[test]
    fn categorical_mass_is_the_smoothed_kernel_average() {
        let space = SearchSpace::builder().choice("c", ["a", "b", "c"]).build().unwrap();
        let trials: Vec<TrialRecord> =
            ["a", "a", "c"].iter().enumerate().map(|(i, v)| record(i, &[("c", (*v).into())], None)).collect();
        let refs: Vec<&TrialRecord> = trials.iter().collect();
        let p = Parzen::fit(&axes(&space), &refs);
        // Four components of weight 1/4: three trial kernels with smoothing 1/4 per choice and the uniform prior.
        let a_kernel = 1.25 / 1.75;
        let other = 0.25 / 1.75;
        let want_a = 0.25 * (a_kernel + a_kernel + other + 1.0 / 3.0);
        let want_b = 0.25 * (other + other + other + 1.0 / 3.0);
        let got = p.log_pdf(&[vec![0.0], vec![1.0]]);
        assert!((got[0].exp() - want_a).abs() < 1e-12 && (got[1].exp() - want_b).abs() < 1e-12, "{got:?}");
    }

    #[test]
    fn truncated_draws_have_the_truncated_normal_mean() {
        // N(0.9, 0.5²) on [0, 1]: mean = μ + σ (φ(α) − φ(β)) / (Φ(β) − Φ(α)), α = −1.8, β = 0.2.
        let phi = |z: f64| (-0.5 * z * z).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let mass = ln_gauss_mass(-1.8, 0.2).exp();
        let want = 0.9 + 0.5 * (phi(-1.8) - phi(0.2)) / mass;
        let mut rng = Rng::new(4);
        let n = 200_000;
        let mut sum = 0.0;
        for _ in 0..n {
            let x = truncated_normal(0.9, 0.5, 0.0, 1.0, &mut rng);
            assert!((0.0..=1.0).contains(&x));
            sum += x;
        }
        assert!((sum / n as f64 - want).abs() < 2e-3, "{} vs {want}", sum / n as f64);
    }

    #[test]
    fn split_ranks_complete_then_pruned_by_progress_and_keeps_running_trials_bad() {
        let x = |v: f64| vec![("x", ParamValue::Float(v))];
        let pruned = |number, step, value| TrialRecord {
            number,
            params: [("x".to_string(), ParamValue::Float(0.0))].into(),
            intermediate: vec![Intermediate { step: 1, value: 100.0 }, Intermediate { step, value }],
            result: Some(TrialResult::Pruned(value)),
        };
        let mut trials: Vec<TrialRecord> = Vec::new();
        // 14 complete trials with losses 14, 13, …, 1; 6 pruned; 2 running; 1 failed: 20 finished → 2 good.
        for i in 0..14 {
            trials.push(record(i, &x(0.0), Some(TrialResult::Complete(14.0 - i as f64))));
        }
        trials.push(record(14, &x(0.0), None));
        trials.push(record(15, &x(0.0), Some(TrialResult::Failed("boom".into()))));
        trials.push(pruned(16, 3, 0.5));
        trials.push(pruned(17, 9, 7.0));
        trials.push(pruned(18, 9, 6.0));
        trials.push(pruned(19, 27, 50.0));
        trials.push(pruned(20, 3, 0.1));
        trials.push(pruned(21, 9, 0.2));
        trials.push(record(22, &x(0.0), None));
        let numbers = |v: &[&TrialRecord]| v.iter().map(|t| t.number).collect::<Vec<_>>();
        let refs: Vec<&TrialRecord> = trials.iter().collect();
        let (good, bad) = split(&refs, Direction::Minimize);
        assert_eq!(numbers(&good), [12, 13], "the two lowest complete losses");
        assert_eq!(bad.len(), 20 - 2 + 2);
        assert!(numbers(&bad).contains(&14) && numbers(&bad).contains(&22) && !numbers(&bad).contains(&15));

        // With a single complete trial, pruned ones top the good set up: the furthest (step 27) first, then the
        // best of those stopped at step 9.
        let mut few: Vec<TrialRecord> = trials.iter().filter(|t| t.number >= 13).cloned().collect();
        for extra in 30..45 {
            few.push(pruned(extra, 2, 0.0));
        }
        // 1 complete + 21 pruned = 22 finished → 3 good: trial 13, then 19 (step 27), then 21 (step 9, value 0.2).
        let few: Vec<&TrialRecord> = few.iter().collect();
        let (good, _) = split(&few, Direction::Minimize);
        assert_eq!(numbers(&good), [13, 19, 21]);
        // Maximizing flips the value order within a step but not the progress order: 19, then 17 (7.0 > 6.0).
        let (good, _) = split(&few, Direction::Maximize);
        assert_eq!(numbers(&good), [13, 17, 19]);
    }

    fn run(
        sampler: &mut dyn Sampler,
        space: &SearchSpace,
        f: &dyn Fn(&BTreeMap<String, ParamValue>) -> f64,
        n: usize,
        seed: u64,
    ) -> f64 {
        let mut trials: Vec<TrialRecord> = Vec::new();
        let mut best = f64::INFINITY;
        for number in 0..n {
            let ctx = SampleContext { space, trials: &trials, direction: Direction::Minimize, number, seed };
            let params = sampler.sample(&ctx).unwrap();
            assert_eq!(space.mismatch(&params), None);
            let v = f(&params);
            best = best.min(v);
            trials.push(TrialRecord { number, params, intermediate: vec![], result: Some(TrialResult::Complete(v)) });
        }
        best
    }

    fn median(mut xs: Vec<f64>) -> f64 {
        xs.sort_by(f64::total_cmp);
        xs[xs.len() / 2]
    }

    #[test]
    fn tpe_beats_random_search_on_mixed_spaces() {
        let space = axis_space();
        // Optimum 0 at x = 0.7, lr = 1e-2, n = 4, m = 12, c = "b".
        let f = |p: &BTreeMap<String, ParamValue>| {
            let x = p["x"].as_f64().unwrap();
            let lr = p["lr"].as_f64().unwrap();
            let n = p["n"].as_f64().unwrap();
            let m = p["m"].as_f64().unwrap();
            let c = if p["c"] == "b".into() { 0.0 } else { 0.5 };
            (x - 0.7).powi(2)
                + 0.1 * (lr.log10() + 2.0).powi(2)
                + 0.05 * (n - 4.0).powi(2)
                + (m / 12.0).ln().powi(2)
                + c
        };
        for multivariate in [false, true] {
            let mut tpe = TpeSampler::new(TpeConfig { multivariate, ..TpeConfig::default() }).unwrap();
            let ours: Vec<f64> = (0..9).map(|s| run(&mut tpe, &space, &f, 80, s)).collect();
            let random: Vec<f64> = (0..9).map(|s| run(&mut RandomSampler, &space, &f, 80, s)).collect();
            let (ours, random) = (median(ours), median(random));
            assert!(ours < 0.5 * random, "multivariate {multivariate}: tpe {ours} vs random {random}");
        }
    }

    #[test]
    fn the_first_trials_are_random_and_suggestions_are_reproducible() {
        let space = axis_space();
        fn ctx<'a>(space: &'a SearchSpace, trials: &'a [TrialRecord], number: usize) -> SampleContext<'a> {
            SampleContext { space, trials, direction: Direction::Minimize, number, seed: 8 }
        }
        let mut tpe = TpeSampler::default();
        let mut trials: Vec<TrialRecord> = Vec::new();
        for number in 0..10 {
            let p = tpe.sample(&ctx(&space, &trials, number)).unwrap();
            assert_eq!(
                p,
                RandomSampler.sample(&ctx(&space, &trials, number)).unwrap(),
                "startup trial {number} is random"
            );
            trials.push(TrialRecord {
                number,
                params: p,
                intermediate: vec![],
                result: Some(TrialResult::Complete(number as f64)),
            });
        }
        let a = tpe.sample(&ctx(&space, &trials, 10)).unwrap();
        assert_eq!(a, TpeSampler::default().sample(&ctx(&space, &trials, 10)).unwrap());
        assert_ne!(a, RandomSampler.sample(&ctx(&space, &trials, 10)).unwrap());
    }

    #[test]
    fn pending_trials_push_parallel_asks_apart() {
        // 1-D: complete history whose good region is near x = 0.3; eight workers then ask without telling.
        let space = SearchSpace::builder().uniform("x", 0.0, 1.0).build().unwrap();
        let spread = |liar: bool, seed: u64| {
            let mut rng = Rng::new(seed);
            let mut trials: Vec<TrialRecord> = (0..40)
                .map(|i| {
                    let x = rng.uniform();
                    record(i, &[("x", x.into())], Some(TrialResult::Complete((x - 0.3).abs())))
                })
                .collect();
            let mut tpe = TpeSampler::default();
            let mut xs = Vec::new();
            for number in 40..48 {
                let ctx =
                    SampleContext { space: &space, trials: &trials, direction: Direction::Minimize, number, seed };
                let p = tpe.sample(&ctx).unwrap();
                xs.push(p["x"].as_f64().unwrap());
                if liar {
                    trials.push(TrialRecord { number, params: p, intermediate: vec![], result: None });
                }
            }
            let mean = xs.iter().sum::<f64>() / xs.len() as f64;
            (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64).sqrt()
        };
        let with: Vec<f64> = (0..15).map(|s| spread(true, s)).collect();
        let without: Vec<f64> = (0..15).map(|s| spread(false, s)).collect();
        let wins = with.iter().zip(&without).filter(|(a, b)| a > b).count();
        assert!(wins >= 11, "pending trials should widen the batch: {with:?} vs {without:?}");
        assert!(median(with.clone()) > 1.3 * median(without.clone()), "{with:?} vs {without:?}");
    }
}
