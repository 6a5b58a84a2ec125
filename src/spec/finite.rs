//! NaN and infinity are refused in every float of a spec: one walk over the spec as it serializes, so that a float
//! added to any section (a study level, a live link's timeout) is covered without a check of its own, and one
//! helper that every such check goes through.

use std::collections::BTreeSet;

use serde_yaml::Value;

use super::experiment::ExperimentSpec;
use super::problems::Problems;

impl Problems {
    /// Fails `field` unless `value` is a finite number; true when it is.
    pub(super) fn finite(&mut self, field: &str, value: f64) -> bool {
        if value.is_finite() {
            return true;
        }
        self.fail(field, format!("must be a finite number, got {value}"));
        false
    }
}

/// Fails every float of `spec` that is NaN or infinite, at its field path; returns those paths, so that the
/// section checks' own words on the same values (a NaN is not "less than" anything) are not said twice.
pub(super) fn check_finite(c: &mut Problems, spec: &ExperimentSpec) -> BTreeSet<String> {
    let mut bad = BTreeSet::new();
    // A spec that does not serialize has nothing a walk could judge; its sections' checks still run.
    if let Ok(value) = serde_yaml::to_value(spec) {
        walk(c, &value, "", &mut bad);
    }
    bad
}

fn walk(c: &mut Problems, value: &Value, path: &str, bad: &mut BTreeSet<String>) {
    let child = |key: &str| if path.is_empty() { key.to_string() } else { format!("{path}.{key}") };
    match value {
        Value::Number(n) => {
            if let Some(x) = n.as_f64().filter(|_| n.is_f64()) {
                if !c.finite(path, x) {
                    bad.insert(path.to_string());
                }
            }
        }
        Value::Sequence(items) => {
            for (i, item) in items.iter().enumerate() {
                walk(c, item, &child(&i.to_string()), bad);
            }
        }
        Value::Mapping(map) => {
            for (k, v) in map {
                let key = match k {
                    Value::String(s) => s.clone(),
                    other => serde_yaml::to_string(other).unwrap_or_default().trim().to_string(),
                };
                walk(c, v, &child(&key), bad);
            }
        }
        Value::Tagged(t) => walk(c, &t.value, path, bad),
        Value::Null | Value::Bool(_) | Value::String(_) => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;
    use std::path::Path;

    fn spec(text: &str) -> ExperimentSpec {
        SpecSource::from_text(Path::new("t.yaml"), text.to_string()).parse().unwrap()
    }

    #[test]
    fn every_non_finite_float_is_named_by_its_path() {
        let s = spec(
            "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, generator: {kind: sine, \
             frequency_max: .nan}}\nvalidate: {hold_max: .nan}\nschedule: {hold_max: -.inf}\ncontrol: {nempc: \
             {q: [1.0, .inf]}}\nstudy: {factor: learning_rate, levels: [0.001, .nan], sources: [uniform]}\n",
        );
        let mut c = Problems::default();
        let bad = check_finite(&mut c, &s);
        let expected = [
            "control.nempc.q.1",
            "data.generator.frequency_max",
            "schedule.hold_max",
            "study.levels.1",
            "validate.hold_max",
        ];
        assert_eq!(bad.iter().map(String::as_str).collect::<Vec<_>>(), expected);
        assert!(c.0.iter().all(|(_, m)| m.starts_with("must be a finite number, got ")), "{:?}", c.0);
        assert!(c.0.iter().any(|(f, m)| f == "schedule.hold_max" && m.ends_with("got -inf")), "{:?}", c.0);
    }

    #[test]
    fn finite_floats_and_integers_pass() {
        let s = spec("name: t\nplant: {kind: grub}\ndata: {source: simulate, samples: 100}\n");
        let mut c = Problems::default();
        assert!(check_finite(&mut c, &s).is_empty());
        assert!(c.0.is_empty(), "{:?}", c.0);
        assert!(c.finite("x", 1e300) && !c.finite("y", f64::NAN));
        assert_eq!(c.0, [("y".to_string(), "must be a finite number, got NaN".to_string())]);
    }
}
