//! `Dataset`: training and validation (input, target) pairs in physical units, the normalization fitted on the
//! training split, and what produced them; saved as `.npy` + JSON so numpy users can open it.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::DataError;
use super::normalizer::Normalizer;
use super::npy;
use crate::spec::{Normalization, Target};
use crate::util::hash::{sha256_hex, write_atomic};

/// Bumped when the on-disk layout or the meaning of a dataset changes; part of every dataset key.
pub const DATASET_FORMAT: u32 = 1;

/// Row-major `rows × cols` f32 samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl Table {
    pub fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// The rows at `indices`, in that order.
    pub fn select(&self, indices: &[usize]) -> Table {
        let mut data = Vec::with_capacity(indices.len() * self.cols);
        for &i in indices {
            data.extend_from_slice(self.row(i));
        }
        Table { rows: indices.len(), cols: self.cols, data }
    }
}

/// One split: network inputs [x, u] and targets (Δx or x⁺), physical units.
#[derive(Debug, Clone, PartialEq)]
pub struct Split {
    pub inputs: Table,
    pub targets: Table,
}

/// Facts about a dataset that travel with it (and later with every model trained on it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetMeta {
    pub format: u32,
    pub key: String,
    pub plant: String,
    /// Where the data came from: `random`, `step`, `sine` or `file:<path>`.
    pub source: String,
    pub state_names: Vec<String>,
    pub input_names: Vec<String>,
    /// The model's step, s.
    pub dt: f64,
    pub target: Target,
    pub normalization: Normalization,
    /// Sequential data (a trajectory) is split in contiguous blocks; independent samples by shuffled rows.
    pub sequential: bool,
    pub train_rows: usize,
    pub validation_rows: usize,
    /// Recorded data: what became of each session (absent for simulated data).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub sessions: Vec<SessionReport>,
    /// Recorded data: the session of each held-out stretch, in `held_out.npy`'s order.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub held_out_sessions: Vec<String>,
}

/// What became of one recording, for `moldy data` and the dataset's manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionReport {
    pub name: String,
    pub file: String,
    /// Seconds the recording spans (first to last sample of any signal).
    pub recorded_seconds: f64,
    /// Seconds kept: the spans every signal covers without a gap.
    pub kept_seconds: f64,
    /// Even samples made.
    pub samples: usize,
    /// Unbroken stretches.
    pub segments: usize,
    /// What was dropped, and why.
    pub dropped: Vec<String>,
}

/// A held-out stretch of a recording at the model's step, for open-loop validation: from its first state and its
/// recorded commands the model predicts the rest.
#[derive(Debug, Clone, PartialEq)]
pub struct HeldOut {
    pub session: String,
    /// Time of the first sample, s after the session's first recorded sample.
    pub start: f64,
    /// (steps + 1) × states, row-major.
    pub states: Vec<f64>,
    /// (steps + 1) × inputs: the command recorded at each sample (the last one is never applied).
    pub commands: Vec<f64>,
}

/// The normalization statistics, stored as `normalization.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalizers {
    pub inputs: Normalizer,
    pub targets: Normalizer,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub meta: DatasetMeta,
    pub train: Split,
    pub validation: Split,
    pub normalizers: Normalizers,
    /// Recorded data: held-out stretches of the sessions at the model's step, for open-loop validation.
    pub held_out: Vec<HeldOut>,
}

/// `manifest.json`: the meta plus the sha256 of every file, checked when the dataset is loaded.
#[derive(Debug, Serialize, Deserialize)]
struct Manifest {
    meta: DatasetMeta,
    files: Vec<(String, String)>,
}

const FILES: [&str; 5] =
    ["train_inputs.npy", "train_targets.npy", "validation_inputs.npy", "validation_targets.npy", "normalization.json"];

/// Held-out stretches, when there are any: rows of (stretch, time, states…, inputs…) in f64.
const HELD_OUT: &str = "held_out.npy";

impl Dataset {
    /// Fits the normalizers on the training split.
    pub fn new(meta: DatasetMeta, train: Split, validation: Split) -> Self {
        let normalizers = Normalizers {
            inputs: Normalizer::fit(meta.normalization, &train.inputs.data, train.inputs.cols),
            targets: Normalizer::fit(meta.normalization, &train.targets.data, train.targets.cols),
        };
        Self { meta, train, validation, normalizers, held_out: Vec::new() }
    }

    pub fn state_dim(&self) -> usize {
        self.meta.state_names.len()
    }

    pub fn input_dim(&self) -> usize {
        self.meta.input_names.len()
    }

    /// Writes the dataset into `dir` (created; must not exist yet) file by file, atomically each.
    pub fn save(&self, dir: &Path) -> Result<(), DataError> {
        let werr = |e: std::io::Error| DataError::Write { dir: dir.to_path_buf(), reason: e.to_string() };
        std::fs::create_dir_all(dir).map_err(werr)?;
        let contents: Vec<Vec<u8>> = vec![
            npy::encode_f32(self.train.inputs.rows, self.train.inputs.cols, &self.train.inputs.data),
            npy::encode_f32(self.train.targets.rows, self.train.targets.cols, &self.train.targets.data),
            npy::encode_f32(self.validation.inputs.rows, self.validation.inputs.cols, &self.validation.inputs.data),
            npy::encode_f32(self.validation.targets.rows, self.validation.targets.cols, &self.validation.targets.data),
            serde_json::to_vec_pretty(&self.normalizers).expect("normalizers serialize"),
        ];
        let mut files = Vec::new();
        let held_out = (!self.held_out.is_empty()).then(|| (HELD_OUT, self.held_out_npy()));
        for (name, bytes) in FILES.iter().zip(&contents).chain(held_out.iter().map(|(n, b)| (n, b))) {
            write_atomic(&dir.join(name), bytes).map_err(werr)?;
            files.push((name.to_string(), sha256_hex(bytes)));
        }
        let manifest = Manifest { meta: self.meta.clone(), files };
        // The manifest goes last: a directory without one is incomplete and is never loaded.
        write_atomic(&dir.join("manifest.json"), &serde_json::to_vec_pretty(&manifest).expect("manifest serializes"))
            .map_err(werr)
    }

    /// Loads a dataset saved by [`Dataset::save`], verifying every file's sha256.
    pub fn load(dir: &Path) -> Result<Self, DataError> {
        let corrupt = |reason: String| DataError::Corrupt { dir: dir.to_path_buf(), reason };
        let manifest_bytes =
            std::fs::read(dir.join("manifest.json")).map_err(|e| corrupt(format!("manifest.json: {e}")))?;
        let manifest: Manifest =
            serde_json::from_slice(&manifest_bytes).map_err(|e| corrupt(format!("manifest.json: {e}")))?;
        if manifest.meta.format != DATASET_FORMAT {
            return Err(corrupt(format!("format {} is not this moldy's {DATASET_FORMAT}", manifest.meta.format)));
        }
        let mut blobs = Vec::new();
        for name in FILES {
            let bytes = std::fs::read(dir.join(name)).map_err(|e| corrupt(format!("{name}: {e}")))?;
            let recorded = manifest.files.iter().find(|(n, _)| n == name).map(|(_, h)| h.as_str());
            let actual = sha256_hex(&bytes);
            if recorded != Some(actual.as_str()) {
                return Err(corrupt(format!("{name}: sha256 {actual} does not match the recorded {recorded:?}")));
            }
            blobs.push(bytes);
        }
        let table = |i: usize| -> Result<Table, DataError> {
            let a = npy::decode(&blobs[i]).map_err(|e| corrupt(format!("{}: {e}", FILES[i])))?;
            Ok(Table { rows: a.rows, cols: a.cols, data: a.data.into_iter().map(|v| v as f32).collect() })
        };
        let normalizers: Normalizers =
            serde_json::from_slice(&blobs[4]).map_err(|e| corrupt(format!("normalization.json: {e}")))?;
        let held_out = match manifest.files.iter().find(|(n, _)| n == HELD_OUT) {
            None => Vec::new(),
            Some((_, recorded)) => {
                let bytes = std::fs::read(dir.join(HELD_OUT)).map_err(|e| corrupt(format!("{HELD_OUT}: {e}")))?;
                if sha256_hex(&bytes) != *recorded {
                    return Err(corrupt(format!("{HELD_OUT}: sha256 does not match the recorded {recorded}")));
                }
                let a = npy::decode(&bytes).map_err(|e| corrupt(format!("{HELD_OUT}: {e}")))?;
                held_out_from(&a, &manifest.meta).map_err(|e| corrupt(format!("{HELD_OUT}: {e}")))?
            }
        };
        Ok(Self {
            train: Split { inputs: table(0)?, targets: table(1)? },
            validation: Split { inputs: table(2)?, targets: table(3)? },
            meta: manifest.meta,
            normalizers,
            held_out,
        })
    }

    /// The held-out stretches as one array: (stretch, time, states…, inputs…) per sample.
    fn held_out_npy(&self) -> Vec<u8> {
        let (nx, nu) = (self.state_dim(), self.input_dim());
        let cols = 2 + nx + nu;
        let mut data = Vec::new();
        for (k, h) in self.held_out.iter().enumerate() {
            for j in 0..h.states.len() / nx {
                data.push(k as f64);
                data.push(h.start + j as f64 * self.meta.dt);
                data.extend_from_slice(&h.states[j * nx..(j + 1) * nx]);
                data.extend_from_slice(&h.commands[j * nu..(j + 1) * nu]);
            }
        }
        npy::encode_f64(data.len() / cols, cols, &data)
    }
}

/// The held-out stretches of a `held_out.npy` array.
fn held_out_from(a: &npy::NpyArray, meta: &DatasetMeta) -> Result<Vec<HeldOut>, String> {
    let (nx, nu) = (meta.state_names.len(), meta.input_names.len());
    if a.cols != 2 + nx + nu {
        return Err(format!("{} columns, expected {}", a.cols, 2 + nx + nu));
    }
    let mut out: Vec<HeldOut> = Vec::new();
    for row in a.data.chunks(a.cols) {
        let k = row[0] as usize;
        if k == out.len() {
            let session = meta.held_out_sessions.get(k).cloned().ok_or("more stretches than sessions named")?;
            out.push(HeldOut { session, start: row[1], states: Vec::new(), commands: Vec::new() });
        } else if k + 1 != out.len() {
            return Err(format!("stretch {k} out of order"));
        }
        let h = out.last_mut().expect("pushed above");
        h.states.extend_from_slice(&row[2..2 + nx]);
        h.commands.extend_from_slice(&row[2 + nx..]);
    }
    Ok(out)
}

/// The directory of the dataset with `key` under a results directory.
pub fn dataset_dir(results: &Path, key: &str) -> PathBuf {
    results.join("datasets").join(key)
}
