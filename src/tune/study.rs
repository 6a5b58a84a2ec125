//! `Study`: the ask/tell/report API over a search space, a sampler and a scheduler, with serializable trial records
//! from which an interrupted study is rebuilt to make the same suggestions.

use std::fmt;

use super::asha::{Decision, Scheduler};
use super::error::TuneError;
use super::sampler::{SampleContext, Sampler};
use super::space::SearchSpace;
use super::trial::{Direction, Intermediate, Trial, TrialRecord, TrialResult, TrialState};

/// An optimization study: hand out trials, take their learning curves and results, and steer the sampler.
///
/// Single-threaded by design; parallel workers share it behind a mutex. Trials asked and not yet told are shown to
/// the sampler as pending, so concurrent asks spread out instead of repeating one point.
pub struct Study {
    space: SearchSpace,
    sampler: Box<dyn Sampler>,
    scheduler: Box<dyn Scheduler>,
    direction: Direction,
    seed: u64,
    trials: Vec<TrialRecord>,
}

impl fmt::Debug for Study {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Study")
            .field("space", &self.space)
            .field("direction", &self.direction)
            .field("seed", &self.seed)
            .field("trials", &self.trials.len())
            .finish_non_exhaustive()
    }
}

impl Study {
    /// An empty study. Suggestions for trial `k` depend only on `seed`, `k` and the trials' records at ask time.
    pub fn new(
        space: SearchSpace,
        sampler: impl Sampler + 'static,
        scheduler: impl Scheduler + 'static,
        direction: Direction,
        seed: u64,
    ) -> Self {
        Self { space, sampler: Box::new(sampler), scheduler: Box::new(scheduler), direction, seed, trials: Vec::new() }
    }

    /// An empty study over boxed parts (a sampler and scheduler chosen at run time), continued from `records` as
    /// [`Study::resume`] does.
    pub fn resume_boxed(
        space: SearchSpace,
        sampler: Box<dyn Sampler>,
        scheduler: Box<dyn Scheduler>,
        direction: Direction,
        seed: u64,
        records: Vec<TrialRecord>,
    ) -> Result<Self, TuneError> {
        let mut study = Self { space, sampler, scheduler, direction, seed, trials: Vec::new() };
        study.restore(records)?;
        Ok(study)
    }

    /// A study continued from `records` (trials numbered `0..n`, in any order): numbering goes on from `n`, the
    /// scheduler's rungs are refilled from the learning curves, and the next suggestions equal those of an
    /// uninterrupted study with the same history. Records without a result stay running (pending): re-run them with
    /// their recorded parameters, or tell them `Failed`.
    pub fn resume(
        space: SearchSpace,
        sampler: impl Sampler + 'static,
        scheduler: impl Scheduler + 'static,
        direction: Direction,
        seed: u64,
        records: Vec<TrialRecord>,
    ) -> Result<Self, TuneError> {
        let mut study = Self::new(space, sampler, scheduler, direction, seed);
        study.restore(records)?;
        Ok(study)
    }

    fn restore(&mut self, mut records: Vec<TrialRecord>) -> Result<(), TuneError> {
        records.sort_by_key(|r| r.number);
        for (i, record) in records.iter().enumerate() {
            let fail = |message: String| TuneError::Resume { number: record.number, message };
            if record.number != i {
                return Err(fail(format!("trial numbers must run 0, 1, 2, … without gaps, but trial {i} is missing")));
            }
            if let Some(message) = self.space.mismatch(&record.params) {
                return Err(fail(format!("{message} (did the search space change?)")));
            }
            if record.intermediate.windows(2).any(|w| w[1].step <= w[0].step) {
                return Err(fail("its reported steps do not increase".to_string()));
            }
            // Each trial's rung entries depend only on its own curve, so replaying trial by trial refills every
            // rung with the same values as the original interleaved reports did.
            for point in &record.intermediate {
                self.scheduler.on_report(record.number, point.step, self.direction.loss(point.value));
            }
        }
        self.trials = records;
        Ok(())
    }

    /// The next trial's parameters; it counts as running until told. Fails only when a grid sampler is used up.
    pub fn ask(&mut self) -> Result<Trial, TuneError> {
        let number = self.trials.len();
        let ctx = SampleContext {
            space: &self.space,
            trials: &self.trials,
            direction: self.direction,
            number,
            seed: self.seed,
        };
        let params = self.sampler.sample(&ctx)?;
        self.trials.push(TrialRecord { number, params: params.clone(), intermediate: Vec::new(), result: None });
        Ok(Trial { number, params })
    }

    fn running(&mut self, number: usize, action: &'static str) -> Result<&mut TrialRecord, TuneError> {
        let record = self.trials.get_mut(number).ok_or(TuneError::UnknownTrial { number })?;
        if record.result.is_some() {
            return Err(TuneError::TrialFinished { action, number });
        }
        Ok(record)
    }

    /// Records `value` after `step` epochs of trial `number` and says whether to keep training it. A `Prune` is
    /// advice: the caller stops the trial and tells it [`TrialResult::Pruned`].
    pub fn report(&mut self, number: usize, step: usize, value: f64) -> Result<Decision, TuneError> {
        let record = self.running(number, "report to")?;
        if let Some(last) = record.intermediate.last() {
            if step <= last.step {
                return Err(TuneError::StepOrder { number, step, last: last.step });
            }
        }
        record.intermediate.push(Intermediate { step, value });
        Ok(self.scheduler.on_report(number, step, self.direction.loss(value)))
    }

    /// Finishes trial `number`. A `Complete` NaN is recorded as `Failed`: it carries no ranking information.
    pub fn tell(&mut self, number: usize, result: TrialResult) -> Result<(), TuneError> {
        let record = self.running(number, "tell")?;
        record.result = Some(match result {
            TrialResult::Complete(v) if v.is_nan() => TrialResult::Failed("the objective was NaN".to_string()),
            other => other,
        });
        Ok(())
    }

    /// The complete trial with the best objective (the earliest among ties).
    pub fn best_trial(&self) -> Option<&TrialRecord> {
        let loss = |t: &TrialRecord| self.direction.loss(t.value().unwrap_or(f64::NAN));
        let complete = self.trials.iter().filter(|t| t.state() == TrialState::Complete);
        // `min_by` keeps the first of equal elements, so ties go to the earliest trial.
        complete.min_by(|a, b| loss(a).total_cmp(&loss(b)))
    }

    /// Every trial asked so far, by number.
    pub fn trials(&self) -> &[TrialRecord] {
        &self.trials
    }

    pub fn space(&self) -> &SearchSpace {
        &self.space
    }

    pub fn direction(&self) -> Direction {
        self.direction
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::{Asha, NoScheduler, ParamValue, RandomSampler, TpeConfig, TpeSampler};

    fn space() -> SearchSpace {
        SearchSpace::builder()
            .choice("activation", ["relu", "tanh"])
            .int("hidden_nodes", 8, 64)
            .loguniform("learning_rate", 1e-5, 1e-2)
            .fixed("epochs", 20)
            .build()
            .unwrap()
    }

    fn objective(t: &Trial) -> f64 {
        let lr = t.f64("learning_rate").unwrap();
        let nodes = t.usize("hidden_nodes").unwrap() as f64;
        let act = if t.str("activation").unwrap() == "relu" { 0.0 } else { 0.3 };
        (lr.log10() + 3.0).powi(2) + ((nodes - 40.0) / 20.0).powi(2) + act
    }

    #[test]
    fn ask_tell_numbers_trials_and_tracks_the_best_for_either_direction() {
        let mut study = Study::new(space(), RandomSampler, NoScheduler, Direction::Minimize, 1);
        let mut values = Vec::new();
        for i in 0..12 {
            let t = study.ask().unwrap();
            assert_eq!(t.number, i);
            assert_eq!(t.usize("epochs").unwrap(), 20);
            values.push(objective(&t));
            study.tell(t.number, TrialResult::Complete(values[i])).unwrap();
        }
        let min = values.iter().cloned().fold(f64::INFINITY, f64::min);
        assert_eq!(study.best_trial().unwrap().value(), Some(min));

        let mut study = Study::new(space(), RandomSampler, NoScheduler, Direction::Maximize, 1);
        for v in [1.0, 5.0, 3.0] {
            let t = study.ask().unwrap();
            study.tell(t.number, TrialResult::Complete(v)).unwrap();
        }
        let t = study.ask().unwrap();
        study.tell(t.number, TrialResult::Pruned(9.0)).unwrap();
        assert_eq!(study.best_trial().unwrap().number, 1, "pruned trials never count as best");
    }

    #[test]
    fn misuse_is_refused_with_the_trial_named() {
        let mut study = Study::new(space(), RandomSampler, NoScheduler, Direction::Minimize, 1);
        let t = study.ask().unwrap();
        assert_eq!(study.tell(7, TrialResult::Complete(1.0)), Err(TuneError::UnknownTrial { number: 7 }));
        study.report(t.number, 3, 1.0).unwrap();
        assert_eq!(study.report(t.number, 3, 0.5), Err(TuneError::StepOrder { number: 0, step: 3, last: 3 }));
        study.tell(t.number, TrialResult::Complete(1.0)).unwrap();
        let err = study.tell(t.number, TrialResult::Complete(2.0)).unwrap_err();
        assert_eq!(err.to_string(), "tell trial 0: it is already finished");
        assert!(study.report(t.number, 4, 1.0).is_err());
        assert_eq!(study.trials()[0].value(), Some(1.0));

        let err = t.usize("activation").unwrap_err().to_string();
        assert!(
            err.starts_with("read parameter `activation` of trial 0 as a non-negative integer: its value is"),
            "{err}"
        );
        assert!(t.str("nope").unwrap_err().to_string().contains("`nope` of trial 0"));

        let t = study.ask().unwrap();
        study.tell(t.number, TrialResult::Complete(f64::NAN)).unwrap();
        assert_eq!(study.trials()[1].state(), TrialState::Failed);
    }

    #[test]
    fn reports_reach_the_scheduler_in_the_studys_direction() {
        // Maximizing accuracy: a trial far below the first at rung 1 is pruned, a better one continues.
        let asha = Asha::new(1, 3.0, 100).unwrap();
        let mut study = Study::new(space(), RandomSampler, asha, Direction::Maximize, 3);
        let (a, b, c) = (study.ask().unwrap(), study.ask().unwrap(), study.ask().unwrap());
        assert_eq!(study.report(a.number, 1, 0.8).unwrap(), Decision::Continue);
        assert_eq!(study.report(b.number, 1, 0.1).unwrap(), Decision::Prune);
        assert_eq!(study.report(c.number, 1, 0.9).unwrap(), Decision::Continue);
    }

    /// Drives a study for `n` asks; trial k's fate is a function of k alone so two runs can be compared.
    fn drive(study: &mut Study, range: std::ops::Range<usize>, keep_running: &[usize]) -> Vec<Trial> {
        let mut asked = Vec::new();
        for _ in range {
            let t = study.ask().unwrap();
            asked.push(t.clone());
            if keep_running.contains(&t.number) {
                continue;
            }
            let v = objective(&t);
            let mut pruned = false;
            for step in [1, 3, 9] {
                let curve = v * (1.0 + 3.0 / step as f64);
                if study.report(t.number, step, curve).unwrap() == Decision::Prune {
                    study.tell(t.number, TrialResult::Pruned(curve)).unwrap();
                    pruned = true;
                    break;
                }
            }
            if pruned {
                continue;
            }
            if t.number % 7 == 3 {
                study.tell(t.number, TrialResult::Failed("diverged".into())).unwrap();
            } else {
                study.tell(t.number, TrialResult::Complete(v)).unwrap();
            }
        }
        asked
    }

    #[test]
    fn a_resumed_study_continues_exactly_like_an_uninterrupted_one() {
        for multivariate in [false, true] {
            let tpe = || TpeSampler::new(TpeConfig { multivariate, ..TpeConfig::default() }).unwrap();
            let asha = || Asha::new(1, 3.0, 27).unwrap();
            let mut whole = Study::new(space(), tpe(), asha(), Direction::Minimize, 42);
            drive(&mut whole, 0..25, &[22, 24]);
            let json = serde_json::to_string(whole.trials()).unwrap();
            let later = drive(&mut whole, 25..40, &[]);

            let records: Vec<TrialRecord> = serde_json::from_str(&json).unwrap();
            let mut resumed = Study::resume(space(), tpe(), asha(), Direction::Minimize, 42, records).unwrap();
            assert_eq!(resumed.trials().len(), 25);
            assert_eq!(resumed.trials()[22].state(), TrialState::Running);
            let again = drive(&mut resumed, 25..40, &[]);
            assert_eq!(again, later, "multivariate = {multivariate}");
            assert!(resumed.trials().iter().any(|t| t.state() == TrialState::Pruned), "ASHA was exercised");
            let count = |state| resumed.trials().iter().filter(|t| t.state() == state).count();
            assert!(count(TrialState::Complete) >= 3 && count(TrialState::Pruned) >= 10, "TPE had history to use");
        }
    }

    #[test]
    fn resume_rejects_records_that_do_not_fit() {
        let mut study = Study::new(space(), RandomSampler, NoScheduler, Direction::Minimize, 9);
        drive(&mut study, 0..4, &[]);
        let mut records = study.trials().to_vec();
        records.remove(1);
        let err = Study::resume(space(), RandomSampler, NoScheduler, Direction::Minimize, 9, records).unwrap_err();
        assert!(matches!(err, TuneError::Resume { number: 2, .. }), "{err}");

        let mut records = study.trials().to_vec();
        records[2].params.insert("hidden_nodes".into(), ParamValue::Int(1000));
        let err = Study::resume(space(), RandomSampler, NoScheduler, Direction::Minimize, 9, records).unwrap_err();
        assert!(err.to_string().contains("`hidden_nodes` = 1000 is not an integer in 8..=64"), "{err}");
    }

    #[test]
    fn records_keep_nan_and_infinite_values_through_json() {
        let record = TrialRecord {
            number: 0,
            params: [("x".to_string(), ParamValue::Float(0.5))].into(),
            intermediate: vec![
                Intermediate { step: 1, value: f64::INFINITY },
                Intermediate { step: 2, value: f64::NAN },
            ],
            result: Some(TrialResult::Pruned(f64::NEG_INFINITY)),
        };
        let json = serde_json::to_string(&record).unwrap();
        let back: TrialRecord = serde_json::from_str(&json).unwrap();
        assert_eq!(back.intermediate[0].value, f64::INFINITY);
        assert!(back.intermediate[1].value.is_nan());
        assert_eq!(back.result, Some(TrialResult::Pruned(f64::NEG_INFINITY)));
        let running: TrialRecord = serde_json::from_str(r#"{"number": 3, "params": {"x": 1}}"#).unwrap();
        assert_eq!(running.state(), TrialState::Running);
    }
}
