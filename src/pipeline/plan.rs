//! `Plan`: a checked spec resolved against this machine (device, workers, threads, results directory) and
//! expanded into the stages that will run.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::spec::{DeviceChoice, ExperimentSpec, SpecErrors, SpecSource};

/// The stages of a study, in the order data flows through them (the order of the derived `Ord`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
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

impl FromStr for StageKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|k| k.to_string() == s).ok_or_else(|| {
            let names: Vec<String> = Self::ALL.iter().map(ToString::to_string).collect();
            format!("unknown stage `{s}` (allowed: {})", names.join(", "))
        })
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
    /// The device as chosen (`--device` or `resources.device`), which Slurm workers resolve on their own node.
    pub device_choice: DeviceChoice,
    /// Parallel jobs.
    pub workers: usize,
    /// libtorch intra-op threads per worker (workers × threads ≤ cores).
    pub threads: usize,
    pub results_dir: PathBuf,
    /// The results database: `results_dir/moldy.sqlite` unless `--db` names another file.
    pub database: PathBuf,
    /// Relative data paths in the spec are resolved against this directory (the spec file's).
    pub spec_dir: PathBuf,
    pub stages: Vec<StageKind>,
    /// The earliest stage `--force` names: its jobs and those of every later stage are redone even when done,
    /// since their keys depend on what the earlier ones produce.
    pub force_from: Option<StageKind>,
}

impl Plan {
    /// Resolves `spec` on this machine; `device` (from `--device`) overrides `resources.device`.
    pub fn new(
        spec: ExperimentSpec,
        source: &SpecSource,
        device: Option<DeviceChoice>,
        results_dir: PathBuf,
    ) -> Result<Self, crate::Error> {
        let device_choice = device.unwrap_or(spec.resources.device);
        let device = crate::pipeline::device::resolve(device_choice)?;
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let (workers, threads) = match &spec.resources.executor {
            // The coordinator's threads wait on Slurm jobs, one each; what it computes itself (the dataset, the
            // baselines, the figures) runs on one thread.
            crate::spec::ExecutorSpec::Slurm(s) => (s.max_jobs.max(1), 1),
            crate::spec::ExecutorSpec::Local(_) => {
                split_cores(cores, spec.resources.workers, spec.resources.threads)
                    .map_err(|(field, message)| SpecErrors::from(source.error_at(field, message)))?
            }
        };
        let spec_dir = source.file().parent().map_or_else(|| PathBuf::from("."), PathBuf::from);
        Ok(Self {
            spec,
            device,
            device_choice,
            workers,
            threads,
            database: results_dir.join(crate::store::Store::FILE_NAME),
            results_dir,
            spec_dir,
            stages: StageKind::ALL.to_vec(),
            force_from: None,
        })
    }

    /// The plan with its database at `file` (`--db`) instead of in the results directory.
    pub fn with_database(mut self, file: Option<PathBuf>) -> Self {
        if let Some(file) = file {
            self.database = file;
        }
        self
    }

    /// The plan with the jobs of `stages` (`--force`), and of every stage after the earliest of them, redone.
    pub fn forcing(mut self, stages: &[StageKind]) -> Self {
        self.force_from = stages.iter().min().copied();
        self
    }

    /// Whether done jobs of `stage` are redone in this run.
    pub fn redoes(&self, stage: StageKind) -> bool {
        self.force_from.is_some_and(|first| first <= stage)
    }
}

/// Refuses a results path that exists and is not a directory (the user's input at fault), writing nothing.
pub fn check_results_dir(dir: &Path) -> Result<(), crate::Error> {
    if dir.exists() && !dir.is_dir() {
        return Err(crate::Error::ResultsDir {
            dir: dir.to_path_buf(),
            reason: "it exists and is not a directory; name a directory with --results".into(),
        });
    }
    Ok(())
}

/// Creates the results directory `dir`: a path that is a file, or one the user may not create, is bad input;
/// any other failure (a full disk, an I/O error) is a failed run.
pub fn create_results_dir(dir: &Path) -> Result<(), crate::Error> {
    check_results_dir(dir)?;
    std::fs::create_dir_all(dir).map_err(|e| {
        if crate::util::hash::path_at_fault(&e) {
            crate::Error::ResultsDir { dir: dir.to_path_buf(), reason: format!("cannot create it: {e}") }
        } else {
            crate::Error::Io { action: "create results directory", path: dir.to_path_buf(), source: e }
        }
    })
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
    fn stages_parse_by_name_and_forcing_one_forces_the_later_ones() {
        for kind in StageKind::ALL {
            assert_eq!(kind.to_string().parse::<StageKind>().unwrap(), kind);
        }
        let err = "training".parse::<StageKind>().unwrap_err();
        assert_eq!(err, "unknown stage `training` (allowed: dataset, tune, train, validate, control, figures)");
        let source = SpecSource::from_text(
            std::path::Path::new("t.yaml"),
            "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n".into(),
        );
        let plan = |stages: &[StageKind]| {
            Plan::new(source.load().unwrap(), &source, Some(DeviceChoice::Cpu), "out".into()).unwrap().forcing(stages)
        };
        assert!(StageKind::ALL.iter().all(|&s| !plan(&[]).redoes(s)));
        let control = plan(&[StageKind::Figures, StageKind::Control]);
        assert_eq!(control.force_from, Some(StageKind::Control));
        assert!(!control.redoes(StageKind::Validate) && control.redoes(StageKind::Control));
        assert!(control.redoes(StageKind::Figures));
        let train = plan(&[StageKind::Train]);
        assert!(!train.redoes(StageKind::Tune) && train.redoes(StageKind::Validate));
    }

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
