//! Train section of the spec: the network, its loss, optimizer and learning-rate schedule, and how many seeds.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::tagged::tagged_enum;

/// One training configuration (what a tuning trial varies; the rest stays as written here).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TrainSpec {
    /// Hidden layers AFTER the first one — exactly MoLDy's "hidden layers" (its 0 means one hidden layer; the
    /// paper's Table II row "1, 1024" is two hidden layers of 1024).
    pub extra_hidden_layers: usize,
    /// Width of every hidden layer.
    pub hidden_nodes: usize,
    pub activation: Activation,
    pub init: Init,
    /// Dropout probability after each hidden activation (0 = none).
    pub dropout: f64,
    pub loss: LossMetric,
    /// Optional weight per output (per state), multiplying its error terms.
    pub loss_weights: Option<Vec<f64>>,
    pub optimizer: OptimizerKind,
    pub learning_rate: f64,
    /// L2 penalty added to the gradient (PyTorch's `weight_decay`).
    pub weight_decay: f64,
    pub lr_schedule: LrSchedule,
    pub batch_size: usize,
    pub epochs: usize,
    /// Models per configuration, trained together as one batched ensemble (seeds 0 … seeds − 1).
    pub seeds: usize,
    /// Fine-tuning (sim-to-real): every member starts from a trained model instead of a random initialization.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_from: Option<StartFrom>,
}

/// The trained models fine-tuning starts from: checkpoint files, or a configuration of another experiment in the same
/// results database. Member k starts from the k-th model (cycling when there are fewer).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StartFrom {
    /// A checkpoint (`.safetensors`), or a directory of them, relative to the spec file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
    /// An experiment in the same results database whose configuration's models to start from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<String>,
    /// That configuration's level (the study factor's value, e.g. `mse`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<String>,
    /// That configuration's hyperparameter source.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<super::study::Source>,
}

impl Default for TrainSpec {
    fn default() -> Self {
        Self {
            extra_hidden_layers: 0,
            hidden_nodes: 256,
            activation: Activation::Relu,
            init: Init::XavierUniform,
            dropout: 0.0,
            loss: LossMetric::Mse,
            loss_weights: None,
            optimizer: OptimizerKind::Adam,
            learning_rate: 1e-3,
            weight_decay: 0.0,
            lr_schedule: LrSchedule::default(),
            batch_size: 512,
            epochs: 50,
            seeds: 20,
            start_from: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Relu,
    Tanh,
    Sigmoid,
    /// Negative slope 0.01.
    LeakyRelu,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Init {
    /// U(−a, a), a = √(6 / (fan_in + fan_out)); biases zero (the paper's choice).
    XavierUniform,
    /// N(0, 2 / (fan_in + fan_out)).
    XavierNormal,
    /// U(0, 1), as `torch.nn.init.uniform_`.
    Uniform,
    /// N(0, 1), as `torch.nn.init.normal_`.
    Normal,
}

/// Training loss, as PyTorch defines it (means over batch and outputs unless said otherwise).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum LossMetric {
    Mse,
    Mae,
    /// √(mse + 1e-6).
    Rmse,
    /// Huber with β = 1, mean.
    SmoothL1,
    /// MoLDy's "cosine": the matrix 1-norm of (y − ŷ) over the batch plus the batch sum of (1 − cosine similarity).
    Cosine,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// β = (0.9, 0.999), ε = 1e-8.
    Adam,
    /// Plain SGD (no momentum), as PyTorch's default.
    Sgd,
    /// ε = 1e-10.
    Adagrad,
    /// α = 0.99, ε = 1e-8.
    Rmsprop,
}

/// Learning-rate schedule, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum LrSchedule {
    Constant(ConstantSchedule),
    /// Linear decay from the learning rate to `end_factor` × it over the epochs (stepped per epoch).
    Linear(LinearSchedule),
    /// PyTorch's ReduceLROnPlateau (mode min, relative threshold), stepped once per epoch on validation loss.
    ReduceOnPlateau(PlateauSchedule),
    /// PyTorch's CyclicLR, triangular, stepped per batch; the learning rate only (`cycle_momentum=False`).
    Cyclic(CyclicSchedule),
}

tagged_enum!(LrSchedule, "kind", {
    "constant" => Constant(ConstantSchedule),
    "linear" => Linear(LinearSchedule),
    "reduce_on_plateau" => ReduceOnPlateau(PlateauSchedule),
    "cyclic" => Cyclic(CyclicSchedule),
});

impl Default for LrSchedule {
    fn default() -> Self {
        LrSchedule::ReduceOnPlateau(PlateauSchedule::default())
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ConstantSchedule {}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct LinearSchedule {
    pub end_factor: f64,
}

impl Default for LinearSchedule {
    fn default() -> Self {
        Self { end_factor: 0.01 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PlateauSchedule {
    pub factor: f64,
    pub patience: usize,
    /// Relative improvement that counts as better.
    pub threshold: f64,
    pub cooldown: usize,
    pub min_lr: f64,
    /// Changes smaller than this are ignored.
    pub eps: f64,
}

impl Default for PlateauSchedule {
    fn default() -> Self {
        Self { factor: 0.1, patience: 10, threshold: 1e-4, cooldown: 0, min_lr: 0.0, eps: 1e-8 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CyclicSchedule {
    /// Lowest learning rate (the configured `learning_rate` is the highest).
    pub base_lr: f64,
    /// Batches in the rising half of a cycle.
    pub step_size_up: usize,
}

impl Default for CyclicSchedule {
    fn default() -> Self {
        Self { base_lr: 1e-5, step_size_up: 2000 }
    }
}
