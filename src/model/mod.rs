//! Learned dynamics models: the feed-forward network (an ensemble of independent members in one batched network),
//! its training (`train/`: the request, the epoch loop, losses, optimizers, schedules, the shallow CPU kernel,
//! fine-tuning and a configuration's members), checkpoints, the learned model as a plant, and open-loop validation.

mod card;
mod checkpoint;
mod error;
mod learned;
mod network;
mod open_loop;
mod train;

pub use card::{CardError, ModelCard, PlantSignals};
pub use checkpoint::{
    open as open_checkpoint, read as read_checkpoint, save as save_checkpoint, HostLayer, CHECKPOINT_FORMAT,
};
pub use error::ModelError;
pub use learned::LearnedModel;
pub use network::{layer_sizes, DropoutDraw, Network};
pub use open_loop::{open_loop, OpenLoop};
pub(crate) use train::kernel_activation;
pub use train::{
    check_start, fine_tuning_start, member_card, member_loss, member_seed, start_files, train, training_kernel_path,
    ConfigurationTraining, DeviceSplit, Engine, EpochRecord, EpochReport, MemberEnd, MemberResult, Trained, Training,
    TrainingPath,
};
