//! What can go wrong between moldy and Slurm.

/// A Slurm command that failed, or a cluster that cannot take jobs.
#[derive(Debug, thiserror::Error)]
pub enum ClusterError {
    /// `sbatch` (or another Slurm command) is not on PATH.
    #[error("`{command}` is not on PATH: the slurm executor needs Slurm's commands on this machine (Debian: apt-get install slurm-client)")]
    Missing { command: &'static str },
    /// `scontrol ping` found no controller.
    #[error("no Slurm controller answers (`scontrol ping`: {reason})")]
    NoController { reason: String },
    /// Slurm refused the job as written (an unknown partition, a bad time limit): its own message.
    #[error("sbatch refused the job: {message}")]
    Refused { message: String },
    /// A Slurm command failed for another reason.
    #[error("`{command}` failed: {message}")]
    Command { command: String, message: String },
}

impl ClusterError {
    /// Whether the user's setup or spec is at fault (exit 2) rather than a run that failed.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, Self::Missing { .. } | Self::NoController { .. } | Self::Refused { .. })
    }
}
