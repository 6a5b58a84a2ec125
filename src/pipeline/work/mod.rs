//! The job code that the stages run on local threads and the Slurm worker runs in a cluster job: a configuration's
//! training and open-loop validation (`training`), a tuning group's trials (`trials`) and a trial's objective (`objective`), and the NEMPC trials
//! of a model (`control_task`).

pub mod baselines;
pub mod control_task;
pub mod job;
pub mod objective;
pub mod training;
pub mod trials;
