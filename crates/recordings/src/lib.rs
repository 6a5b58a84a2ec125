//! Robot recordings for moldy, without libtorch: ROS bags read into time series of named fields, and the time-series
//! operations that turn unevenly sampled signals into evenly sampled sessions.

pub mod bag;
pub mod record;
pub mod synthetic;
pub mod timeline;
