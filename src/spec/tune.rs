//! Tune section of the spec: the hyperparameter search space, the sampler and scheduler that explore it, the trial
//! budget and the objective.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::tagged::tagged_enum;
use crate::tune::{
    Asha, Direction, GridSampler, NoScheduler, Param, ParamValue, RandomSampler, Sampler, Scheduler, SearchSpace,
    Study, TpeConfig, TpeSampler, TrialRecord, TuneError,
};

/// Hyperparameter optimization of the models of each study factor level.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TuneSpec {
    /// How each trial's hyperparameters are chosen; TPE by default.
    #[serde(default)]
    pub sampler: SamplerSpec,
    /// Which trials are stopped early on their learning curves; ASHA by default.
    #[serde(default)]
    pub scheduler: SchedulerSpec,
    /// Trials per study factor level (each level is tuned on its own with this budget).
    pub trials: usize,
    /// Training epochs of a trial that is never stopped early.
    pub max_epochs: usize,
    /// Trials asked for together (the sampler keeps pending ones apart); those whose parameters differ only in
    /// `learning_rate` train as one batched ensemble. 1 = one trial after another.
    #[serde(default = "one")]
    pub batch: usize,
    /// What a trial minimizes.
    #[serde(default)]
    pub objective: Objective,
    /// Seconds of the control task (from its start) a `control_iae` trial runs; default a quarter of
    /// `control.duration`.
    #[serde(default)]
    pub control_duration: Option<f64>,
    /// The hyperparameters searched, by name.
    pub space: BTreeMap<String, ParamSpec>,
}

fn one() -> usize {
    1
}

/// The quantity a trial minimizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Loss on the validation split, in the trial's own loss metric.
    #[default]
    ValidationLoss,
    /// Total IAE of the model's open-loop rollout against the plant, over `validate.steps` steps of commands of
    /// their own (not the ones the trained models are validated on). Needs simulated data.
    OpenLoopIae,
    /// Total IAE of NEMPC with the model tracking the control reference on the plant for `control_duration`
    /// seconds (the `control:` settings otherwise).
    ControlIae,
}

/// The sampler, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SamplerSpec {
    /// Tree-structured Parzen estimator (Bergstra et al. 2011) with Optuna's defaults.
    Tpe(TpeSpec),
    /// Independent uniform draws.
    Random(RandomSpec),
    /// Every point of a grid once, in a seeded random order; the study fails when the grid is used up.
    Grid(GridSpec),
}

tagged_enum!(SamplerSpec, "kind", {
    "tpe" => Tpe(TpeSpec),
    "random" => Random(RandomSpec),
    "grid" => Grid(GridSpec),
});

impl Default for SamplerSpec {
    fn default() -> Self {
        SamplerSpec::Tpe(TpeSpec::default())
    }
}

/// TPE settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TpeSpec {
    /// Finished trials drawn at random before the model takes over.
    pub startup_trials: usize,
    /// Candidates drawn from the good-trials density per suggestion; the best density ratio wins.
    pub candidates: usize,
    /// Model all parameters jointly (the default, as in Optuna) instead of one at a time.
    pub multivariate: bool,
}

impl Default for TpeSpec {
    fn default() -> Self {
        Self { startup_trials: 10, candidates: 24, multivariate: true }
    }
}

/// No options: every parameter is drawn uniformly.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RandomSpec {}

/// Grid settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct GridSpec {
    /// Evenly spaced points (log-spaced for `loguniform`) per continuous parameter, bounds included; `choice` and
    /// `int` parameters contribute every value.
    pub points: usize,
}

impl Default for GridSpec {
    fn default() -> Self {
        Self { points: 5 }
    }
}

/// The early-stopping scheduler, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SchedulerSpec {
    /// Asynchronous successive halving (Li et al. 2020).
    Asha(AshaSpec),
    /// Every trial trains for `max_epochs`.
    None(NoSchedulerSpec),
}

tagged_enum!(SchedulerSpec, "kind", { "asha" => Asha(AshaSpec), "none" => None(NoSchedulerSpec) });

impl Default for SchedulerSpec {
    fn default() -> Self {
        SchedulerSpec::Asha(AshaSpec::default())
    }
}

/// ASHA settings; rungs sit at `grace_period · reduction_factor^k` epochs below `max_epochs` (none, so no early
/// stopping, when `grace_period` reaches `max_epochs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct AshaSpec {
    /// Epochs every trial trains before it can be stopped (the first rung).
    pub grace_period: usize,
    /// Ratio between rungs; about one trial in this many continues past each rung.
    pub reduction_factor: f64,
}

impl Default for AshaSpec {
    fn default() -> Self {
        Self { grace_period: 1, reduction_factor: 3.0 }
    }
}

/// No options.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoSchedulerSpec {}

/// One hyperparameter's domain, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ParamSpec {
    /// One of a list of values (numbers, strings or booleans), unordered.
    Choice(ChoiceSpec),
    /// An integer in `low..=high`.
    Int(IntSpec),
    /// A float in `[low, high]`.
    Uniform(UniformSpec),
    /// A float in `[low, high]`, evenly spread in log scale.
    Loguniform(LogUniformSpec),
    /// A constant, recorded with every trial but never searched.
    Fixed(FixedSpec),
}

tagged_enum!(ParamSpec, "kind", {
    "choice" => Choice(ChoiceSpec),
    "int" => Int(IntSpec),
    "uniform" => Uniform(UniformSpec),
    "loguniform" => Loguniform(LogUniformSpec),
    "fixed" => Fixed(FixedSpec),
});

/// A categorical parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ChoiceSpec {
    /// The values, each listed once.
    pub values: Vec<ParamValue>,
}

/// An integer parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct IntSpec {
    /// Smallest value (inclusive).
    pub low: i64,
    /// Largest value (inclusive).
    pub high: i64,
    /// Spread evenly in log scale (`low` must then be at least 1).
    #[serde(default)]
    pub log: bool,
}

/// A float parameter on a linear scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct UniformSpec {
    /// Lower bound.
    pub low: f64,
    /// Upper bound.
    pub high: f64,
}

/// A float parameter on a log scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LogUniformSpec {
    /// Lower bound, positive.
    pub low: f64,
    /// Upper bound.
    pub high: f64,
}

/// A constant parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FixedSpec {
    /// The value every trial gets.
    pub value: ParamValue,
}

impl ParamSpec {
    /// The tuning parameter this entry describes.
    pub fn param(&self) -> Param {
        match self {
            ParamSpec::Choice(c) => Param::Choice(c.values.clone()),
            ParamSpec::Int(i) => Param::Int { low: i.low, high: i.high, log: i.log },
            ParamSpec::Uniform(u) => Param::Uniform { low: u.low, high: u.high },
            ParamSpec::Loguniform(u) => Param::LogUniform { low: u.low, high: u.high },
            ParamSpec::Fixed(f) => Param::Fixed(f.value.clone()),
        }
    }
}

impl TuneSpec {
    /// The search space `space` describes, in the spec's (alphabetical) key order.
    pub fn search_space(&self) -> Result<SearchSpace, TuneError> {
        SearchSpace::new(self.space.iter().map(|(name, spec)| (name.clone(), spec.param())).collect())
    }

    /// The study this section describes (every objective it names is minimized), continued from `records` (none
    /// for a new study).
    pub fn study(&self, seed: u64, records: Vec<TrialRecord>) -> Result<Study, TuneError> {
        let sampler: Box<dyn Sampler> = match &self.sampler {
            SamplerSpec::Tpe(t) => Box::new(TpeSampler::new(TpeConfig {
                startup_trials: t.startup_trials,
                candidates: t.candidates,
                multivariate: t.multivariate,
            })?),
            SamplerSpec::Random(_) => Box::new(RandomSampler),
            SamplerSpec::Grid(g) => Box::new(GridSampler::new(g.points)?),
        };
        let scheduler: Box<dyn Scheduler> = match &self.scheduler {
            SchedulerSpec::Asha(a) => Box::new(Asha::new(a.grace_period, a.reduction_factor, self.max_epochs)?),
            SchedulerSpec::None(_) => Box::new(NoScheduler),
        };
        Study::resume_boxed(self.search_space()?, sampler, scheduler, Direction::Minimize, seed, records)
    }

    /// Cross-field and range problems as (field path under `tune.`, message) pairs, in document order; empty when
    /// the section can run.
    pub fn problems(&self) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut fail = |field: &str, message: String| out.push((format!("tune.{field}"), message));
        match &self.sampler {
            SamplerSpec::Tpe(t) if t.candidates == 0 => fail("sampler.candidates", "must be at least 1, got 0".into()),
            SamplerSpec::Grid(g) if g.points == 0 => fail("sampler.points", "must be at least 1, got 0".into()),
            _ => {}
        }
        if let SchedulerSpec::Asha(a) = &self.scheduler {
            if a.grace_period == 0 {
                fail("scheduler.grace_period", "must be at least 1 epoch, got 0".into());
            }
            if !(a.reduction_factor.is_finite() && a.reduction_factor > 1.0) {
                fail("scheduler.reduction_factor", format!("must be a number above 1, got {}", a.reduction_factor));
            }
        }
        if self.trials == 0 {
            fail("trials", "must be at least 1, got 0".into());
        }
        if self.max_epochs == 0 {
            fail("max_epochs", "must be at least 1, got 0".into());
        }
        if self.batch == 0 {
            fail("batch", "must be at least 1, got 0".into());
        }
        if let Some(d) = self.control_duration {
            if !(d.is_finite() && d > 0.0) {
                fail("control_duration", format!("must be a positive number of seconds, got {d}"));
            } else if self.objective != Objective::ControlIae {
                fail("control_duration", "applies only to `objective: control_iae`".into());
            }
        }
        if self.space.is_empty() {
            fail("space", "must name at least one parameter".into());
        }
        let mut valid = true;
        for (name, spec) in &self.space {
            if let Some((field, message)) = spec.param().problem() {
                fail(&format!("space.{name}.{field}"), message);
                valid = false;
            }
        }
        if let SamplerSpec::Grid(g) = &self.sampler {
            if let (true, Ok(space)) = (valid && g.points > 0, self.search_space()) {
                let size = crate::tune::GridSampler::grid_size(&space, g.points);
                if size < self.trials as u128 {
                    fail("trials", format!("{} trials exceed the grid's {size} points", self.trials));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BRIEF: &str = "
sampler: {kind: tpe, startup_trials: 10, candidates: 24, multivariate: false}
scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
trials: 300
max_epochs: 500
objective: validation_loss
space:
  hidden_layers: {kind: choice, values: [0, 1, 2, 3]}
  hidden_nodes: {kind: choice, values: [16, 32, 64, 128, 256, 512, 1024]}
  learning_rate: {kind: loguniform, low: 1.0e-5, high: 1.0e-3}
  activation: {kind: choice, values: [relu, tanh, sigmoid, leaky_relu]}
";

    #[test]
    fn the_documented_section_parses_and_has_no_problems() {
        let spec: TuneSpec = serde_yaml::from_str(BRIEF).unwrap();
        assert_eq!(spec.trials, 300);
        assert_eq!(spec.sampler, SamplerSpec::Tpe(TpeSpec { startup_trials: 10, candidates: 24, multivariate: false }));
        assert_eq!(spec.scheduler, SchedulerSpec::Asha(AshaSpec { grace_period: 1, reduction_factor: 3.0 }));
        assert_eq!(
            spec.space["hidden_nodes"],
            ParamSpec::Choice(ChoiceSpec {
                values: vec![
                    ParamValue::Int(16),
                    ParamValue::Int(32),
                    ParamValue::Int(64),
                    ParamValue::Int(128),
                    ParamValue::Int(256),
                    ParamValue::Int(512),
                    ParamValue::Int(1024)
                ]
            })
        );
        assert_eq!(spec.space["learning_rate"], ParamSpec::Loguniform(LogUniformSpec { low: 1e-5, high: 1e-3 }));
        assert_eq!(spec.problems(), vec![]);
        let again: TuneSpec = serde_yaml::from_str(&serde_yaml::to_string(&spec).unwrap()).unwrap();
        assert_eq!(again, spec, "serializing writes the same section back");
        let space = spec.search_space().unwrap();
        assert_eq!(
            space.params().map(|(n, _)| n).collect::<Vec<_>>(),
            ["activation", "hidden_layers", "hidden_nodes", "learning_rate"]
        );
    }

    #[test]
    fn omitted_sections_take_the_defaults() {
        let spec: TuneSpec =
            serde_yaml::from_str("trials: 5\nmax_epochs: 9\nspace: {x: {kind: uniform, low: 0, high: 1}}").unwrap();
        // Multivariate, as Optuna's TPESampler is by default for single-objective studies.
        assert_eq!(spec.sampler, SamplerSpec::Tpe(TpeSpec { startup_trials: 10, candidates: 24, multivariate: true }));
        assert_eq!(spec.scheduler, SchedulerSpec::Asha(AshaSpec { grace_period: 1, reduction_factor: 3.0 }));
        assert_eq!(spec.objective, Objective::ValidationLoss);
        assert_eq!(spec.space["x"], ParamSpec::Uniform(UniformSpec { low: 0.0, high: 1.0 }));
        let spec: TuneSpec =
            serde_yaml::from_str("trials: 5\nmax_epochs: 9\nsampler: {kind: grid}\nspace: {}").unwrap();
        assert_eq!(spec.sampler, SamplerSpec::Grid(GridSpec { points: 5 }));
    }

    /// The (path, message) of the first error, decoded as the spec loader does.
    fn first_error(text: &str) -> (String, String) {
        let value: serde_yaml::Value = serde_yaml::from_str(text).unwrap();
        let err = serde_path_to_error::deserialize::<_, TuneSpec>(value).unwrap_err();
        let outer = crate::spec::tagged::dotted(err.path());
        let (inner, message) = crate::spec::tagged::decode(&err.into_inner().to_string());
        (crate::spec::tagged::join_path(&outer, &inner), message)
    }

    #[test]
    fn errors_inside_a_parameter_keep_their_path() {
        let (path, message) =
            first_error("trials: 5\nmax_epochs: 9\nspace:\n  lr: {kind: loguniform, low: 1.0e-5, hihg: 1}");
        assert_eq!(path, "space.lr.hihg");
        assert!(message.contains("unknown field `hihg`"), "{message}");
        let (path, message) =
            first_error("trials: 5\nmax_epochs: 9\nspace:\n  lr: {kind: logarithmic, low: 1, high: 2}");
        assert_eq!(path, "space.lr.kind");
        assert!(message.contains("`loguniform`"), "{message}");
        let (path, message) = first_error("trials: 5\nmax_epochs: 9\nspace:\n  n: {kind: int, low: 1, high: 2.5}");
        assert_eq!(path, "space.n.high");
        assert!(message.contains("invalid type"), "{message}");
        let (path, _) = first_error("trials: 5\nmax_epochs: 9\nsampler: {kind: tpe, candidates: -1}\nspace: {}");
        assert_eq!(path, "sampler.candidates");
    }

    #[test]
    fn problems_name_the_offending_field() {
        let text = "
sampler: {kind: grid, points: 3}
scheduler: {kind: asha, grace_period: 0, reduction_factor: 1}
trials: 100
max_epochs: 500
space:
  learning_rate: {kind: loguniform, low: 0, high: 1.0e-3}
  layers: {kind: int, low: 4, high: 2}
  act: {kind: choice, values: []}
";
        let spec: TuneSpec = serde_yaml::from_str(text).unwrap();
        let fields: Vec<String> = spec.problems().into_iter().map(|(f, _)| f).collect();
        assert_eq!(
            fields,
            [
                "tune.scheduler.grace_period",
                "tune.scheduler.reduction_factor",
                "tune.space.act.values",
                "tune.space.layers.high",
                "tune.space.learning_rate.low"
            ]
        );

        // A valid grid of 2 × 3 points cannot feed 100 trials.
        let text = "sampler: {kind: grid, points: 3}\ntrials: 100\nmax_epochs: 5\nspace:\n  a: {kind: choice, values: [x, y]}\n  b: {kind: uniform, low: 0, high: 1}\n";
        let spec: TuneSpec = serde_yaml::from_str(text).unwrap();
        assert_eq!(
            spec.problems(),
            vec![("tune.trials".to_string(), "100 trials exceed the grid's 6 points".to_string())]
        );
    }

    #[test]
    fn the_schema_describes_every_kind() {
        let schema = serde_json::to_string(&schemars::schema_for!(TuneSpec)).unwrap();
        for needle in
            ["loguniform", "reduction_factor", "startup_trials", "open_loop_iae", "a number, a string or a boolean"]
        {
            assert!(schema.contains(needle), "schema lacks {needle}");
        }
    }

    #[test]
    fn the_section_builds_the_study_it_describes() {
        let text = "sampler: {kind: grid, points: 2}\nscheduler: {kind: none}\ntrials: 4\nmax_epochs: 5\nspace:\n  a: {kind: choice, values: [x, y]}\n  b: {kind: uniform, low: 0, high: 1}\n";
        let spec: TuneSpec = serde_yaml::from_str(text).unwrap();
        let mut study = spec.study(0, Vec::new()).unwrap();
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
    }
}
