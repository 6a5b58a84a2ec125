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
mod sessions;
mod transitions;

pub use coverage::{coverage, render as render_coverage, ColumnCoverage};
pub use dataset::{dataset_dir, Dataset, DatasetMeta, Normalizers, Split, Table, DATASET_FORMAT};
pub use error::DataError;
pub use generator::{held_commands, simulate};
pub use import::{transitions as recorded_transitions, Recording};
pub use normalizer::Normalizer;
pub use prepare::{data_file, prepare, prepare_with, Prepared};
pub use sessions::{
    read_session, read_sessions, recording_files, session_name, split_sessions, HeldOut, Segment, Session, SessionReport,
    SessionSplit, OUT_OF_BOUNDS_TOLERANCE,
};
pub use transitions::{split_indices, Transitions};
