//! `Plan`: a checked spec resolved against this machine (device, workers, threads, results directory) and
//! expanded into the stages that will run.

use std::fmt;
use std::path::PathBuf;

use crate::spec::{DeviceChoice, ExperimentSpec, SpecErrors, SpecSource};

/// The stages of a study, in the order data flows through them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    Dataset,
    Tune,
    Train,
    Validate,
    Control,
    Figures,
}

impl StageKind {
    pub const ALL: [StageKind; 6] =
        [Self::Dataset, Self::Tune, Self::Train, Self::Validate, Self::Control, Self::Figures];

    /// Whether this build of moldy can run the stage; the rest are reported as not built, never faked.
    pub fn is_built(self) -> bool {
        true
    }
}

impl fmt::Display for StageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(match self {
            Self::Dataset => "dataset",
            Self::Tune => "tune",
            Self::Train => "train",
            Self::Validate => "validate",
            Self::Control => "control",
            Self::Figures => "figures",
        })
    }
}

/// Everything a run needs, resolved.
#[derive(Debug)]
pub struct Plan {
    pub spec: ExperimentSpec,
    pub device: tch::Device,
    /// Parallel jobs.
    pub workers: usize,
    /// libtorch intra-op threads per worker (workers × threads ≤ cores).
    pub threads: usize,
    pub results_dir: PathBuf,
    /// Relative data paths in the spec are resolved against this directory (the spec file's).
    pub spec_dir: PathBuf,
    pub stages: Vec<StageKind>,
}

impl Plan {
    /// Resolves `spec` on this machine; `device` (from `--device`) overrides `resources.device`.
    pub fn new(
        spec: ExperimentSpec,
        source: &SpecSource,
        device: Option<DeviceChoice>,
        results_dir: PathBuf,
    ) -> Result<Self, crate::Error> {
        let device = crate::device::resolve(device.unwrap_or(spec.resources.device))?;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (workers, threads) = split_cores(cores, spec.resources.workers, spec.resources.threads)
            .map_err(|(field, message)| SpecErrors::from(source.error_at(field, message)))?;
        let spec_dir = source.file().parent().map_or_else(|| PathBuf::from("."), PathBuf::from);
        Ok(Self { spec, device, workers, threads, results_dir, spec_dir, stages: StageKind::ALL.to_vec() })
    }
}

/// Workers and threads per worker for `cores`, filling in zeros (= automatic); refuses oversubscription, which makes
/// small libtorch ops many times slower.
fn split_cores(cores: usize, workers: usize, threads: usize) -> Result<(usize, usize), (&'static str, String)> {
    let workers = if workers == 0 { cores.checked_div(threads).map_or(cores, |w| w.max(1)) } else { workers };
    let threads = if threads == 0 { (cores / workers).max(1) } else { threads };
    if workers * threads > cores && !(workers == 1 && threads == 1) {
        let field = if threads > 1 { "resources.threads" } else { "resources.workers" };
        return Err((
            field,
            format!(
                "{workers} workers × {threads} threads exceeds the {cores} cores of this machine (set 0 for automatic)"
            ),
        ));
    }
    Ok((workers, threads))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cores_are_split_without_oversubscription() {
        assert_eq!(split_cores(8, 0, 0).unwrap(), (8, 1));
        assert_eq!(split_cores(8, 2, 0).unwrap(), (2, 4));
        assert_eq!(split_cores(8, 0, 4).unwrap(), (2, 4));
        assert_eq!(split_cores(2, 0, 3).unwrap_err().0, "resources.threads");
        assert_eq!(split_cores(1, 0, 0).unwrap(), (1, 1));
        let (field, msg) = split_cores(2, 2, 2).unwrap_err();
        assert_eq!(field, "resources.threads");
        assert!(msg.contains("exceeds the 2 cores"), "{msg}");
        assert_eq!(split_cores(2, 3, 0).unwrap_err().0, "resources.workers");
    }
}
