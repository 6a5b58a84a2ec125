//! Applying hyperparameter values (a study level, a tuning trial's suggestion) to a `train` configuration by the
//! option's spec name, checked exactly as the YAML would be.

use std::collections::BTreeMap;

use super::train::TrainSpec;
use crate::tune::ParamValue;

/// `train` with option `name` set to `value`; the error says why the value does not fit.
pub fn with_param(train: &TrainSpec, name: &str, value: &ParamValue) -> Result<TrainSpec, String> {
    let mut map = match serde_yaml::to_value(train) {
        Ok(serde_yaml::Value::Mapping(m)) => m,
        _ => unreachable!("a TrainSpec serializes to a mapping"),
    };
    if !map.contains_key(name) {
        return Err(unknown(name));
    }
    let v = serde_yaml::to_value(value).map_err(|e| e.to_string())?;
    map.insert(serde_yaml::Value::String(name.to_string()), v);
    serde_yaml::from_value(serde_yaml::Value::Mapping(map)).map_err(|e| format!("`{name}: {value}`: {e}"))
}

/// Whether `name` is an option of the `train` section; the error names the allowed ones.
pub(super) fn train_option(name: &str) -> Result<(), String> {
    match serde_yaml::to_value(TrainSpec::default()) {
        Ok(serde_yaml::Value::Mapping(m)) if m.contains_key(name) => Ok(()),
        _ => Err(unknown(name)),
    }
}

fn unknown(name: &str) -> String {
    let known = match serde_yaml::to_value(TrainSpec::default()) {
        Ok(serde_yaml::Value::Mapping(m)) => m.keys().filter_map(|k| k.as_str().map(str::to_string)).collect(),
        _ => Vec::new(),
    };
    format!("`{name}` is not a train option (allowed: {})", known.join(", "))
}

/// `train` with every parameter of `params` applied.
pub fn with_params(train: &TrainSpec, params: &BTreeMap<String, ParamValue>) -> Result<TrainSpec, String> {
    params.iter().try_fold(train.clone(), |t, (name, value)| with_param(&t, name, value))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::{Activation, LossMetric};

    #[test]
    fn values_are_applied_by_name_and_checked_like_yaml() {
        let t = TrainSpec::default();
        let mse = with_param(&t, "loss", &ParamValue::Str("smooth_l1".into())).unwrap();
        assert_eq!(mse.loss, LossMetric::SmoothL1);
        let mut p = BTreeMap::new();
        p.insert("hidden_nodes".to_string(), ParamValue::Int(64));
        p.insert("activation".to_string(), ParamValue::Str("tanh".into()));
        p.insert("learning_rate".to_string(), ParamValue::Float(3e-4));
        let t2 = with_params(&t, &p).unwrap();
        assert_eq!((t2.hidden_nodes, t2.activation, t2.learning_rate), (64, Activation::Tanh, 3e-4));
        assert!(with_param(&t, "los", &ParamValue::Str("mse".into())).unwrap_err().contains("not a train option"));
        assert!(with_param(&t, "loss", &ParamValue::Str("l3".into())).unwrap_err().contains("unknown variant"));
    }
}
