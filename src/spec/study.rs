//! Study section of the spec: the factor compared across levels (the paper: the loss metric) and where each level's
//! hyperparameters come from (tuned per level, or one uniform set shared by all levels).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::planners::ControllerChoice;
use crate::tune::ParamValue;

/// The comparison a study makes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StudySpec {
    /// The `train` option varied across levels (e.g. `loss`, `activation`, `optimizer`), or `controller`: the
    /// levels then name controllers (`nempc`, `mppi`, `cem`), each run on the same trained models.
    #[serde(default = "default_factor")]
    pub factor: String,
    /// The factor's values, one study level each.
    pub levels: Vec<ParamValue>,
    /// Hyperparameter sources compared for every level: `tuned` (a search per level, needs `tune`) and/or
    /// `uniform` (one set shared by all levels).
    #[serde(default = "default_sources")]
    pub sources: Vec<Source>,
    /// Where the uniform set comes from: absent = the `train` section as written; a level = that level's tuned
    /// hyperparameters (the paper took its uniform set from the tuning results).
    #[serde(default)]
    pub uniform_from: Option<ParamValue>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    Tuned,
    Uniform,
}

impl StudySpec {
    /// The factor that compares controllers rather than trainings.
    pub const CONTROLLER: &'static str = "controller";

    /// Whether the levels name controllers.
    pub fn compares_controllers(&self) -> bool {
        self.factor == Self::CONTROLLER
    }

    /// The controllers the levels name, in their order (those that name one; the check refuses the others).
    pub fn controllers(&self) -> Vec<ControllerChoice> {
        self.levels
            .iter()
            .filter_map(|v| match v {
                ParamValue::Str(s) => ControllerChoice::named(s).ok(),
                _ => None,
            })
            .collect()
    }
}

fn default_factor() -> String {
    "loss".to_string()
}

fn default_sources() -> Vec<Source> {
    vec![Source::Tuned, Source::Uniform]
}
