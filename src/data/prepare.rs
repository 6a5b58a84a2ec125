//! The dataset stage: build the spec's dataset, or reuse the cached one with the same content key.

use std::path::{Path, PathBuf};

use serde::Serialize;

use super::dataset::{dataset_dir, Dataset, DatasetMeta, DATASET_FORMAT};
use super::error::DataError;
use super::generator::simulate;
use super::import::{transitions, Recording};
use crate::hash::{content_key, sha256_hex};
use crate::plant::Plant;
use crate::rng::Rng;
use crate::spec::{DataSpec, ExperimentSpec, GeneratorSpec, PlantSpec};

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
    /// Sizes, provenance and coverage of the bounds, for `moldy data`.
    pub fn summary(&self, plant: &dyn Plant) -> String {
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
            if m.sequential { "contiguous blocks" } else { "shuffled rows" },
            m.state_names.len() + m.input_names.len(),
            m.state_names.len(),
            m.input_names.len(),
            m.state_names.len()
        );
        let b = plant.bounds();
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
}

/// The file a `source: file` spec names, relative to the spec's directory.
pub fn data_file(spec: &ExperimentSpec, spec_dir: &Path) -> Option<PathBuf> {
    match &spec.data {
        DataSpec::File(f) => Some(spec_dir.join(&f.path)),
        DataSpec::Simulate(_) => None,
    }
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
    let plant = spec.plant.build();
    let recording = match (&spec.data, data_file(spec, spec_dir)) {
        (DataSpec::File(f), Some(path)) => Some(Recording::read(&path, f.columns.as_deref())?),
        _ => None,
    };
    let file_sha256 = match data_file(spec, spec_dir) {
        Some(path) => Some(sha256_hex(
            &std::fs::read(&path).map_err(|e| DataError::Read { file: path.clone(), reason: e.to_string() })?,
        )),
        None => None,
    };
    let key = content_key(&DatasetKey {
        format: DATASET_FORMAT,
        plant: &spec.plant,
        data: &spec.data,
        seed: spec.seed,
        file_sha256,
    });
    let dir = dataset_dir(results, &key);
    let mut rebuilt_because = None;
    if !rebuild && dir.join("manifest.json").exists() {
        match Dataset::load(&dir) {
            Ok(dataset) => return Ok(Prepared { dataset, dir, reused: true, rebuilt_because: None }),
            Err(e) => rebuilt_because = Some(e.to_string()),
        }
    }
    let dataset = build(spec, plant.as_ref(), recording.as_ref(), &key)?;
    let tmp = dir.with_file_name(format!(".{key}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    dataset.save(&tmp)?;
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::rename(&tmp, &dir).map_err(|e| DataError::Write { dir: dir.clone(), reason: e.to_string() })?;
    Ok(Prepared { dataset, dir, reused: false, rebuilt_because })
}

fn build(
    spec: &ExperimentSpec,
    plant: &dyn Plant,
    recording: Option<&Recording>,
    key: &str,
) -> Result<Dataset, DataError> {
    let mut rng = Rng::new(spec.seed).fork(crate::rng::streams::DATASET);
    let names = |signals: &[crate::plant::Signal]| signals.iter().map(|s| s.name.to_string()).collect::<Vec<_>>();
    let (transitions, dt, source, target, normalization, fraction) = match (&spec.data, recording) {
        (DataSpec::Simulate(s), _) => {
            let source = match s.generator {
                GeneratorSpec::Random(_) => "random",
                GeneratorSpec::Step(_) => "step",
                GeneratorSpec::Sine(_) => "sine",
            };
            (simulate(plant, s, &mut rng), s.dt, source.to_string(), s.target, s.normalization, s.validation_fraction)
        }
        (DataSpec::File(f), Some(rec)) => {
            let t = transitions(rec, f, plant.state_dim(), plant.input_dim())?;
            (
                t,
                f.period * f.stride as f64,
                format!("file:{}", f.path),
                f.target,
                f.normalization,
                f.validation_fraction,
            )
        }
        (DataSpec::File(f), None) => {
            return Err(DataError::Generate { what: f.path.clone(), reason: "the recording was not read".into() })
        }
    };
    if let Some(bad) = transitions.x_next.iter().position(|v| !v.is_finite()) {
        return Err(DataError::Generate {
            what: format!("simulate {}", plant.name()),
            reason: format!("sample {} left the finite numbers (a diverging simulation)", bad / plant.state_dim()),
        });
    }
    let meta = DatasetMeta {
        format: DATASET_FORMAT,
        key: key.to_string(),
        plant: plant.name().to_string(),
        source,
        state_names: names(plant.states()),
        input_names: names(plant.inputs()),
        dt,
        target,
        normalization,
        sequential: transitions.sequential,
        train_rows: 0,
        validation_rows: 0,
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
