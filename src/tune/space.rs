//! The search space of a study: named hyperparameters of five kinds, the values a trial takes, and the uniform
//! draws that random search and the samplers' startup trials use.

use std::collections::BTreeMap;
use std::fmt;

use schemars::gen::SchemaGenerator;
use schemars::schema::{InstanceType, Metadata, Schema, SchemaObject, SingleOrVec};
use schemars::JsonSchema;
use serde::de::{self, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::error::TuneError;
use crate::util::rng::Rng;

/// One hyperparameter value: what a `choice` lists, what a `fixed` parameter holds, what a trial gets.
///
/// Serialized as the bare scalar (`3`, `0.5`, `relu`, `true`) so YAML specs and stored records read naturally;
/// integers and floats stay distinct (`1` is `Int`, `1.0` is `Float`) through YAML and JSON alike.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

impl ParamValue {
    /// The value as a float: floats as they are, integers converted.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            ParamValue::Float(x) => Some(x),
            ParamValue::Int(n) => Some(n as f64),
            _ => None,
        }
    }

    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            ParamValue::Int(n) => Some(n),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            ParamValue::Str(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_bool(&self) -> Option<bool> {
        match *self {
            ParamValue::Bool(b) => Some(b),
            _ => None,
        }
    }
}

impl fmt::Display for ParamValue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ParamValue::Bool(b) => write!(f, "{b}"),
            ParamValue::Int(n) => write!(f, "{n}"),
            ParamValue::Float(x) => write!(f, "{x:?}"),
            ParamValue::Str(s) => f.write_str(s),
        }
    }
}

impl From<bool> for ParamValue {
    fn from(b: bool) -> Self {
        ParamValue::Bool(b)
    }
}

impl From<i64> for ParamValue {
    fn from(n: i64) -> Self {
        ParamValue::Int(n)
    }
}

impl From<i32> for ParamValue {
    fn from(n: i32) -> Self {
        ParamValue::Int(n.into())
    }
}

impl From<f64> for ParamValue {
    fn from(x: f64) -> Self {
        ParamValue::Float(x)
    }
}

impl From<&str> for ParamValue {
    fn from(s: &str) -> Self {
        ParamValue::Str(s.to_string())
    }
}

impl From<String> for ParamValue {
    fn from(s: String) -> Self {
        ParamValue::Str(s)
    }
}

impl Serialize for ParamValue {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            ParamValue::Bool(b) => serializer.serialize_bool(*b),
            ParamValue::Int(n) => serializer.serialize_i64(*n),
            ParamValue::Float(x) => serializer.serialize_f64(*x),
            ParamValue::Str(s) => serializer.serialize_str(s),
        }
    }
}

struct ParamValueVisitor;

impl Visitor<'_> for ParamValueVisitor {
    type Value = ParamValue;

    fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("a number, a string or a boolean")
    }

    fn visit_bool<E: de::Error>(self, b: bool) -> Result<ParamValue, E> {
        Ok(ParamValue::Bool(b))
    }

    fn visit_i64<E: de::Error>(self, n: i64) -> Result<ParamValue, E> {
        Ok(ParamValue::Int(n))
    }

    fn visit_u64<E: de::Error>(self, n: u64) -> Result<ParamValue, E> {
        i64::try_from(n).map(ParamValue::Int).map_err(|_| E::custom(format!("integer {n} is too large")))
    }

    fn visit_f64<E: de::Error>(self, x: f64) -> Result<ParamValue, E> {
        Ok(ParamValue::Float(x))
    }

    fn visit_str<E: de::Error>(self, s: &str) -> Result<ParamValue, E> {
        Ok(ParamValue::Str(s.to_string()))
    }

    fn visit_string<E: de::Error>(self, s: String) -> Result<ParamValue, E> {
        Ok(ParamValue::Str(s))
    }
}

impl<'de> Deserialize<'de> for ParamValue {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_any(ParamValueVisitor)
    }
}

impl JsonSchema for ParamValue {
    fn schema_name() -> String {
        "ParamValue".to_string()
    }

    fn json_schema(_: &mut SchemaGenerator) -> Schema {
        Schema::Object(SchemaObject {
            metadata: Some(Box::new(Metadata {
                description: Some("A hyperparameter value: a number, a string or a boolean.".to_string()),
                ..Default::default()
            })),
            instance_type: Some(SingleOrVec::Vec(vec![
                InstanceType::Number,
                InstanceType::String,
                InstanceType::Boolean,
            ])),
            ..Default::default()
        })
    }
}

/// The domain of one hyperparameter.
#[derive(Debug, Clone, PartialEq)]
pub enum Param {
    /// One of the listed values, unordered (categorical).
    Choice(Vec<ParamValue>),
    /// An integer in `low..=high`; with `log`, spread evenly in log scale (`low` ≥ 1).
    Int { low: i64, high: i64, log: bool },
    /// A float in `[low, high]`.
    Uniform { low: f64, high: f64 },
    /// A float in `[low, high]`, spread evenly in log scale (`low` > 0).
    LogUniform { low: f64, high: f64 },
    /// Always this value; never searched.
    Fixed(ParamValue),
}

/// A rule a parameter breaks: the offending field (`low`, `high`, `values`, `value`) and what is wrong with it.
pub(crate) type ParamProblem = (&'static str, String);

impl Param {
    /// The first rule this domain breaks, if any.
    pub(crate) fn problem(&self) -> Option<ParamProblem> {
        match self {
            Param::Choice(values) => {
                if values.is_empty() {
                    return Some(("values", "must list at least one value".to_string()));
                }
                for (i, v) in values.iter().enumerate() {
                    if let ParamValue::Float(x) = v {
                        if !x.is_finite() {
                            return Some(("values", format!("must be finite numbers, got {x}")));
                        }
                    }
                    if values[..i].contains(v) {
                        return Some(("values", format!("list `{v}` twice")));
                    }
                }
                None
            }
            Param::Int { low, high, log } => {
                if low >= high {
                    Some((
                        "high",
                        format!("must be greater than `low`, got {high} ≤ {low} (use `fixed` for one value)"),
                    ))
                } else if *log && *low < 1 {
                    Some(("low", format!("must be at least 1 on a log scale, got {low}")))
                } else {
                    None
                }
            }
            Param::Uniform { low, high } => float_bounds_problem(*low, *high, false),
            Param::LogUniform { low, high } => float_bounds_problem(*low, *high, true),
            Param::Fixed(ParamValue::Float(x)) if !x.is_finite() => {
                Some(("value", format!("must be a finite number, got {x}")))
            }
            Param::Fixed(_) => None,
        }
    }

    /// One uniform draw: uniform in the (log-)interval for numbers, every listed value equally likely for choices.
    pub fn sample(&self, rng: &mut Rng) -> ParamValue {
        match self {
            Param::Choice(values) => values[rng.below(values.len() as u64) as usize].clone(),
            Param::Int { low, high, log: false } => ParamValue::Int(low + rng.below((high - low + 1) as u64) as i64),
            Param::Int { low, high, log: true } => {
                // Each integer owns the log-width of its rounding cell, as in the TPE's discrete kernels.
                let x = rng.range((*low as f64 - 0.5).ln(), (*high as f64 + 0.5).ln()).exp();
                ParamValue::Int((x.round() as i64).clamp(*low, *high))
            }
            Param::Uniform { low, high } => ParamValue::Float(rng.range(*low, *high)),
            Param::LogUniform { low, high } => {
                ParamValue::Float(rng.range(low.ln(), high.ln()).exp().clamp(*low, *high))
            }
            Param::Fixed(v) => v.clone(),
        }
    }

    /// Whether `value` lies in this domain (checked when records are resumed into a study).
    pub fn contains(&self, value: &ParamValue) -> bool {
        match (self, value) {
            (Param::Choice(values), v) => values.contains(v),
            (Param::Int { low, high, .. }, ParamValue::Int(n)) => (*low..=*high).contains(n),
            (Param::Uniform { low, high } | Param::LogUniform { low, high }, ParamValue::Float(x)) => {
                (*low..=*high).contains(x)
            }
            (Param::Fixed(v), w) => v == w,
            _ => false,
        }
    }

    fn describe(&self) -> String {
        match self {
            Param::Choice(values) => {
                format!("one of [{}]", values.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(", "))
            }
            Param::Int { low, high, .. } => format!("an integer in {low}..={high}"),
            Param::Uniform { low, high } | Param::LogUniform { low, high } => format!("a float in [{low}, {high}]"),
            Param::Fixed(v) => format!("the fixed value {v}"),
        }
    }
}

fn float_bounds_problem(low: f64, high: f64, log: bool) -> Option<ParamProblem> {
    if !low.is_finite() {
        Some(("low", format!("must be a finite number, got {low}")))
    } else if !high.is_finite() {
        Some(("high", format!("must be a finite number, got {high}")))
    } else if log && low <= 0.0 {
        Some(("low", format!("must be positive on a log scale, got {low}")))
    } else if low >= high {
        Some(("high", format!("must be greater than `low`, got {high} ≤ {low} (use `fixed` for one value)")))
    } else {
        None
    }
}

/// An ordered list of named parameters; the order fixes how random draws are consumed, so it is part of what makes
/// a seed reproducible.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SearchSpace {
    params: Vec<(String, Param)>,
}

impl SearchSpace {
    /// Starts an empty space to add parameters to.
    pub fn builder() -> SearchSpaceBuilder {
        SearchSpaceBuilder::default()
    }

    /// A space of these parameters, validated.
    pub fn new(params: Vec<(String, Param)>) -> Result<Self, TuneError> {
        for (i, (name, param)) in params.iter().enumerate() {
            if params[..i].iter().any(|(other, _)| other == name) {
                return Err(TuneError::DuplicateParam { name: name.clone() });
            }
            if let Some((field, message)) = param.problem() {
                return Err(TuneError::InvalidParam { name: name.clone(), field, message });
            }
        }
        Ok(Self { params })
    }

    pub fn params(&self) -> impl Iterator<Item = (&str, &Param)> {
        self.params.iter().map(|(name, param)| (name.as_str(), param))
    }

    pub fn get(&self, name: &str) -> Option<&Param> {
        self.params.iter().find(|(n, _)| n == name).map(|(_, p)| p)
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// One uniform draw of every parameter, in space order.
    pub fn sample(&self, rng: &mut Rng) -> BTreeMap<String, ParamValue> {
        self.params.iter().map(|(name, param)| (name.clone(), param.sample(rng))).collect()
    }

    /// Why `params` is not a point of this space (a missing, extra or out-of-domain parameter), if it is not.
    pub(crate) fn mismatch(&self, params: &BTreeMap<String, ParamValue>) -> Option<String> {
        for (name, param) in &self.params {
            match params.get(name) {
                None => return Some(format!("it has no value for parameter `{name}`")),
                Some(v) if !param.contains(v) => {
                    return Some(format!("its `{name}` = {v} is not {}", param.describe()));
                }
                Some(_) => {}
            }
        }
        params.keys().find(|k| self.get(k).is_none()).map(|k| format!("it has parameter `{k}`, which the space lacks"))
    }
}

/// Adds parameters in order; [`SearchSpaceBuilder::build`] validates them all.
#[derive(Debug, Clone, Default)]
pub struct SearchSpaceBuilder {
    params: Vec<(String, Param)>,
}

impl SearchSpaceBuilder {
    pub fn param(mut self, name: &str, param: Param) -> Self {
        self.params.push((name.to_string(), param));
        self
    }

    pub fn choice<V: Into<ParamValue>>(self, name: &str, values: impl IntoIterator<Item = V>) -> Self {
        self.param(name, Param::Choice(values.into_iter().map(Into::into).collect()))
    }

    pub fn int(self, name: &str, low: i64, high: i64) -> Self {
        self.param(name, Param::Int { low, high, log: false })
    }

    pub fn int_log(self, name: &str, low: i64, high: i64) -> Self {
        self.param(name, Param::Int { low, high, log: true })
    }

    pub fn uniform(self, name: &str, low: f64, high: f64) -> Self {
        self.param(name, Param::Uniform { low, high })
    }

    pub fn loguniform(self, name: &str, low: f64, high: f64) -> Self {
        self.param(name, Param::LogUniform { low, high })
    }

    pub fn fixed(self, name: &str, value: impl Into<ParamValue>) -> Self {
        self.param(name, Param::Fixed(value.into()))
    }

    pub fn build(self) -> Result<SearchSpace, TuneError> {
        SearchSpace::new(self.params)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_the_parameter_and_field() {
        let err = SearchSpace::builder().uniform("x", 0.0, 1.0).loguniform("lr", 0.0, 1e-3).build().unwrap_err();
        assert!(matches!(&err, TuneError::InvalidParam { name, field: "low", .. } if name == "lr"), "{err:?}");
        assert!(err.to_string().starts_with("define parameter `lr`: `low` must be positive"), "{err}");

        let err = SearchSpace::builder().uniform("x", 1.0, 1.0).build().unwrap_err();
        assert!(matches!(err, TuneError::InvalidParam { field: "high", .. }), "{err:?}");
        let err = SearchSpace::builder().int("n", 5, 2).build().unwrap_err();
        assert!(matches!(err, TuneError::InvalidParam { field: "high", .. }), "{err:?}");
        let err = SearchSpace::builder().int_log("n", 0, 20).build().unwrap_err();
        assert!(matches!(err, TuneError::InvalidParam { field: "low", .. }), "{err:?}");
        let err = SearchSpace::builder().uniform("x", f64::NEG_INFINITY, 1.0).build().unwrap_err();
        assert!(matches!(err, TuneError::InvalidParam { field: "low", .. }), "{err:?}");
        let err = SearchSpace::builder().choice::<&str>("act", []).build().unwrap_err();
        assert!(matches!(err, TuneError::InvalidParam { field: "values", .. }), "{err:?}");
        let err = SearchSpace::builder().choice("act", ["relu", "tanh", "relu"]).build().unwrap_err();
        assert!(err.to_string().contains("`relu` twice"), "{err}");
        let err = SearchSpace::builder().int("n", 1, 3).uniform("n", 0.0, 1.0).build().unwrap_err();
        assert_eq!(err, TuneError::DuplicateParam { name: "n".into() });

        let ok = SearchSpace::builder().int("n", 1, 3).choice("b", [true, false]).fixed("e", 10).build().unwrap();
        assert_eq!(ok.params().map(|(n, _)| n).collect::<Vec<_>>(), ["n", "b", "e"]);
    }

    #[test]
    fn int_and_choice_draws_are_uniform_over_every_value() {
        let mut rng = Rng::new(11);
        let int = Param::Int { low: -2, high: 3, log: false };
        let mut counts = [0usize; 6];
        for _ in 0..60_000 {
            counts[(int.sample(&mut rng).as_i64().unwrap() + 2) as usize] += 1;
        }
        assert!(counts.iter().all(|&c| (9_400..10_600).contains(&c)), "{counts:?}");

        let choice = Param::Choice(vec!["a".into(), "b".into(), "c".into()]);
        let n_b = (0..30_000).filter(|_| choice.sample(&mut rng) == "b".into()).count();
        assert!((9_400..10_600).contains(&n_b), "{n_b}");
    }

    #[test]
    fn float_draws_stay_in_bounds_and_log_draws_have_the_geometric_median() {
        let mut rng = Rng::new(5);
        let lin = Param::Uniform { low: -1.0, high: 3.0 };
        let log = Param::LogUniform { low: 1e-5, high: 1e-3 };
        let mut xs: Vec<f64> = (0..20_001).map(|_| log.sample(&mut rng).as_f64().unwrap()).collect();
        assert!(xs.iter().all(|x| (1e-5..=1e-3).contains(x)));
        xs.sort_by(f64::total_cmp);
        // The median of a log-uniform variable is the geometric mean of its bounds, 1e-4.
        assert!((xs[10_000] / 1e-4 - 1.0).abs() < 0.05, "median {}", xs[10_000]);
        let mean = (0..20_000).map(|_| lin.sample(&mut rng).as_f64().unwrap()).sum::<f64>() / 20_000.0;
        assert!((mean - 1.0).abs() < 0.03, "{mean}");

        // A log-scaled integer puts more mass on small values, but every value stays in range.
        let int_log = Param::Int { low: 1, high: 1000, log: true };
        let ns: Vec<i64> = (0..10_000).map(|_| int_log.sample(&mut rng).as_i64().unwrap()).collect();
        assert!(ns.iter().all(|n| (1..=1000).contains(n)));
        let below_32 = ns.iter().filter(|&&n| n < 32).count() as f64 / 1e4;
        // P(n < 32) = ln(31.5 / 0.5) / ln(1000.5 / 0.5) ≈ 0.545.
        assert!((below_32 - 0.545).abs() < 0.03, "{below_32}");
    }

    #[test]
    fn values_round_trip_as_bare_scalars_in_yaml_and_json() {
        let vs: Vec<ParamValue> = serde_yaml::from_str("[0, 2.5, relu, true, -3, 1.0e-5]").unwrap();
        assert_eq!(
            vs,
            vec![
                ParamValue::Int(0),
                ParamValue::Float(2.5),
                ParamValue::Str("relu".into()),
                ParamValue::Bool(true),
                ParamValue::Int(-3),
                ParamValue::Float(1e-5)
            ]
        );
        let json = serde_json::to_string(&vs).unwrap();
        let back: Vec<ParamValue> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, vs);
        // 1.0 stays a float and 1 an integer through JSON, so records resume to the same choice.
        let back: Vec<ParamValue> = serde_json::from_str("[1, 1.0]").unwrap();
        assert_eq!(back, vec![ParamValue::Int(1), ParamValue::Float(1.0)]);
        let err = serde_yaml::from_str::<ParamValue>("[1, 2]").unwrap_err().to_string();
        assert!(err.contains("a number, a string or a boolean"), "{err}");
    }

    #[test]
    fn mismatch_reports_missing_extra_and_out_of_range_values() {
        let space = SearchSpace::builder().int("n", 1, 4).choice("act", ["relu", "tanh"]).build().unwrap();
        let mut p: BTreeMap<String, ParamValue> =
            [("n".to_string(), 2.into()), ("act".to_string(), "relu".into())].into();
        assert_eq!(space.mismatch(&p), None);
        p.insert("n".into(), 9.into());
        assert!(space.mismatch(&p).unwrap().contains("`n` = 9 is not an integer in 1..=4"));
        p.insert("n".into(), 3.into());
        p.insert("act".into(), "gelu".into());
        assert!(space.mismatch(&p).unwrap().contains("one of [relu, tanh]"));
        p.remove("act");
        assert!(space.mismatch(&p).unwrap().contains("no value for parameter `act`"));
        p.insert("act".into(), "tanh".into());
        p.insert("extra".into(), 1.into());
        assert!(space.mismatch(&p).unwrap().contains("`extra`"));
    }
}
