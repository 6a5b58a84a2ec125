//! The cluster layer: a Slurm client driven through its own commands (`sbatch`, `squeue`, `sacct`, `scancel`,
//! `scontrol`), which is all a lab's cluster promises. It knows jobs, states and reasons, not what the jobs compute:
//! the pipeline's Slurm executor (`pipeline/exec/`) writes the work, submits it here and reads the result back.
//! It sits below `pipeline` (and below the top `Error`, which carries its `ClusterError`).

mod error;
mod slurm;

pub use error::ClusterError;
pub use slurm::{JobId, JobState, JobStatus, Queue, Slurm};
