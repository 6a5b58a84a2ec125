//! Training in one place: a training as one request (`Training`), the groups of members trained together in one
//! batched network and their epoch loop, on libtorch with autograd or on moldy's CPU kernels (whose parameters
//! live on the host while they train), the losses, optimizers and schedules, the start of fine-tuning, and one
//! configuration of an experiment trained with its members' model cards.

mod configuration;
mod cpu_kernel;
mod fine_tune;
mod group;
mod kernel_path;
mod loss;
mod optimizer;
mod outcome;
mod request;
mod schedule;

pub use configuration::{member_card, member_seed, ConfigurationTraining};
pub use cpu_kernel::cpu_path as training_kernel_path;
pub(crate) use cpu_kernel::kernel_activation;
pub use fine_tune::{check_start, fine_tuning_start, start_files};
pub use group::DeviceSplit;
pub use loss::member_loss;
pub use outcome::{EpochRecord, EpochReport, MemberEnd, MemberResult, Trained, TrainingPath};
pub use request::{train, Engine, Training};
