//! `Study`: the ask/tell/report API over a search space, a sampler and a scheduler, with serializable trial records
//! from which an interrupted study is rebuilt to make the same suggestions.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::asha::{Asha, Decision, NoScheduler, Scheduler};
use super::grid::GridSampler;
use super::sampler::{RandomSampler, SampleContext, Sampler};
use super::space::{ParamValue, SearchSpace};
use super::tpe::{TpeConfig, TpeSampler};
use crate::spec::{SamplerSpec, SchedulerSpec, TuneSpec};

/// What went wrong in the tune stage; each message reads after "failed to".
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TuneError {
    #[error("define parameter `{name}`: `{field}` {message}")]
    InvalidParam { name: String, field: &'static str, message: String },
    #[error("define parameter `{name}`: the name is used twice")]
    DuplicateParam { name: String },
    #[error("configure the {what}: {message}")]
    InvalidConfig { what: &'static str, message: String },
    #[error("find trial {number}: it was never asked")]
    UnknownTrial { number: usize },
    #[error("{action} trial {number}: it is already finished")]
    TrialFinished { action: &'static str, number: usize },
    #[error("report step {step} of trial {number}: step {last} was already reported and steps must increase")]
    StepOrder { number: usize, step: usize, last: usize },
    #[error("read parameter `{name}` of trial {number}: the trial has no such parameter")]
    MissingParam { number: usize, name: String },
    #[error("read parameter `{name}` of trial {number} as {expected}: its value is `{found}`")]
    WrongType { number: usize, name: String, expected: &'static str, found: String },
    #[error("suggest trial {number}: all {size} grid points are used (a grid visits each point once)")]
    GridExhausted { number: usize, size: usize },
    #[error("build the grid: its {size} points are more than the {limit} it enumerates (use tpe or random)")]
    GridTooLarge { size: u128, limit: usize },
    #[error("resume the study from trial {number}: {message}")]
    Resume { number: usize, message: String },
}

/// Whether the objective is minimized or maximized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Direction {
    #[default]
    Minimize,
    Maximize,
}

impl Direction {
    /// `value` turned into a loss (lower is better); NaN counts as the worst loss.
    pub(crate) fn loss(self, value: f64) -> f64 {
        let loss = match self {
            Direction::Minimize => value,
            Direction::Maximize => -value,
        };
        if loss.is_nan() {
            f64::INFINITY
        } else {
            loss
        }
    }
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialResult {
    /// Trained to the end; the objective value.
    Complete(#[serde(with = "real")] f64),
    /// Stopped early by the scheduler; the objective at the last reported step.
    Pruned(#[serde(with = "real")] f64),
    /// Crashed or diverged; why.
    Failed(String),
}

/// A trial's state, derived from its record.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrialState {
    /// Asked and not yet told.
    Running,
    Complete,
    Pruned,
    Failed,
}

/// One reported point of a trial's learning curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intermediate {
    /// Epochs trained.
    pub step: usize,
    #[serde(with = "real")]
    pub value: f64,
}

/// Everything a study knows about one trial; what the results database stores and [`Study::resume`] reads back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    pub number: usize,
    pub params: BTreeMap<String, ParamValue>,
    /// Reported learning-curve points, in report order (steps increasing).
    #[serde(default)]
    pub intermediate: Vec<Intermediate>,
    /// `None` while the trial runs.
    #[serde(default)]
    pub result: Option<TrialResult>,
}

impl TrialRecord {
    pub fn state(&self) -> TrialState {
        match self.result {
            None => TrialState::Running,
            Some(TrialResult::Complete(_)) => TrialState::Complete,
            Some(TrialResult::Pruned(_)) => TrialState::Pruned,
            Some(TrialResult::Failed(_)) => TrialState::Failed,
        }
    }

    /// The objective of a complete trial, or the last value of a pruned one.
    pub fn value(&self) -> Option<f64> {
        match self.result {
            Some(TrialResult::Complete(v) | TrialResult::Pruned(v)) => Some(v),
            _ => None,
        }
    }

    /// The trial's parameters with typed getters.
    pub fn trial(&self) -> Trial {
        Trial { number: self.number, params: self.params.clone() }
    }
}

/// A suggested configuration: what a worker trains.
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub number: usize,
    pub params: BTreeMap<String, ParamValue>,
}

impl Trial {
    fn param(&self, name: &str) -> Result<&ParamValue, TuneError> {
        self.params.get(name).ok_or_else(|| TuneError::MissingParam { number: self.number, name: name.to_string() })
    }

    fn wrong(&self, name: &str, expected: &'static str, found: &ParamValue) -> TuneError {
        TuneError::WrongType { number: self.number, name: name.to_string(), expected, found: found.to_string() }
    }

    /// A numeric parameter as a float (integers convert).
    pub fn f64(&self, name: &str) -> Result<f64, TuneError> {
        let v = self.param(name)?;
        v.as_f64().ok_or_else(|| self.wrong(name, "a number", v))
    }

    pub fn i64(&self, name: &str) -> Result<i64, TuneError> {
        let v = self.param(name)?;
        v.as_i64().ok_or_else(|| self.wrong(name, "an integer", v))
    }

    /// A non-negative integer parameter (layer counts, widths, batch sizes).
    pub fn usize(&self, name: &str) -> Result<usize, TuneError> {
        let v = self.param(name)?;
        v.as_i64().and_then(|n| usize::try_from(n).ok()).ok_or_else(|| self.wrong(name, "a non-negative integer", v))
    }

    pub fn str(&self, name: &str) -> Result<&str, TuneError> {
        let v = self.param(name)?;
        v.as_str().ok_or_else(|| self.wrong(name, "a string", v))
    }

    pub fn bool(&self, name: &str) -> Result<bool, TuneError> {
        let v = self.param(name)?;
        v.as_bool().ok_or_else(|| self.wrong(name, "a boolean", v))
    }
}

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

    /// The study a spec's `tune:` section describes (every objective there is minimized).
    pub fn from_spec(spec: &TuneSpec, seed: u64) -> Result<Self, TuneError> {
        let (space, sampler, scheduler) = Self::parts_from_spec(spec)?;
        Ok(Self { space, sampler, scheduler, direction: Direction::Minimize, seed, trials: Vec::new() })
    }

    /// [`Study::from_spec`], continued from stored records (see [`Study::resume`]).
    pub fn resume_from_spec(spec: &TuneSpec, seed: u64, records: Vec<TrialRecord>) -> Result<Self, TuneError> {
        let (space, sampler, scheduler) = Self::parts_from_spec(spec)?;
        let mut study = Self { space, sampler, scheduler, direction: Direction::Minimize, seed, trials: Vec::new() };
        study.restore(records)?;
        Ok(study)
    }

    #[allow(clippy::type_complexity)]
    fn parts_from_spec(spec: &TuneSpec) -> Result<(SearchSpace, Box<dyn Sampler>, Box<dyn Scheduler>), TuneError> {
        let space = SearchSpace::from_spec(&spec.space)?;
        let sampler: Box<dyn Sampler> = match &spec.sampler {
            SamplerSpec::Tpe(t) => Box::new(TpeSampler::new(TpeConfig {
                startup_trials: t.startup_trials,
                candidates: t.candidates,
                multivariate: t.multivariate,
            })?),
            SamplerSpec::Random(_) => Box::new(RandomSampler),
            SamplerSpec::Grid(g) => Box::new(GridSampler::new(g.points)?),
        };
        let scheduler: Box<dyn Scheduler> = match &spec.scheduler {
            SchedulerSpec::Asha(a) => Box::new(Asha::new(a.grace_period, a.reduction_factor, spec.max_epochs)?),
            SchedulerSpec::None(_) => Box::new(NoScheduler),
        };
        Ok((space, sampler, scheduler))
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

/// Serde for `f64` that keeps NaN and infinities (JSON has no literal for them): finite values as numbers, the
/// rest as the strings `"NaN"`, `"inf"` and `"-inf"`. Diverged trainings report exactly such values.
mod real {
    use super::*;

    pub fn serialize<S: Serializer>(x: &f64, serializer: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            serializer.serialize_f64(*x)
        } else if x.is_nan() {
            serializer.serialize_str("NaN")
        } else if *x > 0.0 {
            serializer.serialize_str("inf")
        } else {
            serializer.serialize_str("-inf")
        }
    }

    struct RealVisitor;

    impl Visitor<'_> for RealVisitor {
        type Value = f64;

        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            f.write_str("a number, \"NaN\", \"inf\" or \"-inf\"")
        }

        fn visit_f64<E: de::Error>(self, x: f64) -> Result<f64, E> {
            Ok(x)
        }

        fn visit_i64<E: de::Error>(self, n: i64) -> Result<f64, E> {
            Ok(n as f64)
        }

        fn visit_u64<E: de::Error>(self, n: u64) -> Result<f64, E> {
            Ok(n as f64)
        }

        fn visit_str<E: de::Error>(self, s: &str) -> Result<f64, E> {
            match s {
                "NaN" => Ok(f64::NAN),
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                _ => Err(E::invalid_value(de::Unexpected::Str(s), &self)),
            }
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
        deserializer.deserialize_any(RealVisitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::{Asha, GridSampler, NoScheduler, RandomSampler, TpeConfig, TpeSampler};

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

    #[test]
    fn from_spec_builds_the_described_study() {
        let text = "sampler: {kind: grid, points: 2}\nscheduler: {kind: none}\ntrials: 4\nmax_epochs: 5\nspace:\n  a: {kind: choice, values: [x, y]}\n  b: {kind: uniform, low: 0, high: 1}\n";
        let spec: TuneSpec = serde_yaml::from_str(text).unwrap();
        let mut study = Study::from_spec(&spec, 0).unwrap();
        let mut seen: Vec<(String, f64)> = (0..4)
            .map(|_| {
                let t = study.ask().unwrap();
                (t.str("a").unwrap().to_string(), t.f64("b").unwrap())
            })
            .collect();
        seen.sort_by(|x, y| x.partial_cmp(y).unwrap());
        let expected: Vec<(String, f64)> =
            vec![("x".into(), 0.0), ("x".into(), 1.0), ("y".into(), 0.0), ("y".into(), 1.0)];
        assert_eq!(seen, expected);
        assert!(matches!(study.ask(), Err(TuneError::GridExhausted { number: 4, size: 4 })));
        let _ = GridSampler::new(2).unwrap();
    }
}
