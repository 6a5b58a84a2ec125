//! `plant: {kind: robot, …}`: a robot declared by its signals, each with its unit and bounds; also the shape in
//! which a MuJoCo plant's chosen states and inputs meet the checks every robot gets.

use schemars::JsonSchema;
use serde::Serialize;

/// A declared robot: every state and input with its unit and bounds.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// The robot's name, in results, model cards and figures.
    pub name: String,
    /// The measured state, in the order the model sees it.
    pub states: Vec<SignalSpec>,
    /// The commands, in the order the model sees them.
    pub inputs: Vec<SignalSpec>,
}

/// One state or input of a declared robot.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SignalSpec {
    /// Name (letters, digits, `_`), as the data and the control section refer to it.
    pub name: String,
    /// Unit, for figures and model cards (`rad`, `kPa`, `rad/s`).
    #[serde(default)]
    pub unit: String,
    /// Lowest value the robot can reach (inputs: the lowest command it accepts).
    pub min: f64,
    /// Highest value.
    pub max: f64,
    /// An angle that wraps at ±π (a continuous joint): differences, errors and resampling are taken on the circle.
    #[serde(default)]
    pub wrap: bool,
    /// A state of interest: the states the reference gives and the IAE sums when `control.states` is empty (default:
    /// the states in rad).
    #[serde(default)]
    pub interest: bool,
}
