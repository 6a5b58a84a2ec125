//! moldy's integration tests: one binary (linked once) that drives the real `moldy` executable, spec text in and
//! exit code and output out, with one module per topic and what they share in `common`. The fuzz tests are a
//! binary of their own (`tests/fuzz.rs`): its allocator refuses large allocations and its watchdog aborts on a
//! hang, which must not stop these tests.

mod common;

mod bad_input;
mod browser;
mod commands;
mod data;
mod interrupt;
mod live;
mod mujoco;
mod resume;
mod serve;
mod slurm;
mod spec_errors;
mod study;
mod tables;
