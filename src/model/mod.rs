//! Learned dynamics models: the feed-forward network (an ensemble of independent members in one batched network),
//! its losses, optimizers and schedules, training, checkpoints, the learned model as a plant, and open-loop
//! validation.

mod card;
mod checkpoint;
mod error;
mod learned;
mod loss;
mod network;
mod open_loop;
mod optimizer;
mod schedule;
mod shallow_kernel;
mod trainer;

pub use card::{CardError, ModelCard, PlantSignals};
pub use checkpoint::{
    open as open_checkpoint, read as read_checkpoint, save as save_checkpoint, HostLayer, CHECKPOINT_FORMAT,
};
pub use error::ModelError;
pub use learned::LearnedModel;
pub use loss::member_loss;
pub use network::{layer_sizes, DropoutDraw, Network};
pub use open_loop::{open_loop, OpenLoop};
pub use shallow_kernel::cpu_path as shallow_kernel_path;
pub(crate) use shallow_kernel::kernel_activation;
pub use trainer::{
    train, train_from, train_members, train_with, DeviceSplit, Engine, EpochRecord, EpochReport, MemberEnd,
    MemberResult, Trained,
};
