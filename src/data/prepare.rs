//! The dataset stage: build the spec's dataset, or reuse the cached one with the same content key.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::dataset::{dataset_dir, Dataset, DatasetMeta, DATASET_FORMAT};
use super::error::DataError;
use super::generator::simulate;
use super::import::{transitions, Recording};
use crate::plant::Robot;
use crate::spec::{DataSpec, ExperimentSpec, GeneratorSpec, PlantSpec};
use crate::util::hash::{content_key, sha256_file};
use crate::util::rng::Rng;

/// What the dataset stage produced.
#[derive(Debug)]
pub struct Prepared {
    pub dataset: Dataset,
    pub dir: PathBuf,
    pub reused: bool,
    /// Set when a cached copy was found broken and rebuilt.
    pub rebuilt_because: Option<String>,
}

impl Prepared {
    /// Sizes, provenance, what became of each recorded session, and coverage of the bounds, for `moldy data`.
    pub fn summary(&self, plant: &Robot) -> String {
        let m = &self.dataset.meta;
        let how = if self.reused { "reused" } else { "built" };
        let mut s = format!("dataset {} ({how}) at {}\n", m.key, self.dir.display());
        if let Some(why) = &self.rebuilt_because {
            s += &format!("  the cached copy was broken and rebuilt: {why}\n");
        }
        s += &format!(
            "  plant {}, source {}, dt {} s, target {}, normalization {}\n",
            m.plant,
            m.source,
            m.dt,
            serde_json::to_value(m.target).map(|v| v.as_str().unwrap_or("").to_string()).unwrap_or_default(),
            serde_json::to_value(m.normalization).map(|v| v.as_str().unwrap_or("").to_string()).unwrap_or_default(),
        );
        s += &format!(
            "  rows: {} train, {} validation ({}); inputs {} (x {} + u {}), targets {}\n",
            m.train_rows,
            m.validation_rows,
            if !m.sessions.is_empty() && m.sessions.len() > 1 {
                "whole sessions"
            } else if m.sequential {
                "contiguous blocks"
            } else {
                "shuffled rows"
            },
            m.state_names.len() + m.input_names.len(),
            m.state_names.len(),
            m.input_names.len(),
            m.state_names.len()
        );
        for r in &m.sessions {
            s += &format!(
                "  session {}: {:.2} s of {:.2} s kept in {} stretch(es), {} samples ({})\n",
                r.name, r.kept_seconds, r.recorded_seconds, r.segments, r.samples, r.file
            );
            for d in &r.dropped {
                s += &format!("    dropped: {d}\n");
            }
        }
        if !self.dataset.held_out.is_empty() {
            let steps: usize =
                self.dataset.held_out.iter().map(|h| h.states.len() / m.state_names.len().max(1) - 1).sum();
            s += &format!(
                "  open-loop validation on {} held-out stretch(es) of {}, {steps} steps in all\n",
                self.dataset.held_out.len(),
                {
                    let mut v = m.held_out_sessions.clone();
                    v.dedup();
                    v.join(", ")
                }
            );
        }
        let b = &plant.bounds;
        let names: Vec<String> = m.state_names.iter().chain(&m.input_names).cloned().collect();
        let lo: Vec<f64> = b.x_min.iter().chain(&b.u_min).copied().collect();
        let hi: Vec<f64> = b.x_max.iter().chain(&b.u_max).copied().collect();
        s += "coverage of the plant's bounds by the training inputs (bins of 1/20 of each range visited):\n";
        s += &super::coverage::render(&super::coverage::coverage(&self.dataset.train.inputs, &names, &lo, &hi));
        s
    }
}

/// Exactly what a dataset depends on.
#[derive(Serialize)]
struct DatasetKey<'a> {
    format: u32,
    plant: &'a PlantSpec,
    data: &'a DataSpec,
    seed: u64,
    /// The recorded file's sha256, so an edited recording is a new dataset.
    file_sha256: Option<String>,
    /// Each recording's file name and sha256.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    recordings: Vec<(String, String)>,
}

/// The file a `source: file` spec names, relative to the spec's directory.
pub fn data_file(spec: &ExperimentSpec, spec_dir: &Path) -> Option<PathBuf> {
    match &spec.data {
        DataSpec::File(f) => Some(spec_dir.join(&f.path)),
        DataSpec::Simulate(_) | DataSpec::Recordings(_) => None,
    }
}

/// Every file's name and sha256, in the order read.
fn fingerprints(files: &[PathBuf]) -> Result<Vec<(String, String)>, DataError> {
    files
        .iter()
        .map(|f| {
            let sha256 = sha256_file(f).map_err(|e| DataError::Read { file: f.clone(), reason: e.to_string() })?;
            Ok((f.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(), sha256))
        })
        .collect()
}

/// Builds or reuses the dataset of `spec` under `results`.
pub fn prepare(spec: &ExperimentSpec, spec_dir: &Path, results: &Path) -> Result<Prepared, DataError> {
    prepare_with(spec, spec_dir, results, false)
}

/// `prepare`, building the dataset again over a good cached copy when `rebuild` (`moldy run --force dataset`).
pub fn prepare_with(
    spec: &ExperimentSpec,
    spec_dir: &Path,
    results: &Path,
    rebuild: bool,
) -> Result<Prepared, DataError> {
    prepare_dataset(spec, spec_dir, results, rebuild)?.save()
}

/// A dataset found in the cache, or built in memory and not yet saved: what a run learns of its data (and of bad
/// input in it) before it writes anything.
#[derive(Debug)]
pub enum Pending {
    Cached(Prepared),
    Built { dataset: Dataset, dir: PathBuf, rebuilt_because: Option<String> },
}

impl Pending {
    pub fn dataset(&self) -> &Dataset {
        match self {
            Pending::Cached(p) => &p.dataset,
            Pending::Built { dataset, .. } => dataset,
        }
    }

    /// Saves a built dataset into its directory (atomically: a half-written one is never loaded).
    pub fn save(self) -> Result<Prepared, DataError> {
        let (dataset, dir, rebuilt_because) = match self {
            Pending::Cached(p) => return Ok(p),
            Pending::Built { dataset, dir, rebuilt_because } => (dataset, dir, rebuilt_because),
        };
        let key = &dataset.meta.key;
        let tmp = dir.with_file_name(format!(".{key}.tmp-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&tmp);
        dataset.save(&tmp)?;
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::rename(&tmp, &dir).map_err(|e| DataError::Write { dir: dir.clone(), reason: e.to_string() })?;
        Ok(Prepared { dataset, dir, reused: false, rebuilt_because })
    }
}

/// The dataset of `spec`: the cached one with its content key under `results` (unless `rebuild`), else built in
/// memory; nothing is written.
pub fn prepare_dataset(
    spec: &ExperimentSpec,
    spec_dir: &Path,
    results: &Path,
    rebuild: bool,
) -> Result<Pending, DataError> {
    let plant = spec.plant.robot();
    let recording = match (&spec.data, data_file(spec, spec_dir)) {
        (DataSpec::File(f), Some(path)) => Some(Recording::read(&path, f.columns.as_deref())?),
        _ => None,
    };
    let file_sha256 = match data_file(spec, spec_dir) {
        Some(path) => {
            Some(sha256_file(&path).map_err(|e| DataError::Read { file: path.clone(), reason: e.to_string() })?)
        }
        None => None,
    };
    let recordings = match &spec.data {
        DataSpec::Recordings(r) => fingerprints(&super::sessions::recording_files(r, spec_dir)?)?,
        _ => Vec::new(),
    };
    let key = content_key(&DatasetKey {
        format: DATASET_FORMAT,
        plant: &spec.plant,
        data: &spec.data,
        seed: spec.seed,
        file_sha256,
        recordings,
    });
    let dir = dataset_dir(results, &key);
    let mut rebuilt_because = None;
    if !rebuild && dir.join("manifest.json").exists() {
        match Dataset::load(&dir) {
            Ok(dataset) => return Ok(Pending::Cached(Prepared { dataset, dir, reused: true, rebuilt_because: None })),
            Err(e) => rebuilt_because = Some(e.to_string()),
        }
    }
    let dataset = build(spec, &plant, spec_dir, recording.as_ref(), &key)?;
    Ok(Pending::Built { dataset, dir, rebuilt_because })
}

fn build(
    spec: &ExperimentSpec,
    plant: &Robot,
    spec_dir: &Path,
    recording: Option<&Recording>,
    key: &str,
) -> Result<Dataset, DataError> {
    let mut rng = Rng::new(spec.seed).fork(crate::util::rng::streams::DATASET);
    let meta = |source: String, dt: f64, target, normalization| DatasetMeta {
        format: DATASET_FORMAT,
        key: key.to_string(),
        plant: plant.name.clone(),
        source,
        state_names: plant.state_names(),
        input_names: plant.input_names(),
        dt,
        target,
        normalization,
        sequential: true,
        train_rows: 0,
        validation_rows: 0,
        sessions: Vec::new(),
        held_out_sessions: Vec::new(),
    };
    let (transitions, meta, fraction) = match (&spec.data, recording) {
        (DataSpec::Simulate(s), _) => {
            let source = match s.generator {
                GeneratorSpec::Random(_) => "random",
                GeneratorSpec::Step(_) => "step",
                GeneratorSpec::Sine(_) => "sine",
            };
            let simulator = spec.plant.simulator().ok_or_else(|| DataError::Generate {
                what: "data.source: simulate".into(),
                reason: spec.plant.no_simulator().unwrap_or_default(),
            })?;
            let t = simulate(simulator.as_ref(), s, &mut rng);
            if let Some(bad) = t.x_next.iter().position(|v| !v.is_finite()) {
                return Err(DataError::Generate {
                    what: format!("simulate {}", plant.name),
                    reason: format!(
                        "sample {} left the finite numbers (a diverging simulation)",
                        bad / plant.state_dim()
                    ),
                });
            }
            (t, meta(source.to_string(), s.dt, s.target, s.normalization), s.validation_fraction)
        }
        (DataSpec::File(f), Some(rec)) => {
            let t = transitions(rec, f, plant.state_dim(), plant.input_dim())?;
            let m = meta(format!("file:{}", f.path), f.period * f.stride as f64, f.target, f.normalization);
            (t, m, f.validation_fraction)
        }
        (DataSpec::File(f), None) => {
            return Err(DataError::Generate { what: f.path.clone(), reason: "the recording was not read".into() })
        }
        (DataSpec::Recordings(r), _) => {
            let sessions = super::sessions::read_sessions(r, plant, spec_dir)?;
            let split = super::sessions::split_sessions(&sessions, r, plant, &mut rng)?;
            let names: Vec<&str> = sessions.iter().map(|s| s.name.as_str()).collect();
            let mut m =
                meta(format!("recordings:{}", names.join(",")), r.period * r.stride as f64, r.target, r.normalization);
            m.sessions = sessions.into_iter().map(|s| s.report).collect();
            m.held_out_sessions = split.held_out.iter().map(|h| h.session.clone()).collect();
            let mut dataset = split.transitions.into_split_dataset(m, &split.train, &split.validation);
            dataset.held_out = split.held_out;
            return Ok(dataset);
        }
    };
    Ok(transitions.into_dataset(meta, fraction, &mut rng))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::SpecSource;
    use crate::test_dir::TempDir;

    fn spec(text: &str) -> ExperimentSpec {
        SpecSource::from_text(Path::new("t.yaml"), text.to_string()).load().unwrap()
    }

    const PENDULUM: &str = "name: t\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 400, dt: 0.02}\n";

    #[test]
    fn same_spec_is_bit_identical_and_cached_then_a_change_rebuilds() {
        let tmp = TempDir::new("prepare-cache");
        let results = tmp.0.clone();
        let s = spec(PENDULUM);
        let first = prepare(&s, Path::new("."), &results).unwrap();
        assert!(!first.reused);
        assert_eq!((first.dataset.meta.train_rows, first.dataset.meta.validation_rows), (320, 80));
        let again = prepare(&s, Path::new("."), &results).unwrap();
        assert!(again.reused);
        assert_eq!(again.dataset, first.dataset);
        // Rebuilt on request over the good copy: the same, in the same place.
        let rebuilt = prepare_with(&s, Path::new("."), &results, true).unwrap();
        assert!(!rebuilt.reused && rebuilt.rebuilt_because.is_none());
        assert_eq!((&rebuilt.dataset, &rebuilt.dir), (&first.dataset, &first.dir));
        // Built afresh elsewhere: bit-identical.
        let elsewhere = TempDir::new("prepare-cache2");
        let other = prepare(&s, Path::new("."), &elsewhere.0).unwrap();
        assert_eq!(other.dataset, first.dataset);
        let changed = prepare(&spec(&PENDULUM.replace("400", "500")), Path::new("."), &results).unwrap();
        assert!(!changed.reused);
        assert_ne!(changed.dir, first.dir);
        // The normalization was fitted on the training rows only: max |column| of the training inputs.
        let n = &first.dataset.normalizers.inputs;
        let train = &first.dataset.train.inputs;
        let max0 = (0..train.rows).map(|r| train.row(r)[0].abs() as f64).fold(0.0, f64::max);
        assert_eq!(n.scale[0], max0);
    }

    #[test]
    fn a_corrupt_cache_is_detected_and_rebuilt() {
        let tmp = TempDir::new("prepare-corrupt");
        let results = tmp.0.clone();
        let s = spec(PENDULUM);
        let first = prepare(&s, Path::new("."), &results).unwrap();
        let file = first.dir.join("train_targets.npy");
        let mut bytes = std::fs::read(&file).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x55;
        std::fs::write(&file, bytes).unwrap();
        assert!(Dataset::load(&first.dir).unwrap_err().to_string().contains("sha256"));
        let again = prepare(&s, Path::new("."), &results).unwrap();
        assert!(!again.reused);
        assert!(again.rebuilt_because.unwrap().contains("train_targets.npy"));
        assert_eq!(again.dataset, first.dataset);
    }
}
