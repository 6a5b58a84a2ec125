//! The `Sampler` trait every search strategy implements, what a sampler sees when asked, and random search.

use std::collections::BTreeMap;

use super::error::TuneError;
use super::space::{ParamValue, SearchSpace};
use super::trial::{Direction, TrialRecord};
use crate::util::rng::Rng;

/// What a sampler sees when asked for trial `number`.
#[derive(Debug, Clone, Copy)]
pub struct SampleContext<'a> {
    pub space: &'a SearchSpace,
    /// Every earlier trial, by number; those without a result are still running.
    pub trials: &'a [TrialRecord],
    pub direction: Direction,
    pub number: usize,
    /// The study's seed.
    pub seed: u64,
}

impl SampleContext<'_> {
    /// The random stream of this trial: a function of (seed, number) only, so a resumed study draws the same.
    pub fn rng(&self) -> Rng {
        Rng::new(self.seed).fork(self.number as u64)
    }
}

/// A search strategy: proposes a value for every parameter of the space, fixed ones included.
///
/// Implementations must be deterministic given the context, so that resumed studies repeat their suggestions.
pub trait Sampler: Send {
    fn sample(&mut self, ctx: &SampleContext<'_>) -> Result<BTreeMap<String, ParamValue>, TuneError>;
}

impl<S: Sampler + ?Sized> Sampler for Box<S> {
    fn sample(&mut self, ctx: &SampleContext<'_>) -> Result<BTreeMap<String, ParamValue>, TuneError> {
        (**self).sample(ctx)
    }
}

/// Independent uniform draws, blind to history.
#[derive(Debug, Clone, Copy, Default)]
pub struct RandomSampler;

impl Sampler for RandomSampler {
    fn sample(&mut self, ctx: &SampleContext<'_>) -> Result<BTreeMap<String, ParamValue>, TuneError> {
        Ok(ctx.space.sample(&mut ctx.rng()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_draws_depend_on_seed_and_number_only() {
        let space = SearchSpace::builder().uniform("x", 0.0, 1.0).int("n", 0, 1_000_000).build().unwrap();
        let done = TrialRecord { number: 0, params: BTreeMap::new(), intermediate: vec![], result: None };
        let ctx = |number, seed, trials| SampleContext {
            space: &space,
            trials,
            direction: Direction::Minimize,
            number,
            seed,
        };
        let a = RandomSampler.sample(&ctx(5, 1, &[])).unwrap();
        let b = RandomSampler.sample(&ctx(5, 1, std::slice::from_ref(&done))).unwrap();
        assert_eq!(a, b, "history does not matter");
        assert_ne!(a, RandomSampler.sample(&ctx(6, 1, &[])).unwrap());
        assert_ne!(a, RandomSampler.sample(&ctx(5, 2, &[])).unwrap());
        assert!((0.0..1.0).contains(&a["x"].as_f64().unwrap()));
    }
}
