//! Resources section of the spec: the compute device and how much parallelism the run may use.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::tagged::tagged_enum;

/// Compute resources.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ResourcesSpec {
    /// Where learned models run: `auto` (CUDA when libtorch sees a GPU), `cpu`, `cuda` or `cuda:N`.
    #[serde(default)]
    pub device: DeviceChoice,
    /// Parallel jobs; 0 = one per core (CPU) or one per GPU.
    #[serde(default)]
    pub workers: usize,
    /// libtorch intra-op threads per worker; 0 = cores / workers.
    #[serde(default)]
    pub threads: usize,
    /// Where the jobs run: `local` (this process, the default) or `slurm` (sbatch jobs on a shared filesystem).
    #[serde(default, skip_serializing_if = "ExecutorSpec::is_local")]
    pub executor: ExecutorSpec,
}

/// Where the jobs of a run are computed, chosen by `kind`. The database is written by the `moldy run` process
/// alone either way.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ExecutorSpec {
    /// In this process, on `workers` threads.
    Local(LocalSpec),
    /// As Slurm jobs: tuning trials, trainings, validations and control trials run `moldy worker` on a node that
    /// sees the results directory.
    Slurm(SlurmSpec),
}

tagged_enum!(ExecutorSpec, "kind", { "local" => Local(LocalSpec), "slurm" => Slurm(SlurmSpec) });

impl ExecutorSpec {
    pub fn is_local(&self) -> bool {
        matches!(self, Self::Local(_))
    }
}

impl Default for ExecutorSpec {
    fn default() -> Self {
        Self::Local(LocalSpec {})
    }
}

/// No options.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct LocalSpec {}

/// The sbatch options of every job, and how failures are retried.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSpec {
    /// `--partition`; empty: the cluster's default partition.
    pub partition: String,
    /// `--time` of one job, in Slurm's format (`30`, `2:00:00`, `1-00:00:00`).
    pub time: String,
    /// `--cpus-per-task`; also the libtorch threads of the job.
    pub cpus_per_task: usize,
    /// `--gpus` per job; 0 asks for none.
    pub gpus: usize,
    /// `--mem` per job (`4G`, `500M`); empty: the partition's default.
    pub mem: String,
    /// More sbatch arguments, passed as written (`--account=lab`, `--qos=short`).
    pub extra_args: Vec<String>,
    /// How many times a job that Slurm ended without a result (failed, cancelled, timeout, node failure, out of
    /// memory) is submitted again.
    pub retries: usize,
    /// Jobs queued or running at once.
    pub max_jobs: usize,
    /// Seconds the probe job may take (queue wait included) to show that the workers see the results directory.
    pub probe_timeout: f64,
}

impl Default for SlurmSpec {
    fn default() -> Self {
        Self {
            partition: String::new(),
            time: "1:00:00".into(),
            cpus_per_task: 1,
            gpus: 0,
            mem: String::new(),
            extra_args: Vec::new(),
            retries: 1,
            max_jobs: 32,
            probe_timeout: 600.0,
        }
    }
}

/// A device as the user writes it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(try_from = "String", into = "String")]
#[schemars(with = "DeviceSchema")]
pub enum DeviceChoice {
    #[default]
    Auto,
    Cpu,
    Cuda(usize),
}

/// Schema stand-in: the device string with its pattern.
#[derive(JsonSchema)]
#[allow(dead_code)]
struct DeviceSchema(#[schemars(regex(pattern = r"^(auto|cpu|cuda(:[0-9]+)?)$"))] String);

impl FromStr for DeviceChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("unknown device `{s}` (allowed: auto, cpu, cuda, cuda:N)");
        match s {
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda(0)),
            _ => match s.strip_prefix("cuda:") {
                Some(n) => n.parse().map(Self::Cuda).map_err(|_| bad()),
                None => Err(bad()),
            },
        }
    }
}

impl TryFrom<String> for DeviceChoice {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

impl From<DeviceChoice> for String {
    fn from(d: DeviceChoice) -> String {
        d.to_string()
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Cpu => f.write_str("cpu"),
            Self::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_strings_round_trip_and_bad_ones_list_the_choices() {
        for (text, dev) in [("auto", DeviceChoice::Auto), ("cpu", DeviceChoice::Cpu), ("cuda:2", DeviceChoice::Cuda(2))]
        {
            assert_eq!(text.parse::<DeviceChoice>().unwrap(), dev);
            assert_eq!(dev.to_string(), text);
        }
        assert_eq!("cuda".parse::<DeviceChoice>().unwrap(), DeviceChoice::Cuda(0));
        let err = "gpu".parse::<DeviceChoice>().unwrap_err();
        assert!(err.contains("allowed: auto, cpu, cuda, cuda:N"), "{err}");
        assert!("cuda:x".parse::<DeviceChoice>().is_err());
    }
}
