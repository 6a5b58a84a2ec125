//! Data section of the spec: simulated generation or recorded-file import, targets, normalization and split.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::tagged::tagged_enum;

/// Where training data comes from, chosen by `source`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "source", rename_all = "snake_case")]
pub enum DataSpec {
    /// Generate data from the plant simulator.
    Simulate(SimulateSpec),
    /// Import recorded (hardware) data from a CSV or .npy file.
    File(FileSpec),
}

tagged_enum!(DataSpec, "source", { "simulate" => Simulate(SimulateSpec), "file" => File(FileSpec) });

/// Simulated data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SimulateSpec {
    /// How states and commands are excited.
    #[serde(default)]
    pub generator: GeneratorSpec,
    /// Number of (input, target) samples before the split.
    pub samples: usize,
    /// Sample period, s (the model's step).
    #[serde(default = "default_dt")]
    pub dt: f64,
    /// RK4 sub-steps per sample period.
    #[serde(default = "default_substeps")]
    pub substeps: usize,
    /// What the network predicts.
    #[serde(default)]
    pub target: Target,
    /// Per-column scaling of inputs and targets (statistics from the training split only).
    #[serde(default)]
    pub normalization: Normalization,
    /// Fraction of samples held out for validation.
    #[serde(default = "default_validation_fraction")]
    pub validation_fraction: f64,
}

/// How the simulator is excited.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum GeneratorSpec {
    /// Independent states and commands uniform in the bounds, each propagated one step (the paper's simulation data).
    Random(RandomGenerator),
    /// One trajectory under square-wave commands held a random time (the paper's hardware protocol).
    Step(StepGenerator),
    /// One trajectory under sinusoidal commands of random frequency and phase.
    Sine(SineGenerator),
}

tagged_enum!(GeneratorSpec, "kind", {
    "random" => Random(RandomGenerator),
    "step" => Step(StepGenerator),
    "sine" => Sine(SineGenerator),
});

impl Default for GeneratorSpec {
    fn default() -> Self {
        GeneratorSpec::Random(RandomGenerator {})
    }
}

/// No options: the bounds of the plant define the sampling box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RandomGenerator {}

/// Square-wave commands.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct StepGenerator {
    /// Shortest hold of one command, s.
    pub hold_min: f64,
    /// Longest hold of one command, s.
    pub hold_max: f64,
}

impl Default for StepGenerator {
    fn default() -> Self {
        Self { hold_min: 1.0, hold_max: 5.0 }
    }
}

/// Sinusoidal commands between the input bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SineGenerator {
    /// Lowest frequency, Hz.
    pub frequency_min: f64,
    /// Highest frequency, Hz.
    pub frequency_max: f64,
}

impl Default for SineGenerator {
    fn default() -> Self {
        Self { frequency_min: 0.05, frequency_max: 1.0 }
    }
}

/// Recorded data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FileSpec {
    /// CSV (with a header row) or .npy file, relative to the spec file.
    pub path: String,
    /// Columns that are states, in the plant's state order.
    pub states: Vec<String>,
    /// Columns that are inputs, in the plant's input order.
    pub inputs: Vec<String>,
    /// Column names of a .npy file, in order (CSV files name their columns in the header row).
    #[serde(default)]
    pub columns: Option<Vec<String>>,
    /// Column with the time stamps (checked to increase), if any.
    #[serde(default)]
    pub time_column: Option<String>,
    /// Sample period of the recording, s.
    pub period: f64,
    /// Predict this many recorded samples ahead (the model's step is `period × stride`).
    #[serde(default = "default_stride")]
    pub stride: usize,
    /// What the network predicts.
    #[serde(default)]
    pub target: Target,
    /// Per-column scaling (statistics from the training split only).
    #[serde(default)]
    pub normalization: Normalization,
    /// Fraction held out for validation (contiguous blocks, so neighbours do not leak).
    #[serde(default = "default_validation_fraction")]
    pub validation_fraction: f64,
}

/// The network's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// y = x(t+1) − x(t) (the paper's default).
    #[default]
    DeltaX,
    /// y = x(t+1).
    NextX,
}

/// Per-column scaling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Normalization {
    /// Divide by the column's largest absolute value (the infinity norm; the paper's choice).
    #[default]
    Max,
    /// Subtract the mean, divide by the standard deviation.
    Standard,
    /// Map the column's range onto [-1, 1].
    MinMax,
    /// Raw values.
    None,
}

fn default_dt() -> f64 {
    0.01
}
fn default_substeps() -> usize {
    1
}
fn default_stride() -> usize {
    1
}
fn default_validation_fraction() -> f64 {
    0.2
}
