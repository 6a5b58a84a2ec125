//! Datasets: generation from a plant, import of recorded data (files, and a robot's sessions of recordings),
//! normalization, split and caching by content key.

mod coverage;
mod dataset;
mod error;
mod generator;
mod import;
mod normalizer;
pub mod npy;
mod prepare;
mod schedule;
mod sessions;
mod transitions;

pub use coverage::{coverage, render as render_coverage, ColumnCoverage};
pub use dataset::{
    dataset_dir, Dataset, DatasetMeta, HeldOut, Normalizers, SessionReport, Split, Table, DATASET_FORMAT,
};
pub use error::DataError;
pub use generator::{held_commands, simulate};
pub use import::{transitions as recorded_transitions, Recording};
pub use normalizer::Normalizer;
pub use prepare::{data_file, prepare, prepare_dataset, prepare_with, Pending, Prepared};
pub use schedule::{schedule, schedule_csv};
pub use sessions::{
    read_session, read_sessions, recording_files, session_name, split_sessions, Segment, Session, SessionSplit,
    OUT_OF_BOUNDS_TOLERANCE,
};
pub use transitions::{split_indices, Transitions};
