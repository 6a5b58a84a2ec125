//! The model card (what a checkpoint says about its model) and its checks. A checkpoint's card is checked against itself (lengths, bounds, probabilities),
//! against the tensors its file holds (`checkpoint::read`) and against the plant it is used with, before any of it
//! reaches a network, a kernel or a rollout: those index by the card's lengths and trust them.

use serde::{Deserialize, Serialize};

use crate::data::Normalizers;
use crate::spec::{Activation, Target};

/// What a checkpoint says about its model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelCard {
    pub format: String,
    /// Layer widths `[inputs, hidden…, outputs]`.
    pub sizes: Vec<usize>,
    pub activation: Activation,
    pub dropout: f64,
    pub target: Target,
    /// The model's step, s.
    pub dt: f64,
    pub plant: String,
    pub state_names: Vec<String>,
    pub input_names: Vec<String>,
    pub normalizers: Normalizers,
    /// The plant's state bounds; open-loop rollouts stop at them as the plant does at its joint limits.
    pub x_min: Vec<f64>,
    pub x_max: Vec<f64>,
    /// Inputs are clamped to these bounds before the network sees them.
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
    pub seed: u64,
    pub best_epoch: Option<usize>,
    pub best_val_loss: f64,
    pub dataset_key: String,
    /// Hash of the experiment spec that produced the model.
    pub spec_hash: String,
    pub moldy_version: String,
    /// Units of the states and inputs, in their order (empty in checkpoints of moldy before robots were declared).
    #[serde(default)]
    pub state_units: Vec<String>,
    #[serde(default)]
    pub input_units: Vec<String>,
    /// Per state: an angle that wraps at ±π (errors are taken on the circle); empty means none does.
    #[serde(default)]
    pub wraps: Vec<bool>,
}

/// What is wrong with a checkpoint's model card: the key or tensor, what it is, and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CardError {
    /// The card's JSON does not read as a card (a wrong type, an unknown activation, a missing key).
    #[error("model card{}: {reason}", at_key(key))]
    Unreadable { key: String, reason: String },
    /// A list of the wrong length.
    #[error("model card key `{key}` has {found} entries, {expected}")]
    Length { key: String, found: usize, expected: String },
    /// A value out of its range.
    #[error("model card key `{key}` is {found}, {expected}")]
    Value { key: String, found: String, expected: String },
    /// A tensor missing, of another dtype or shape than the card's architecture, outside the file or not finite.
    #[error("tensor `{tensor}` is {found}, {expected}")]
    Tensor { tensor: String, found: String, expected: String },
    /// The card's signals are not the plant's.
    #[error(
        "model card key `{key}` names {} signals {found:?}, the plant `{plant}` has {}: {expected:?}",
        found.len(),
        expected.len()
    )]
    Plant { key: &'static str, found: Vec<String>, expected: Vec<String>, plant: String },
}

fn at_key(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!(" key `{key}`")
    }
}

/// The signals of the plant (simulated or a robot) or dataset a model is used with.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantSignals {
    pub plant: String,
    pub states: Vec<String>,
    pub inputs: Vec<String>,
}

impl From<&crate::plant::Robot> for PlantSignals {
    fn from(robot: &crate::plant::Robot) -> Self {
        Self { plant: robot.name.clone(), states: robot.state_names(), inputs: robot.input_names() }
    }
}

impl From<&crate::data::DatasetMeta> for PlantSignals {
    fn from(meta: &crate::data::DatasetMeta) -> Self {
        Self { plant: meta.plant.clone(), states: meta.state_names.clone(), inputs: meta.input_names.clone() }
    }
}

fn length(key: &str, found: usize, want: usize, what: &str) -> Result<(), CardError> {
    if found == want {
        return Ok(());
    }
    Err(CardError::Length { key: key.into(), found, expected: format!("{want} expected ({what})") })
}

fn value(key: String, found: impl std::fmt::Display, expected: impl Into<String>) -> CardError {
    CardError::Value { key, found: found.to_string(), expected: expected.into() }
}

/// `values` (key `key`) are finite, and positive where `positive`.
fn finite(key: &str, values: &[f64], positive: bool) -> Result<(), CardError> {
    for (i, &v) in values.iter().enumerate() {
        if !v.is_finite() || (positive && v <= 0.0) {
            let expected = if positive { "expected a positive finite number" } else { "expected a finite number" };
            return Err(value(format!("{key}[{i}]"), v, expected));
        }
    }
    Ok(())
}

/// Lower bounds `lo` (key `lo_key`) below the upper ones `hi`, one per signal of `what`.
fn bounds(lo_key: &str, lo: &[f64], hi_key: &str, hi: &[f64], n: usize, what: &str) -> Result<(), CardError> {
    length(lo_key, lo.len(), n, what)?;
    length(hi_key, hi.len(), n, what)?;
    finite(lo_key, lo, false)?;
    finite(hi_key, hi, false)?;
    match lo.iter().zip(hi).position(|(l, h)| l >= h) {
        Some(i) => Err(value(format!("{lo_key}[{i}]"), lo[i], format!("expected below `{hi_key}[{i}]` ({})", hi[i]))),
        None => Ok(()),
    }
}

/// An optional per-signal list (`wraps`, units): empty, or one per signal.
fn empty_or(key: &str, found: usize, n: usize, what: &str) -> Result<(), CardError> {
    if found == 0 {
        Ok(())
    } else {
        length(key, found, n, &format!("{what}, or none"))
    }
}

impl ModelCard {
    /// The card against itself: every length the network, the normalization, the bounds and the rollout kernels
    /// index by agrees with the card's states and inputs, and every number is in its range.
    pub fn check(&self) -> Result<(), CardError> {
        let (nx, nu) = (self.state_names.len(), self.input_names.len());
        if nx == 0 {
            return Err(CardError::Length {
                key: "state_names".into(),
                found: 0,
                expected: "at least one state expected".into(),
            });
        }
        let signals = format!("the card's {nx} states and {nu} inputs");
        let states = format!("the card's {nx} states");
        let inputs = format!("the card's {nu} inputs");
        let sizes = &self.sizes;
        if sizes.len() < 2 {
            return Err(CardError::Length {
                key: "sizes".into(),
                found: sizes.len(),
                expected: "at least 2 expected (the inputs' width, any hidden widths, the outputs' width)".into(),
            });
        }
        if let Some(i) = sizes.iter().position(|&w| w == 0) {
            return Err(value(format!("sizes[{i}]"), 0, "expected a width of at least 1"));
        }
        if sizes[0] != nx + nu {
            return Err(value("sizes[0]".into(), sizes[0], format!("expected {} ({signals})", nx + nu)));
        }
        let last = sizes.len() - 1;
        if sizes[last] != nx {
            return Err(value(format!("sizes[{last}]"), sizes[last], format!("expected {nx} ({states})")));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(value("dropout".into(), self.dropout, "expected a probability in [0, 1)"));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(value("dt".into(), self.dt, "expected a positive finite step in seconds"));
        }
        let n = &self.normalizers;
        for (key, v, want, what, positive) in [
            ("normalizers.inputs.offset", &n.inputs.offset, nx + nu, &signals, false),
            ("normalizers.inputs.scale", &n.inputs.scale, nx + nu, &signals, true),
            ("normalizers.targets.offset", &n.targets.offset, nx, &states, false),
            ("normalizers.targets.scale", &n.targets.scale, nx, &states, true),
        ] {
            length(key, v.len(), want, what)?;
            finite(key, v, positive)?;
        }
        bounds("x_min", &self.x_min, "x_max", &self.x_max, nx, &states)?;
        bounds("u_min", &self.u_min, "u_max", &self.u_max, nu, &inputs)?;
        empty_or("wraps", self.wraps.len(), nx, &states)?;
        empty_or("state_units", self.state_units.len(), nx, &states)?;
        empty_or("input_units", self.input_units.len(), nu, &inputs)
    }

    /// The card against the plant it is used with: the same states and inputs, in the same order.
    pub fn check_plant(&self, plant: &PlantSignals) -> Result<(), CardError> {
        for (key, found, expected) in
            [("state_names", &self.state_names, &plant.states), ("input_names", &self.input_names, &plant.inputs)]
        {
            if found != expected {
                return Err(CardError::Plant {
                    key,
                    found: found.clone(),
                    expected: expected.clone(),
                    plant: plant.plant.clone(),
                });
            }
        }
        Ok(())
    }

    /// Bytes of the tensors the card's architecture holds (f32 weights and biases); `None` past `usize`.
    pub fn tensor_bytes(&self) -> Option<usize> {
        self.sizes
            .windows(2)
            .try_fold(0usize, |sum, w| w[0].checked_mul(w[1])?.checked_add(w[1])?.checked_add(sum))?
            .checked_mul(4)
    }
}

/// The key path (`normalizers.inputs.scale[2]`) at 1-based `line` and `column` of the JSON `text`: where serde
/// stopped reading the card, so its message can name the key.
pub(crate) fn key_at(text: &str, line: usize, column: usize) -> String {
    let start: usize = text.split_inclusive('\n').take(line.saturating_sub(1)).map(str::len).sum();
    let end = (start + column.saturating_sub(1)).min(text.len());
    enum Frame {
        Object(Option<String>),
        Array(usize),
    }
    let mut stack: Vec<Frame> = Vec::new();
    let (mut in_string, mut escaped) = (false, false);
    let (mut current, mut last) = (Vec::new(), None::<String>);
    for &b in &text.as_bytes()[..end] {
        if in_string {
            match b {
                _ if escaped => {
                    escaped = false;
                    current.push(b);
                }
                b'\\' => escaped = true,
                b'"' => {
                    in_string = false;
                    last = Some(String::from_utf8_lossy(&current).into_owned());
                }
                _ => current.push(b),
            }
            continue;
        }
        match (b, stack.last_mut()) {
            (b'"', _) => {
                in_string = true;
                current.clear();
            }
            (b'{', _) => stack.push(Frame::Object(None)),
            (b'[', _) => stack.push(Frame::Array(0)),
            (b'}' | b']', _) => {
                stack.pop();
            }
            (b':', Some(Frame::Object(key))) => *key = last.take(),
            (b',', Some(Frame::Object(key))) => *key = None,
            (b',', Some(Frame::Array(i))) => *i += 1,
            _ => {}
        }
    }
    let mut path = String::new();
    for frame in &stack {
        match frame {
            Frame::Object(Some(key)) if path.is_empty() => path.push_str(key),
            Frame::Object(Some(key)) => {
                path.push('.');
                path.push_str(key);
            }
            Frame::Object(None) => break,
            Frame::Array(i) => path.push_str(&format!("[{i}]")),
        }
    }
    path
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant(states: &[&str], inputs: &[&str]) -> PlantSignals {
        let names = |v: &[&str]| v.iter().map(ToString::to_string).collect();
        PlantSignals { plant: "p".into(), states: names(states), inputs: names(inputs) }
    }

    #[test]
    fn a_consistent_card_passes_and_each_inconsistency_names_its_key() {
        let good = ModelCard::for_test(&[5, 8, 3]);
        assert_eq!(good.check(), Ok(()));
        let key = |edit: &dyn Fn(&mut ModelCard)| {
            let mut c = good.clone();
            edit(&mut c);
            c.check().unwrap_err().to_string()
        };
        assert_eq!(
            key(&|c| c.sizes.clear()),
            "model card key `sizes` has 0 entries, at least 2 expected (the inputs' width, any hidden widths, the \
             outputs' width)"
        );
        assert_eq!(
            key(&|c| c.sizes[0] = 6),
            "model card key `sizes[0]` is 6, expected 5 (the card's 3 states and 2 inputs)"
        );
        assert_eq!(key(&|c| c.sizes[2] = 4), "model card key `sizes[2]` is 4, expected 3 (the card's 3 states)");
        assert_eq!(key(&|c| c.sizes[1] = 0), "model card key `sizes[1]` is 0, expected a width of at least 1");
        assert_eq!(
            key(&|c| {
                c.normalizers.inputs.scale.pop();
            }),
            "model card key `normalizers.inputs.scale` has 4 entries, 5 expected (the card's 3 states and 2 inputs)"
        );
        assert_eq!(
            key(&|c| c.normalizers.targets.scale[1] = 0.0),
            "model card key `normalizers.targets.scale[1]` is 0, expected a positive finite number"
        );
        assert_eq!(
            key(&|c| c.normalizers.inputs.offset[4] = f64::NAN),
            "model card key `normalizers.inputs.offset[4]` is NaN, expected a finite number"
        );
        assert_eq!(
            key(&|c| {
                c.u_min.clear();
                c.u_max.clear();
            }),
            "model card key `u_min` has 0 entries, 2 expected (the card's 2 inputs)"
        );
        assert_eq!(key(&|c| c.x_min[2] = 10.0), "model card key `x_min[2]` is 10, expected below `x_max[2]` (10)");
        assert_eq!(key(&|c| c.dropout = 1.0), "model card key `dropout` is 1, expected a probability in [0, 1)");
        assert_eq!(key(&|c| c.dt = 0.0), "model card key `dt` is 0, expected a positive finite step in seconds");
        assert_eq!(
            key(&|c| c.wraps = vec![true]),
            "model card key `wraps` has 1 entries, 3 expected (the card's 3 states, or none)"
        );
        assert_eq!(
            key(&|c| c.state_names.clear()),
            "model card key `state_names` has 0 entries, at least one state expected"
        );
    }

    #[test]
    fn the_plant_check_compares_names_and_order() {
        let card = ModelCard::for_test(&[3, 4, 2]);
        assert_eq!(card.check_plant(&plant(&["x0", "x1"], &["u0"])), Ok(()));
        let err = card.check_plant(&plant(&["x1", "x0"], &["u0"])).unwrap_err().to_string();
        assert_eq!(
            err,
            "model card key `state_names` names 2 signals [\"x0\", \"x1\"], the plant `p` has 2: [\"x1\", \"x0\"]"
        );
        let err = card.check_plant(&plant(&["x0", "x1"], &["u0", "u1"])).unwrap_err().to_string();
        assert!(err.starts_with("model card key `input_names` names 1 signals"), "{err}");
    }

    #[test]
    fn the_tensor_bytes_do_not_overflow() {
        let mut card = ModelCard::for_test(&[5, 8, 3]);
        assert_eq!(card.tensor_bytes(), Some(4 * (5 * 8 + 8 + 8 * 3 + 3)));
        card.sizes = vec![5, usize::MAX / 2, 3];
        assert_eq!(card.tensor_bytes(), None);
    }

    #[test]
    fn key_at_names_the_path_where_reading_stopped() {
        let text = r#"{"a": 1, "sizes": [5, "x", 3], "n": {"inputs": {"m": "q\"}"}}}"#;
        let at = |needle: &str| key_at(text, 1, text.find(needle).unwrap() + needle.len() + 1);
        assert_eq!(at(r#""x""#), "sizes[1]");
        assert_eq!(at(r#""q\"}""#), "n.inputs.m");
        assert_eq!(at(r#""a": 1"#), "a");
        // Past an object's closing brace (where serde reports a key it misses) the path is the key that holds it.
        assert_eq!(key_at(text, 1, text.len() - 1), "n.inputs");
        // After a comma the object's next key has not begun: the path is the object's own.
        assert_eq!(key_at(r#"{"n": {"a": 1, "#, 1, 16), "n");
        assert_eq!(key_at("{\n\"a\":\n[1,\n2", 4, 2), "a[1]");
        assert_eq!(key_at("", 7, 9), "");
    }
}
