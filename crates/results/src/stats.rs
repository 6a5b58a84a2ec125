//! Statistics behind the findings: bootstrap intervals over models (then their trials), the Mann–Whitney U and
//! Wilcoxon signed-rank tests, Holm's correction, Cliff's delta, and the groups of configurations a test cannot tell
//! apart. Definitions follow scipy's (`mannwhitneyu`, `wilcoxon`, `bootstrap` with `method="percentile"`), and the
//! tests check them against values scipy computed.

use crate::util::rng::Rng;

/// Why a statistic has no value: said instead of a NaN.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum StatsError {
    #[error("needs at least {needed} values, got {got}")]
    TooFew { needed: usize, got: usize },
    #[error("every value is the same ({value}), so there is no spread to test")]
    AllEqual { value: String },
    #[error("the samples differ in length ({0} and {1}) and cannot be paired")]
    Unpaired(usize, usize),
}

/// A two-sided test's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Test {
    /// U of the first sample (Mann–Whitney), or the smaller signed-rank sum (Wilcoxon).
    pub statistic: f64,
    pub p: f64,
    /// The exact distribution, or the normal approximation.
    pub exact: bool,
}

/// The median of `v` (which must not be empty).
pub fn median(v: &[f64]) -> f64 {
    // A selection, not a sort: the bootstrap takes the median of every resample.
    let mut s = v.to_vec();
    let m = s.len() / 2;
    let (below, middle, _) = s.select_nth_unstable_by(m, f64::total_cmp);
    let upper = *middle;
    if v.len().is_multiple_of(2) {
        // The largest value below the middle is the one a sort would put just before it.
        let lower = below.iter().copied().max_by(f64::total_cmp).unwrap_or(upper);
        (lower + upper) / 2.0
    } else {
        upper
    }
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

/// Ranks 1..=n of `v`, ties given their average rank; and Σ (t³ − t) over the tie groups.
fn ranks(v: &[f64]) -> (Vec<f64>, f64) {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut ties = 0.0;
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        order[i..=j].iter().for_each(|&k| r[k] = rank);
        let t = (j - i + 1) as f64;
        ties += t * t * t - t;
        i = j + 1;
    }
    (r, ties)
}

/// The standard normal survival function, P(Z > z), by the complementary error function.
fn normal_sf(z: f64) -> f64 {
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// erfc to about 1e-15 relative error: a continued fraction for large |x|, the series of erf for small.
fn erfc(x: f64) -> f64 {
    if x < 0.0 {
        return 2.0 - erfc(-x);
    }
    if x < 2.0 {
        // erf(x) = 2/√π Σ (−1)^n x^(2n+1) / (n! (2n+1))
        let (mut term, mut sum, x2) = (x, x, x * x);
        for n in 1..100 {
            term *= -x2 / n as f64;
            let add = term / (2 * n + 1) as f64;
            sum += add;
            if add.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        return 1.0 - sum * std::f64::consts::FRAC_2_SQRT_PI;
    }
    // Lentz's continued fraction: erfc(x) = exp(−x²)/√π · 1/(x + 1/2/(x + 1/(x + 3/2/(x + …)))).
    let tiny = 1e-300;
    let mut f = x;
    let (mut c, mut d) = (x, 0.0);
    for n in 1..300 {
        let a = n as f64 / 2.0;
        d = x + a * d;
        d = if d.abs() < tiny { tiny } else { d };
        c = x + a / c;
        c = if c.abs() < tiny { tiny } else { c };
        d = 1.0 / d;
        let delta = c * d;
        f *= delta;
        if (delta - 1.0).abs() < 1e-16 {
            break;
        }
    }
    (-x * x).exp() / std::f64::consts::PI.sqrt() / f
}

/// The exact null distribution of U for samples of `n1` and `n2` values without ties, as a cumulative distribution
/// over U = 0..=n1·n2. The number of orders giving each U are the coefficients of the Gaussian binomial
/// [n1 + n2 choose k]_q = Π_{i=1..k} (1 − q^{n−k+i}) / (1 − q^i) with k = min(n1, n2): k products and divisions
/// by binomials, each linear in the n1·n2 + 1 coefficients, so memory stays linear too.
fn mann_whitney_exact_cdf(n1: usize, n2: usize) -> Vec<f64> {
    let (n, k) = (n1 + n2, n1.min(n2));
    let len = n1 * n2 + 1;
    let mut c = vec![0.0f64; len];
    c[0] = 1.0;
    for i in 1..=k {
        // × (1 − q^{n−k+i}), from the top so that each coefficient reads its old neighbour.
        let up = n - k + i;
        for u in (up..len).rev() {
            c[u] -= c[u - up];
        }
        // ÷ (1 − q^i): the series division, c[u] += c[u − i] in increasing u.
        for u in i..len {
            c[u] += c[u - i];
        }
    }
    let total: f64 = c.iter().sum();
    let mut acc = 0.0;
    c.iter()
        .map(|v| {
            acc += v / total;
            acc
        })
        .collect()
}

/// The two-sided Mann–Whitney U test of `a` against `b`: exact when a sample has at most 8 values and there are no
/// ties, else the normal approximation with the continuity and tie corrections (scipy's `method="auto"`).
pub fn mann_whitney(a: &[f64], b: &[f64]) -> Result<Test, StatsError> {
    let (n1, n2) = (a.len(), b.len());
    if n1 == 0 || n2 == 0 {
        return Err(StatsError::TooFew { needed: 1, got: n1.min(n2) });
    }
    let all: Vec<f64> = a.iter().chain(b).copied().collect();
    if all.iter().all(|&v| v == all[0]) {
        return Err(StatsError::AllEqual { value: crate::util::numbers::shortest(all[0]) });
    }
    let (r, ties) = ranks(&all);
    let r1: f64 = r[..n1].iter().sum();
    let u1 = r1 - (n1 * (n1 + 1)) as f64 / 2.0;
    let (n1f, n2f) = (n1 as f64, n2 as f64);
    if ties == 0.0 && n1.min(n2) <= 8 {
        let cdf = mann_whitney_exact_cdf(n1, n2);
        let u2 = n1f * n2f - u1;
        let u = u1.max(u2) as usize;
        // P(U ≥ u) by symmetry is P(U ≤ n1 n2 − u).
        let tail = cdf[(n1 * n2).saturating_sub(u)];
        return Ok(Test { statistic: u1, p: (2.0 * tail).min(1.0), exact: true });
    }
    let n = n1f + n2f;
    let mu = n1f * n2f / 2.0;
    let sigma = (n1f * n2f / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)))).sqrt();
    let u = u1.max(n1f * n2f - u1);
    let z = (u - mu - 0.5) / sigma;
    Ok(Test { statistic: u1, p: (2.0 * normal_sf(z)).clamp(0.0, 1.0), exact: false })
}

/// The two-sided Wilcoxon signed-rank test of paired `x` and `y` (zero differences dropped): exact for at most 50
/// pairs without ties or zeros, else the normal approximation with the tie correction and no continuity correction
/// (scipy's `wilcoxon` with its defaults).
pub fn wilcoxon(x: &[f64], y: &[f64]) -> Result<Test, StatsError> {
    if x.len() != y.len() {
        return Err(StatsError::Unpaired(x.len(), y.len()));
    }
    let d: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).filter(|d| *d != 0.0).collect();
    let zeros = x.len() - d.len();
    if d.is_empty() {
        return Err(StatsError::AllEqual { value: "0 (every pair is equal)".into() });
    }
    let abs: Vec<f64> = d.iter().map(|v| v.abs()).collect();
    let (r, ties) = ranks(&abs);
    let plus: f64 = r.iter().zip(&d).filter(|(_, d)| **d > 0.0).map(|(r, _)| r).sum();
    let n = d.len();
    let total = (n * (n + 1)) as f64 / 2.0;
    let t = plus.min(total - plus);
    if ties == 0.0 && zeros == 0 && n <= 50 {
        // counts[s]: subsets of the ranks 1..=n summing to s.
        let mut counts = vec![0.0f64; total as usize + 1];
        counts[0] = 1.0;
        for k in 1..=n {
            for s in (k..counts.len()).rev() {
                counts[s] += counts[s - k];
            }
        }
        let all = 2f64.powi(n as i32);
        let tail: f64 = counts[..=t as usize].iter().sum::<f64>() / all;
        return Ok(Test { statistic: t, p: (2.0 * tail).min(1.0), exact: true });
    }
    let nf = n as f64;
    let mu = nf * (nf + 1.0) / 4.0;
    let sigma = (nf * (nf + 1.0) * (2.0 * nf + 1.0) / 24.0 - ties / 48.0).sqrt();
    let z = (t - mu) / sigma;
    Ok(Test { statistic: t, p: (2.0 * normal_sf(z.abs())).clamp(0.0, 1.0), exact: false })
}

/// Holm's step-down adjustment of `p` (each at most 1, never below an earlier-ranked one's), in `p`'s order.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..p.len()).collect();
    order.sort_by(|&a, &b| p[a].total_cmp(&p[b]));
    let m = p.len();
    let mut adjusted = vec![0.0; m];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max((m - rank) as f64 * p[i]);
        adjusted[i] = running.min(1.0);
    }
    adjusted
}

/// Cliff's delta of `a` over `b`: P(a > b) − P(a < b), in [−1, 1]; for IAE, negative means `a` is better.
pub fn cliffs_delta(a: &[f64], b: &[f64]) -> Result<f64, StatsError> {
    if a.is_empty() || b.is_empty() {
        return Err(StatsError::TooFew { needed: 1, got: a.len().min(b.len()) });
    }
    let mut score = 0i64;
    for x in a {
        for y in b {
            score += i64::from(x > y) - i64::from(x < y);
        }
    }
    Ok(score as f64 / (a.len() * b.len()) as f64)
}

/// A statistic of pooled trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Statistic {
    Mean,
    Median,
}

impl Statistic {
    pub fn of(self, v: &[f64]) -> f64 {
        match self {
            Statistic::Mean => mean(v),
            Statistic::Median => median(v),
        }
    }
}

/// The percentile bootstrap interval (`level`, e.g. 0.95) of `statistic` over the trials of `models` (each model's
/// trials), resampling models with replacement and then, within each drawn model, its trials: models are the unit of
/// replication. Draws come from `rng`.
pub fn bootstrap(
    models: &[Vec<f64>],
    statistic: Statistic,
    level: f64,
    resamples: usize,
    rng: &mut Rng,
) -> Result<(f64, f64), StatsError> {
    let models: Vec<&Vec<f64>> = models.iter().filter(|m| !m.is_empty()).collect();
    if models.len() < 2 {
        return Err(StatsError::TooFew { needed: 2, got: models.len() });
    }
    let mut values = Vec::with_capacity(resamples);
    let mut pool = Vec::new();
    for _ in 0..resamples {
        pool.clear();
        for _ in 0..models.len() {
            let m = models[rng.below(models.len() as u64) as usize];
            if m.len() == 1 {
                pool.push(m[0]);
            } else {
                for _ in 0..m.len() {
                    pool.push(m[rng.below(m.len() as u64) as usize]);
                }
            }
        }
        values.push(statistic.of(&pool));
    }
    values.sort_by(f64::total_cmp);
    let alpha = (1.0 - level) / 2.0;
    Ok((percentile(&values, alpha), percentile(&values, 1.0 - alpha)))
}

/// The `q` quantile of sorted `v`, linearly interpolated (numpy's default).
fn percentile(v: &[f64], q: f64) -> f64 {
    let h = q * (v.len() - 1) as f64;
    let (lo, f) = (h.floor() as usize, h - h.floor());
    if lo + 1 < v.len() {
        v[lo] + f * (v[lo + 1] - v[lo])
    } else {
        v[lo]
    }
}

/// The groups of configurations the tests cannot tell apart, as letters per configuration (a compact letter
/// display): `differ(i, j)` says whether two differ significantly, and two configurations share a letter exactly
/// when they do not. A group is a maximal set of which no two differ (a maximal clique of the "not told apart"
/// graph); groups are lettered in the order of their best member, configurations being numbered best first.
pub fn groups_of(n: usize, differ: &dyn Fn(usize, usize) -> bool) -> Vec<String> {
    let alike = |i: usize, j: usize| i != j && !differ(i.min(j), i.max(j));
    let mut cliques: Vec<Vec<usize>> = Vec::new();
    // Bron–Kerbosch with a pivot: few configurations, so plain sets of indices do.
    fn expand(
        r: &mut Vec<usize>,
        mut p: Vec<usize>,
        mut x: Vec<usize>,
        alike: &dyn Fn(usize, usize) -> bool,
        out: &mut Vec<Vec<usize>>,
    ) {
        if p.is_empty() && x.is_empty() {
            let mut clique = r.clone();
            clique.sort_unstable();
            out.push(clique);
            return;
        }
        let pivot = p.iter().chain(&x).copied().max_by_key(|&u| p.iter().filter(|&&v| alike(u, v)).count());
        let candidates: Vec<usize> = p.iter().copied().filter(|&v| pivot.is_none_or(|u| !alike(u, v))).collect();
        for v in candidates {
            r.push(v);
            let keep = |set: &[usize]| set.iter().copied().filter(|&w| alike(v, w)).collect::<Vec<_>>();
            expand(r, keep(&p), keep(&x), alike, out);
            r.pop();
            p.retain(|&w| w != v);
            x.push(v);
        }
    }
    expand(&mut Vec::new(), (0..n).collect(), Vec::new(), &alike, &mut cliques);
    cliques.sort();
    let mut letters = vec![String::new(); n];
    for (g, clique) in cliques.iter().enumerate() {
        let letter = char::from(b'a' + (g % 26) as u8);
        clique.iter().for_each(|&k| letters[k].push(letter));
    }
    letters
}

/// Resamples of every bootstrap interval moldy reports.
pub const RESAMPLES: usize = 10_000;

/// The generator of the reported intervals: a fixed named stream, so one database always gives the same numbers.
pub fn bootstrap_rng() -> Rng {
    Rng::new(0).fork(crate::util::rng::streams::BOOTSTRAP)
}

/// One model of a configuration: its seed index (for pairing) and the values of its trials.
#[derive(Debug, Clone, PartialEq)]
pub struct Replicate {
    pub seed: Option<usize>,
    pub trials: Vec<f64>,
}

/// The mean of each model's trials: the values the tests compare (models are the unit of replication).
pub fn model_means(models: &[Replicate]) -> Vec<f64> {
    models.iter().filter(|m| !m.trials.is_empty()).map(|m| mean(&m.trials)).collect()
}

/// One pair of configurations compared.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    pub a: usize,
    pub b: usize,
    /// Wilcoxon signed-rank on the models of shared seeds, or Mann–Whitney U.
    pub paired: bool,
    pub test: Result<Test, StatsError>,
    /// Cliff's delta of `a` over `b` (negative: `a` has lower values).
    pub delta: Result<f64, StatsError>,
    /// The p-value after Holm's correction over the pairs it was adjusted with.
    pub p_holm: Option<f64>,
}

impl Pair {
    /// Whether the pair differs at level `alpha` after the correction.
    pub fn differs(&self, alpha: f64) -> bool {
        self.p_holm.is_some_and(|p| p < alpha)
    }
}

/// The values of `a` and `b` paired by seed, when both have the same seeds and one model each per seed.
fn paired_values(a: &[Replicate], b: &[Replicate]) -> Option<(Vec<f64>, Vec<f64>)> {
    let seeds = |g: &[Replicate]| -> Option<std::collections::BTreeMap<usize, f64>> {
        let mut m = std::collections::BTreeMap::new();
        for r in g.iter().filter(|r| !r.trials.is_empty()) {
            if m.insert(r.seed?, mean(&r.trials)).is_some() {
                return None;
            }
        }
        Some(m)
    };
    let (sa, sb) = (seeds(a)?, seeds(b)?);
    if sa.len() < 2 || sa.keys().ne(sb.keys()) {
        return None;
    }
    Some((sa.into_values().collect(), sb.into_values().collect()))
}

/// Each configuration against `reference` (default: the best configuration with at least two models, lowest median
/// of its models' means: a single trial cannot anchor a test), Holm over these tests.
pub fn against(groups: &[Vec<Replicate>], reference: Option<usize>, paired: bool) -> (usize, Vec<Pair>) {
    let order = by_median(groups);
    let reference = reference
        .unwrap_or_else(|| order.iter().copied().find(|&k| model_means(&groups[k]).len() >= 2).unwrap_or(order[0]));
    let pairs: Vec<(usize, usize)> =
        order.iter().copied().filter(|&k| k != reference).map(|k| (k, reference)).collect();
    (reference, compare(groups, &pairs, paired))
}

/// The configurations best first: lowest median of their models' means, those without a model last.
fn by_median(groups: &[Vec<Replicate>]) -> Vec<usize> {
    let median_of = |g: &[Replicate]| {
        let v = model_means(g);
        if v.is_empty() {
            f64::INFINITY
        } else {
            median(&v)
        }
    };
    let mut order: Vec<usize> = (0..groups.len()).collect();
    order.sort_by(|&a, &b| median_of(&groups[a]).total_cmp(&median_of(&groups[b])));
    order
}

/// Compares configurations `pairs` (indices into `groups`): each by the Wilcoxon signed-rank test where `paired`
/// is asked and valid (the same seeds on both sides), else by Mann–Whitney U; Holm's correction over these pairs.
pub fn compare(groups: &[Vec<Replicate>], pairs: &[(usize, usize)], paired: bool) -> Vec<Pair> {
    let mut out: Vec<Pair> = pairs
        .iter()
        .map(|&(a, b)| {
            let (va, vb) = (model_means(&groups[a]), model_means(&groups[b]));
            let matched = if paired { paired_values(&groups[a], &groups[b]) } else { None };
            let (test, paired) = match &matched {
                Some((x, y)) => (wilcoxon(x, y), true),
                None => (mann_whitney(&va, &vb), false),
            };
            Pair { a, b, paired, test, delta: cliffs_delta(&va, &vb), p_holm: None }
        })
        .collect();
    let tested: Vec<usize> = (0..out.len()).filter(|&k| out[k].test.is_ok()).collect();
    let p: Vec<f64> = tested.iter().map(|&k| out[k].test.as_ref().map_or(1.0, |t| t.p)).collect();
    for (&k, adjusted) in tested.iter().zip(holm(&p)) {
        out[k].p_holm = Some(adjusted);
    }
    out
}

/// The configurations best first (lowest median of their models' means; those without a model last) and their
/// letters: configurations sharing a letter are not told apart by the tests of all pairs at level `alpha`.
pub fn ranking(groups: &[Vec<Replicate>], alpha: f64, paired: bool) -> (Vec<usize>, Vec<String>) {
    let order = by_median(groups);
    let pairs: Vec<(usize, usize)> = (0..order.len()).flat_map(|i| (i + 1..order.len()).map(move |j| (i, j))).collect();
    let ranked: Vec<Vec<Replicate>> = order.iter().map(|&k| groups[k].clone()).collect();
    let compared = compare(&ranked, &pairs, paired);
    let differ = |i: usize, j: usize| {
        let (i, j) = (i.min(j), i.max(j));
        compared.iter().any(|p| p.a == i && p.b == j && p.differs(alpha))
    };
    let letters = groups_of(order.len(), &differ);
    (order, letters)
}

/// The spread of a per-period quantity (its finite values), s: NaN throughout when there are none. The quantiles
/// are nearest-rank: p of n sorted values is the one at index round((n − 1)·p).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    pub count: usize,
    pub min: f64,
    pub p50: f64,
    pub p99: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(values: impl Iterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = values.filter(|v| v.is_finite()).collect();
        if v.is_empty() {
            return Spread { count: 0, min: f64::NAN, p50: f64::NAN, p99: f64::NAN, max: f64::NAN };
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
        Spread { count: v.len(), min: v[0], p50: q(0.5), p99: q(0.99), max: v[v.len() - 1] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spread_is_nearest_rank_over_the_finite_values() {
        // 1..=100 shuffled, with NaN and infinities that are no measurement.
        let values = (0..100).map(|k| ((k * 37) % 100 + 1) as f64).chain([f64::NAN, f64::INFINITY, f64::NEG_INFINITY]);
        let s = Spread::of(values);
        // Index round(99 · 0.5) = 50 (the 51st value), round(99 · 0.99) = 98 (the 99th).
        assert_eq!((s.count, s.min, s.p50, s.p99, s.max), (100, 1.0, 51.0, 99.0, 100.0));
        let none = Spread::of([f64::NAN].into_iter());
        assert_eq!(none.count, 0);
        assert!(none.min.is_nan() && none.p50.is_nan() && none.p99.is_nan() && none.max.is_nan());
    }

    #[test]
    fn the_median_is_the_middle_of_the_sorted_values() {
        let mut rng = Rng::new(3);
        for n in 1..40usize {
            // Few distinct values, so that ties fall on the middle too.
            let v: Vec<f64> = (0..n).map(|_| (rng.below(7) as f64) * 0.5 - 1.0).collect();
            let mut sorted = v.clone();
            sorted.sort_by(f64::total_cmp);
            let middle = if n.is_multiple_of(2) { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 } else { sorted[n / 2] };
            assert_eq!(median(&v), middle, "{v:?}");
        }
        assert_eq!(median(&[3.0, 1.0, 2.0, 10.0]), 2.5);
    }

    fn reference() -> serde_json::Value {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/stats/reference.json");
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
    }

    fn floats(v: &serde_json::Value) -> Vec<f64> {
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs().max(1e-300)
    }

    #[test]
    fn mann_whitney_matches_scipy() {
        for case in reference()["mann_whitney"].as_array().unwrap() {
            let (a, b) = (floats(&case["a"]), floats(&case["b"]));
            let t = mann_whitney(&a, &b).unwrap();
            assert_eq!(t.statistic, case["u"].as_f64().unwrap(), "U of {a:?}");
            let p = case["p_auto"].as_f64().unwrap();
            assert!(close(t.p, p, 1e-9), "p {} against scipy's {p} ({} values and {})", t.p, a.len(), b.len());
            let scipy_exact = case.get("p_exact").is_some_and(|e| e.as_f64() == Some(p));
            assert_eq!(t.exact, scipy_exact, "exact or not, as scipy's auto chose");
        }
    }

    #[test]
    fn wilcoxon_matches_scipy() {
        for case in reference()["wilcoxon"].as_array().unwrap() {
            let (x, y) = (floats(&case["x"]), floats(&case["y"]));
            let t = wilcoxon(&x, &y).unwrap();
            assert_eq!(t.statistic, case["statistic"].as_f64().unwrap());
            let p = case.get("p_exact").and_then(|p| p.as_f64()).unwrap_or_else(|| case["p_approx"].as_f64().unwrap());
            assert!(close(t.p, p, 1e-9), "p {} against scipy's {p}", t.p);
        }
    }

    #[test]
    fn bootstrap_intervals_match_scipy_within_resampling_noise() {
        for case in reference()["bootstrap"].as_array().unwrap() {
            let data = floats(&case["data"]);
            let models: Vec<Vec<f64>> = data.iter().map(|&v| vec![v]).collect();
            for (name, statistic) in [("mean", Statistic::Mean), ("median", Statistic::Median)] {
                let expected = floats(&case[name]);
                let (lo, hi) = bootstrap(&models, statistic, 0.95, 40_000, &mut Rng::new(5)).unwrap();
                let width = expected[1] - expected[0];
                for (got, want) in [(lo, expected[0]), (hi, expected[1])] {
                    assert!((got - want).abs() < 0.05 * width, "{name}: [{lo}, {hi}] against scipy's {expected:?}");
                }
            }
        }
        // Several trials per model: the interval widens beyond that of the models' own values.
        let models: Vec<Vec<f64>> = (0..10).map(|k| vec![k as f64, k as f64 + 4.0, k as f64 - 4.0]).collect();
        let means: Vec<Vec<f64>> = (0..10).map(|k| vec![k as f64]).collect();
        let nested = bootstrap(&models, Statistic::Mean, 0.95, 4000, &mut Rng::new(1)).unwrap();
        let flat = bootstrap(&means, Statistic::Mean, 0.95, 4000, &mut Rng::new(1)).unwrap();
        assert!(nested.1 - nested.0 > flat.1 - flat.0, "{nested:?} vs {flat:?}");
    }

    #[test]
    fn cliffs_delta_and_holm_match_their_definitions() {
        let r = reference();
        for case in r["cliffs_delta"].as_array().unwrap() {
            let d = cliffs_delta(&floats(&case["a"]), &floats(&case["b"])).unwrap();
            assert!((d - case["delta"].as_f64().unwrap()).abs() < 1e-12);
        }
        for case in r["holm"].as_array().unwrap() {
            let got = holm(&floats(&case["p"]));
            for (g, w) in got.iter().zip(floats(&case["adjusted"])) {
                assert!((g - w).abs() < 1e-12, "{got:?}");
            }
        }
    }

    #[test]
    fn the_exact_u_distribution_counts_every_order() {
        // All C(7, 3) = 35 orders of 3 against 4 values, U by brute force.
        let mut counts = [0usize; 13];
        for mask in 0u32..128 {
            if mask.count_ones() != 3 {
                continue;
            }
            // Positions 0..7 in increasing order; a set bit is a value of the first sample; U counts the pairs
            // (first-sample value, second-sample value) with the first larger.
            let u: usize =
                (0..7).filter(|&p| mask >> p & 1 == 1).map(|p| (0..p).filter(|&q| mask >> q & 1 == 0).count()).sum();
            counts[u] += 1;
        }
        let cdf = mann_whitney_exact_cdf(3, 4);
        let mut acc = 0.0;
        for (u, c) in counts.iter().enumerate() {
            acc += *c as f64 / 35.0;
            assert!((cdf[u] - acc).abs() < 1e-12, "U = {u}");
        }
        assert_eq!(mann_whitney_exact_cdf(4, 3), cdf);
        // Large samples stay cheap: 8 against 5000 values.
        let big = mann_whitney_exact_cdf(8, 5000);
        assert_eq!(big.len(), 40_001);
        assert!((big[40_000] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn degenerate_samples_say_why_instead_of_nan() {
        assert_eq!(
            mann_whitney(&[2.0, 2.0], &[2.0]).unwrap_err().to_string(),
            "every value is the same (2), so there is no spread to test"
        );
        assert!(matches!(mann_whitney(&[], &[1.0]), Err(StatsError::TooFew { .. })));
        assert!(matches!(
            bootstrap(&[vec![1.0, 2.0]], Statistic::Mean, 0.95, 100, &mut Rng::new(1)),
            Err(StatsError::TooFew { needed: 2, got: 1 })
        ));
        assert!(matches!(wilcoxon(&[1.0, 2.0], &[1.0, 2.0]), Err(StatsError::AllEqual { .. })));
        assert!(matches!(wilcoxon(&[1.0], &[1.0, 2.0]), Err(StatsError::Unpaired(1, 2))));
        // One model against many is a valid (weak) test, not an error.
        assert!(mann_whitney(&[5.0], &[1.0, 2.0, 3.0]).unwrap().p > 0.2);
    }

    #[test]
    fn erfc_and_the_normal_tail_match_known_values() {
        // Φ(−1.96) and Φ(−3), from tables of the normal distribution; erfc(0.5) and erfc(3).
        assert!((normal_sf(1.959_963_984_540_054) - 0.025).abs() < 1e-15);
        assert!((normal_sf(3.0) - 0.001_349_898_031_630_094_6).abs() < 1e-16);
        assert!((erfc(0.5) - 0.479_500_122_186_953_5).abs() < 1e-15);
        assert!((erfc(3.0) - 2.209_049_699_858_544e-5).abs() < 1e-19);
        assert!((erfc(-1.0) - 1.842_700_792_949_715).abs() < 1e-15);
    }

    #[test]
    fn groups_are_maximal_runs_of_configurations_no_test_separates() {
        // 0 ~ 1 ~ 2, 2 ~ 3, and 0 differs from 3, 1 from 3.
        let differ = |i: usize, j: usize| matches!((i.min(j), i.max(j)), (0, 3) | (1, 3));
        assert_eq!(groups_of(4, &differ), ["a", "a", "ab", "b"]);
        assert_eq!(groups_of(3, &|_, _| false), ["a", "a", "a"]);
        assert_eq!(groups_of(3, &|_, _| true), ["a", "b", "c"]);
        // Not an interval: 0 ~ 1 and 0 ~ 2, but 1 differs from 2. 0 shares a letter with each, 1 and 2 none.
        let split = |i: usize, j: usize| (i, j) == (1, 2);
        assert_eq!(groups_of(3, &split), ["ab", "a", "b"]);
        // Sharing a letter is exactly "not told apart", on every pattern of 5 configurations.
        for mask in 0u32..1024 {
            let pairs: Vec<(usize, usize)> = (0..5).flat_map(|i| (i + 1..5).map(move |j| (i, j))).collect();
            let differ = |i: usize, j: usize| mask >> pairs.iter().position(|&p| p == (i, j)).unwrap() & 1 == 1;
            let letters = groups_of(5, &differ);
            for &(i, j) in &pairs {
                let share = letters[i].chars().any(|c| letters[j].contains(c));
                assert_eq!(share, !differ(i, j), "mask {mask:b}: {letters:?}");
            }
        }
    }

    #[test]
    fn comparisons_pair_by_seed_only_when_the_seeds_match_and_rank_with_letters() {
        let rep = |seed: usize, v: f64| Replicate { seed: Some(seed), trials: vec![v] };
        // b is a + 1 on every seed, with a spread across seeds far larger than that shift: paired, the shift is
        // plain; unpaired, it drowns in the spread.
        let a: Vec<Replicate> = (0..12).map(|k| rep(k, 10.0 * k as f64)).collect();
        let b: Vec<Replicate> = (0..12).map(|k| rep(k, 10.0 * k as f64 + 1.0 + 0.01 * k as f64)).collect();
        let far: Vec<Replicate> = (0..12).map(|k| rep(k, 500.0 + k as f64)).collect();
        let groups = vec![a.clone(), b.clone(), far];
        let paired = compare(&groups, &[(0, 1)], true);
        assert!(paired[0].paired && paired[0].test.as_ref().unwrap().p < 0.001, "{paired:?}");
        let unpaired = compare(&groups, &[(0, 1)], false);
        assert!(!unpaired[0].paired && unpaired[0].test.as_ref().unwrap().p > 0.5, "{unpaired:?}");
        // Other seeds on one side: no pairing, whatever was asked.
        let shifted: Vec<Replicate> = (0..12).map(|k| rep(k + 100, 10.0 * k as f64 + 1.0)).collect();
        assert!(!compare(&[a.clone(), shifted], &[(0, 1)], true)[0].paired);
        // Holm over the three pairs; `far` differs from both, a and b not (unpaired).
        let (order, letters) = ranking(&groups, 0.05, false);
        assert_eq!(order, [0, 1, 2]);
        assert_eq!(letters, ["a", "a", "b"]);
        let all = compare(&groups, &[(0, 1), (0, 2), (1, 2)], false);
        let raw: Vec<f64> = all.iter().map(|p| p.test.as_ref().unwrap().p).collect();
        let holm_p: Vec<f64> = all.iter().map(|p| p.p_holm.unwrap()).collect();
        assert_eq!(holm_p, holm(&raw));
        assert!(all[1].delta.as_ref().unwrap() < &-0.99, "a is below far everywhere");
        // A configuration of one constant model cannot be tested: said, not NaN, and left out of the correction.
        let one = vec![vec![rep(0, 3.0)], vec![rep(0, 3.0)]];
        let c = compare(&one, &[(0, 1)], false);
        assert!(matches!(c[0].test, Err(StatsError::AllEqual { .. })) && c[0].p_holm.is_none());
    }
}
