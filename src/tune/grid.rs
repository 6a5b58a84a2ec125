//! Grid search: every combination of each parameter's grid values exactly once, in a seeded random order so that a
//! study stopped early has still spread over the whole grid.

use std::collections::BTreeMap;

use super::error::TuneError;
use super::sampler::{SampleContext, Sampler};
use super::space::{Param, ParamValue, SearchSpace};
use crate::util::rng::Rng;

/// Most grid points the sampler enumerates (its visiting order is a stored permutation).
const MAX_POINTS: usize = 1_000_000;

/// Visits grid points in a seeded order; trial `k` gets the `k`-th point, so the order survives a resume. When
/// every point has been used, `ask` fails with [`TuneError::GridExhausted`] rather than repeating points.
#[derive(Debug, Clone)]
pub struct GridSampler {
    points: usize,
    /// (seed, grid size) → visiting order, built on first use.
    order: Option<(u64, usize, Vec<u32>)>,
}

impl GridSampler {
    /// `points` evenly spaced values per continuous parameter (bounds included; one point is the midpoint).
    pub fn new(points: usize) -> Result<Self, TuneError> {
        if points == 0 {
            return Err(TuneError::InvalidConfig {
                what: "grid sampler",
                message: "it needs at least 1 point per continuous parameter".into(),
            });
        }
        Ok(Self { points, order: None })
    }

    /// Number of grid points of `space` with `points` values per continuous parameter.
    pub fn grid_size(space: &SearchSpace, points: usize) -> u128 {
        space.params().map(|(_, p)| axis_len(p, points)).fold(1u128, |acc, n| acc.saturating_mul(n))
    }
}

fn axis_len(param: &Param, points: usize) -> u128 {
    match param {
        Param::Choice(values) => values.len() as u128,
        Param::Int { low, high, .. } => (*high as i128 - *low as i128 + 1) as u128,
        Param::Uniform { .. } | Param::LogUniform { .. } => points as u128,
        Param::Fixed(_) => 1,
    }
}

/// The `i`-th of `n` evenly spaced values from `low` to `high`, both included.
fn spaced(low: f64, high: f64, i: usize, n: usize) -> f64 {
    if n == 1 {
        0.5 * (low + high)
    } else if i + 1 == n {
        high
    } else {
        low + (high - low) * i as f64 / (n - 1) as f64
    }
}

fn axis_value(param: &Param, i: usize, points: usize) -> ParamValue {
    match param {
        Param::Choice(values) => values[i].clone(),
        Param::Int { low, .. } => ParamValue::Int(low + i as i64),
        Param::Uniform { low, high } => ParamValue::Float(spaced(*low, *high, i, points)),
        Param::LogUniform { low, high } => {
            ParamValue::Float(spaced(low.ln(), high.ln(), i, points).exp().clamp(*low, *high))
        }
        Param::Fixed(v) => v.clone(),
    }
}

impl Sampler for GridSampler {
    fn sample(&mut self, ctx: &SampleContext<'_>) -> Result<BTreeMap<String, ParamValue>, TuneError> {
        let size = Self::grid_size(ctx.space, self.points);
        if size > MAX_POINTS as u128 {
            return Err(TuneError::GridTooLarge { size, limit: MAX_POINTS });
        }
        let size = size as usize;
        if ctx.number >= size {
            return Err(TuneError::GridExhausted { number: ctx.number, size });
        }
        let stale = !matches!(&self.order, Some((seed, n, _)) if *seed == ctx.seed && *n == size);
        if stale {
            let mut order: Vec<u32> = (0..size as u32).collect();
            Rng::new(ctx.seed).fork(crate::util::rng::streams::GRID_ORDER).shuffle(&mut order);
            self.order = Some((ctx.seed, size, order));
        }
        let (_, _, order) = self.order.as_ref().expect("order was just built");
        // Mixed-radix decoding of the point index, first parameter fastest.
        let mut rest = order[ctx.number] as usize;
        let mut params = BTreeMap::new();
        for (name, param) in ctx.space.params() {
            let len = axis_len(param, self.points) as usize;
            params.insert(name.to_string(), axis_value(param, rest % len, self.points));
            rest /= len;
        }
        Ok(params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::Direction;

    fn ask(
        sampler: &mut GridSampler,
        space: &SearchSpace,
        number: usize,
    ) -> Result<BTreeMap<String, ParamValue>, TuneError> {
        sampler.sample(&SampleContext { space, trials: &[], direction: Direction::Minimize, number, seed: 7 })
    }

    #[test]
    fn visits_every_combination_once_then_stops() {
        let space = SearchSpace::builder()
            .choice("act", ["relu", "tanh"])
            .int("layers", 1, 3)
            .uniform("dropout", 0.0, 0.5)
            .loguniform("lr", 1e-4, 1e-2)
            .fixed("epochs", 10)
            .build()
            .unwrap();
        let mut grid = GridSampler::new(3).unwrap();
        assert_eq!(GridSampler::grid_size(&space, 3), 2 * 3 * 3 * 3);
        let mut seen: Vec<String> = (0..54).map(|k| format!("{:?}", ask(&mut grid, &space, k).unwrap())).collect();
        let first_ten = seen[..10].to_vec();
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 54, "no point repeats");

        // The expected grid, built independently: the cartesian product of the documented axis values.
        let mut expected = Vec::new();
        for act in ["relu", "tanh"] {
            for layers in 1..=3i64 {
                for dropout in [0.0, 0.25, 0.5] {
                    for lr in [1e-4, 1e-3, 1e-2] {
                        let p: BTreeMap<String, ParamValue> = [
                            ("act".to_string(), ParamValue::from(act)),
                            ("layers".to_string(), layers.into()),
                            ("dropout".to_string(), dropout.into()),
                            ("epochs".to_string(), 10.into()),
                            ("lr".to_string(), lr.into()),
                        ]
                        .into();
                        expected.push(p);
                    }
                }
            }
        }
        for k in 0..54 {
            let got = ask(&mut grid, &space, k).unwrap();
            let hit = expected.iter().any(|e| {
                e.iter().all(|(n, v)| match (v, &got[n]) {
                    (ParamValue::Float(a), ParamValue::Float(b)) => (a - b).abs() <= 1e-12 * a.abs().max(1e-300),
                    (a, b) => a == b,
                })
            });
            assert!(hit, "trial {k} is off the grid: {got:?}");
        }
        // The order is shuffled, not lexicographic: the first ten points do not all share the slowest axis value.
        assert!(first_ten.iter().any(|p| p.contains("relu")) && first_ten.iter().any(|p| p.contains("tanh")));
        let err = ask(&mut grid, &space, 54).unwrap_err();
        assert_eq!(err, TuneError::GridExhausted { number: 54, size: 54 });
        assert!(err.to_string().contains("all 54 grid points are used"));
    }

    #[test]
    fn oversized_grids_and_zero_points_are_refused() {
        let space = SearchSpace::builder().int("a", 0, 9_999).int("b", 0, 9_999).build().unwrap();
        let err = ask(&mut GridSampler::new(5).unwrap(), &space, 0).unwrap_err();
        assert_eq!(err, TuneError::GridTooLarge { size: 100_000_000, limit: MAX_POINTS });
        assert!(GridSampler::new(0).is_err());
        let one = SearchSpace::builder().uniform("x", 2.0, 4.0).build().unwrap();
        assert_eq!(ask(&mut GridSampler::new(1).unwrap(), &one, 0).unwrap()["x"], ParamValue::Float(3.0));
    }
}
