//! `moldy bench`: timings of the hot paths, printed as a table (speed targets live here, never in tests). One file
//! per group of rows (`data`, `train`, `nempc`, `study`, `live`, `deep`: the train and nempc rows of two hidden
//! layers, and `serve`: the dashboard over a database of the paper's size), with what they share: how things are timed, the datasets and models they run on, the table, and the
//! suite that picks the groups.

mod dashboard;
mod data;
mod deep;
mod fixtures;
mod live;
mod nempc;
mod study;
mod suite;
mod table;
mod timing;
mod train;

pub use suite::run;
pub use table::Measurement;
