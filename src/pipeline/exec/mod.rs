//! Where a stage's jobs run. `executor`: the local thread pool or Slurm (through the `cluster` client), with the
//! files a job and its coordinator exchange; `worker`: the Slurm job's side, which runs the same job code as a local
//! thread and hands its result back as a file.

pub mod executor;
pub mod worker;
