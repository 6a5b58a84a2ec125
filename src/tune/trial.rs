//! The records of a study's trials: what a trial is asked with, how it ended, and the serializable record a study
//! is rebuilt from.

use std::collections::BTreeMap;
use std::fmt;

use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::error::TuneError;
use super::space::ParamValue;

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

/// A trial's state, derived from its record: the results crate's, since its database stores the word.
pub use moldy_results::store::TrialState;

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
