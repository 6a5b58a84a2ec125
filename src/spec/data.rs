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
    /// Import recorded (hardware) data from a CSV or .npy file in a built-in plant's column layout.
    File(FileSpec),
    /// A robot's recordings (CSV, NPY, ROS 1 bags, ROS 2 MCAP bags), one session per file, resampled onto one period.
    Recordings(RecordingsSpec),
}

tagged_enum!(DataSpec, "source", {
    "simulate" => Simulate(SimulateSpec),
    "file" => File(FileSpec),
    "recordings" => Recordings(RecordingsSpec),
});

/// Recorded sessions of a robot: every declared state and input is read from its topic and field (bags) or column
/// (CSV, NPY), resampled onto one even period over the span all signals cover, and split at gaps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordingsSpec {
    /// Files or glob patterns (`bags/*.bag`), relative to the spec file; each file is a session named by its file
    /// name without the extension. CSV (header row), .npy, ROS 1 `.bag`, ROS 2 `.mcap`.
    pub files: Vec<String>,
    /// Where each declared state and input comes from, by name. Bags need `topic` and `field`; CSV and NPY files
    /// read the column named `column`, or the signal's own name. A state may instead be `derivative_of` another.
    #[serde(default)]
    pub signals: std::collections::BTreeMap<String, SignalSource>,
    /// The time column (s) of CSV and NPY files.
    #[serde(default = "default_time_column")]
    pub time_column: String,
    /// Column names of .npy files, in order (CSV files name theirs in the header row).
    #[serde(default)]
    pub columns: Option<Vec<String>>,
    /// The even sample period every session is resampled onto, s.
    pub period: f64,
    /// Predict this many samples ahead (the model's step is `period × stride`, as the paper's hardware models do).
    #[serde(default = "default_stride")]
    pub stride: usize,
    /// How states are read between their samples (inputs are commands: each holds until the next).
    #[serde(default)]
    pub interpolation: Interpolation,
    /// A signal silent for longer than this splits its session, s (default: 5 periods).
    #[serde(default)]
    pub max_gap: Option<f64>,
    /// Savitzky–Golay smoothing of every resampled state (and of the derivatives computed from them).
    #[serde(default)]
    pub smoothing: Option<Smoothing>,
    /// Drop raw samples whose z-score within their signal and session exceeds this (|z| > k); none when unset.
    #[serde(default)]
    pub outliers: Option<f64>,
    /// Sessions held out for validation, by name; empty means `validation_fraction` of the data, as whole sessions
    /// when there are several and as contiguous blocks of the one otherwise.
    #[serde(default)]
    pub validation_sessions: Vec<String>,
    /// Share of the transitions held out when `validation_sessions` is empty.
    #[serde(default = "default_validation_fraction")]
    pub validation_fraction: f64,
    /// What the network predicts.
    #[serde(default)]
    pub target: Target,
    /// Per-column scaling (statistics from the training split only).
    #[serde(default)]
    pub normalization: Normalization,
}

/// Where one declared signal is read.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SignalSource {
    /// Topic of a bag (`/robo_0/joint_0/angle_state`).
    #[serde(default)]
    pub topic: Option<String>,
    /// Field path in the topic's messages: `data[3]`, `position[1]`, `pressure_2`, `pose.position.x`.
    #[serde(default)]
    pub field: Option<String>,
    /// Which time stamps the samples carry: the recorder's (`receive`) or the message's `header.stamp`.
    #[serde(default)]
    pub stamp: StampSource,
    /// Column of a CSV or NPY file (default: the signal's name).
    #[serde(default)]
    pub column: Option<String>,
    /// Not measured: the time derivative of this other state, computed after resampling (a velocity from an angle).
    #[serde(default)]
    pub derivative_of: Option<String>,
}

/// Which time stamps a bag signal's samples carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum StampSource {
    /// When the recorder received the message (ROS 1 record time, MCAP log time).
    #[default]
    Receive,
    /// The message's own `header.stamp` (when the robot measured it).
    Header,
}

/// How a signal is read between its samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Straight lines between samples.
    Linear,
    /// Monotone piecewise cubic Hermite (Fritsch–Carlson), MoLDy's choice: smooth, and no overshoot.
    #[default]
    Pchip,
}

/// Savitzky–Golay smoothing: a polynomial of `order` fitted over `window` samples around each one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Smoothing {
    /// Samples in the window (odd, more than `order` + 1).
    pub window: usize,
    /// Polynomial order.
    #[serde(default = "default_smoothing_order")]
    pub order: usize,
}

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
fn default_time_column() -> String {
    "time".into()
}
fn default_smoothing_order() -> usize {
    3
}
fn default_stride() -> usize {
    1
}
fn default_validation_fraction() -> f64 {
    0.2
}
