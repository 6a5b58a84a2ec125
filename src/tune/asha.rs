//! Early stopping: the `Scheduler` trait, ASHA (asynchronous successive halving, Li et al. 2020, in the stopping
//! form Ray Tune runs) and `NoScheduler`, which lets every trial train to the end.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::error::TuneError;

/// Whether a reporting trial trains on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    Continue,
    Prune,
}

/// Decides on each reported point of a learning curve. `loss` is oriented so that lower is better.
pub trait Scheduler: Send {
    fn on_report(&mut self, trial: usize, step: usize, loss: f64) -> Decision;
}

impl<S: Scheduler + ?Sized> Scheduler for Box<S> {
    fn on_report(&mut self, trial: usize, step: usize, loss: f64) -> Decision {
        (**self).on_report(trial, step, loss)
    }
}

/// Never stops a trial.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoScheduler;

impl Scheduler for NoScheduler {
    fn on_report(&mut self, _: usize, _: usize, _: f64) -> Decision {
        Decision::Continue
    }
}

/// One rung: its epoch and the loss each trial had on reaching it.
#[derive(Debug, Clone)]
struct Rung {
    milestone: f64,
    recorded: BTreeMap<usize, f64>,
}

/// Asynchronous successive halving with rungs at `grace_period · reduction_factor^k` epochs below `max_epochs`.
///
/// A trial reaching a rung continues only if its loss is within the best `1 / reduction_factor` of the losses
/// recorded there so far, its own included: the cutoff is the `1 / reduction_factor` quantile (linear
/// interpolation) of those losses. Decisions never wait for a rung to fill, so the first trial at a rung always
/// continues. A report past several unrecorded rungs is judged at the highest of them only, and a loss that is not
/// finite (NaN, or the infinity a diverged trial reports) is pruned without being recorded: in the interpolated
/// cutoff an infinity would make it infinite or NaN, and let every later trial at that rung through.
#[derive(Debug, Clone)]
pub struct Asha {
    rungs: Vec<Rung>,
    quantile: f64,
}

impl Asha {
    pub fn new(grace_period: usize, reduction_factor: f64, max_epochs: usize) -> Result<Self, TuneError> {
        let bad = |message: String| Err(TuneError::InvalidConfig { what: "ASHA scheduler", message });
        if grace_period == 0 {
            return bad("the grace period must be at least 1 epoch".into());
        }
        if !(reduction_factor.is_finite() && reduction_factor > 1.0) {
            return bad(format!("the reduction factor must be above 1, got {reduction_factor}"));
        }
        let mut rungs = Vec::new();
        let mut milestone = grace_period as f64;
        // The small slack keeps a milestone that is a power of the factor from being lost to rounding.
        while milestone < max_epochs as f64 * (1.0 - 1e-12) {
            rungs.push(Rung { milestone, recorded: BTreeMap::new() });
            milestone *= reduction_factor;
        }
        Ok(Self { rungs, quantile: 1.0 / reduction_factor })
    }

    /// The rung epochs, lowest first.
    pub fn milestones(&self) -> Vec<f64> {
        self.rungs.iter().map(|r| r.milestone).collect()
    }
}

/// The `q` quantile of `values` with linear interpolation between order statistics (numpy's default).
fn quantile(values: &mut [f64], q: f64) -> f64 {
    values.sort_by(f64::total_cmp);
    let pos = q * (values.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(values.len() - 1);
    values[lo] + (pos - lo as f64) * (values[hi] - values[lo])
}

impl Scheduler for Asha {
    fn on_report(&mut self, trial: usize, step: usize, loss: f64) -> Decision {
        let step = step as f64;
        let Some(rung) = self.rungs.iter_mut().rev().find(|r| step >= r.milestone) else {
            return Decision::Continue;
        };
        // Once a trial is judged at the highest rung it has reached, its later reports below the next rung pass.
        if rung.recorded.contains_key(&trial) {
            return Decision::Continue;
        }
        if !loss.is_finite() {
            return Decision::Prune;
        }
        rung.recorded.insert(trial, loss);
        let mut values: Vec<f64> = rung.recorded.values().copied().collect();
        if loss > quantile(&mut values, self.quantile) {
            Decision::Prune
        } else {
            Decision::Continue
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::util::rng::Rng;

    #[test]
    fn rungs_sit_at_powers_of_the_factor_below_max_epochs() {
        assert_eq!(Asha::new(1, 3.0, 500).unwrap().milestones(), [1.0, 3.0, 9.0, 27.0, 81.0, 243.0]);
        assert_eq!(Asha::new(1, 3.0, 243).unwrap().milestones(), [1.0, 3.0, 9.0, 27.0, 81.0]);
        assert_eq!(Asha::new(2, 2.0, 20).unwrap().milestones(), [2.0, 4.0, 8.0, 16.0]);
        assert!(Asha::new(10, 3.0, 10).unwrap().milestones().is_empty());
        assert!(Asha::new(0, 3.0, 10).is_err());
        assert!(Asha::new(1, 1.0, 10).is_err());
    }

    #[test]
    fn a_diverged_trial_is_pruned_and_leaves_the_cutoff_as_it_was() {
        let mut asha = Asha::new(1, 3.0, 100).unwrap();
        assert_eq!(asha.on_report(0, 1, 0.5), Decision::Continue);
        assert_eq!(asha.on_report(1, 1, f64::INFINITY), Decision::Prune);
        assert_eq!(asha.on_report(2, 1, f64::INFINITY), Decision::Prune, "two infinities must not make a NaN cutoff");
        assert_eq!(asha.on_report(3, 1, f64::NEG_INFINITY), Decision::Prune);
        // With only 0.5 recorded, 0.9 joins as [0.5, 0.9]: its cutoff 0.5 + (0.9 − 0.5) / 3 prunes it, as if no
        // diverged trial had come.
        assert_eq!(asha.on_report(4, 1, 0.9), Decision::Prune);
        assert_eq!(asha.on_report(5, 1, 0.4), Decision::Continue);
        // A diverged first arrival at a rung is pruned too.
        assert_eq!(asha.on_report(0, 3, f64::INFINITY), Decision::Prune);
    }

    #[test]
    fn first_arrival_continues_and_a_far_worse_trial_is_pruned() {
        let mut asha = Asha::new(1, 3.0, 100).unwrap();
        assert_eq!(asha.on_report(0, 1, 10.0), Decision::Continue, "the first trial at a rung always continues");
        assert_eq!(asha.on_report(1, 1, 1.0), Decision::Continue);
        assert_eq!(asha.on_report(2, 1, 0.9), Decision::Continue);
        assert_eq!(asha.on_report(3, 1, 50.0), Decision::Prune);
        // Between rungs nothing is judged, and a trial is judged once per rung.
        assert_eq!(asha.on_report(1, 2, 1e9), Decision::Continue);
        assert_eq!(asha.on_report(0, 2, 1e9), Decision::Continue);
        assert_eq!(asha.on_report(4, 3, 7.0), Decision::Continue, "first at rung 3");
        assert_eq!(asha.on_report(5, 3, 9.0), Decision::Prune);
        assert_eq!(asha.on_report(6, 0, f64::NAN), Decision::Continue, "below the first rung");
        assert_eq!(asha.on_report(6, 1, f64::NAN), Decision::Prune);
    }

    #[test]
    fn the_cutoff_is_the_interpolated_quantile_including_the_newcomer() {
        // Recorded 1, 2, 3, 4 and a newcomer x: with factor 2 the cutoff is the median of the five values.
        for (x, expected) in [(2.9, Decision::Continue), (3.1, Decision::Prune)] {
            let mut asha = Asha::new(1, 2.0, 100).unwrap();
            for (t, v) in [1.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
                asha.on_report(t, 1, v);
            }
            // Sorted {1, 2, 2.9, 3, 4} has median 2.9 (continue); {1, 2, 3, 3.1, 4} has median 3 (prune 3.1).
            assert_eq!(asha.on_report(9, 1, x), expected, "x = {x}");
        }
        // Factor 4 on {0, 10, 20, 30} plus 7: the 0.25 quantile of {0, 7, 10, 20, 30} is 7, so 7 continues.
        let mut asha = Asha::new(1, 4.0, 100).unwrap();
        for (t, v) in [0.0, 10.0, 20.0, 30.0].into_iter().enumerate() {
            asha.on_report(t, 1, v);
        }
        assert_eq!(asha.on_report(4, 1, 7.0), Decision::Continue);
        assert_eq!(
            asha.on_report(5, 1, 7.5),
            Decision::Prune,
            "the 0.25 quantile of {{0, 7, 7.5, 10, 20, 30}} is 7.125"
        );
    }

    #[test]
    fn about_a_third_of_random_trials_survive_each_rung() {
        let mut asha = Asha::new(1, 3.0, 100).unwrap();
        let mut rng = Rng::new(17);
        let mut alive: Vec<usize> = (0..3000).collect();
        for step in [1, 3, 9] {
            let before = alive.len();
            alive.retain(|&t| asha.on_report(t, step, rng.uniform()) == Decision::Continue);
            let fraction = alive.len() as f64 / before as f64;
            assert!((0.28..0.39).contains(&fraction), "step {step}: {fraction}");
        }
        assert_eq!(NoScheduler.on_report(0, 1, f64::NAN), Decision::Continue);
    }
}
