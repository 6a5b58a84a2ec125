//! Resources section of the spec: the compute device and how much parallelism the run may use.

use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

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
