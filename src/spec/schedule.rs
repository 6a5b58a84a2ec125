//! Schedule section of the spec: the data-collection protocol `moldy schedule` writes for a robot's own node to
//! replay (the paper's hardware protocol: random steps of every input, each held a random time, within bounds).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Random steps of every input, held between `hold_min` and `hold_max`, between steady stretches.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleSpec {
    /// Length of the schedule, s (steady stretches included).
    pub duration: f64,
    /// One command row per period, s; 0 means the data's period.
    pub period: f64,
    /// Shortest hold of one input's value, s.
    pub hold_min: f64,
    /// Longest hold, s.
    pub hold_max: f64,
    /// Seconds of the steady command at the start and at the end, so every recording begins and ends at rest.
    pub steady: f64,
    /// The steady command, one value per input; empty means the middle of each input's range.
    pub steady_command: Vec<f64>,
    /// Limits on pairs of inputs, e.g. antagonistic chambers whose pressures may differ by at most so much.
    pub limits: Vec<PairLimit>,
}

impl Default for ScheduleSpec {
    fn default() -> Self {
        Self {
            duration: 600.0,
            period: 0.0,
            hold_min: 1.0,
            hold_max: 5.0,
            steady: 2.0,
            steady_command: Vec::new(),
            limits: Vec::new(),
        }
    }
}

/// |first − second| ≤ `max_difference` at every row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PairLimit {
    /// The two inputs, by name.
    pub inputs: [String; 2],
    /// The largest difference allowed between them, in their unit.
    pub max_difference: f64,
}
