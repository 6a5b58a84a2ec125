//! Validate section of the spec: the open-loop prediction test every trained model gets (paper Fig. 8).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// Each model is rolled forward on its own predictions from the plant's default state under random held commands
/// and compared with the simulator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ValidateSpec {
    /// Model steps of the rollout.
    pub steps: usize,
    /// Shortest hold of one random command, s.
    pub hold_min: f64,
    /// Longest hold of one random command, s.
    pub hold_max: f64,
}

impl Default for ValidateSpec {
    fn default() -> Self {
        Self { steps: 500, hold_min: 0.5, hold_max: 2.0 }
    }
}
