//! The start of fine-tuning (`train.start_from`): whether a trained model can start a training on a dataset (the same
//! signals, target and normalization method, and the training's layer sizes and activation), and the network and
//! scaling such a training starts from.

use std::path::{Path, PathBuf};

use crate::data::{DatasetMeta, Prepared};
use crate::model::card::ModelCard;
use crate::model::error::ModelError;
use crate::model::learned::LearnedModel;
use crate::model::network::{layer_sizes, Network};
use crate::spec::TrainSpec;

/// Whether the model of `card` (from `file`) can start a training on data of `meta`: the same signals, target and
/// normalization method, and, given `train`, its layer sizes and activation.
pub fn check_start(
    card: &ModelCard,
    file: &Path,
    meta: &DatasetMeta,
    train: Option<&TrainSpec>,
) -> Result<(), ModelError> {
    let refuse = |what: &'static str, theirs: String, ours: String| ModelError::StartMismatch {
        file: file.to_path_buf(),
        what,
        theirs,
        against: if what.starts_with("layer") || what == "activation" { "training" } else { "dataset" },
        ours,
    };
    if card.state_names != meta.state_names || card.input_names != meta.input_names {
        return Err(refuse(
            "the signals",
            format!("{:?} → {:?}", card.input_names, card.state_names),
            format!("{:?} → {:?}", meta.input_names, meta.state_names),
        ));
    }
    if card.target != meta.target {
        return Err(refuse("target", format!("{:?}", card.target), format!("{:?}", meta.target)));
    }
    if card.normalizers.inputs.method != meta.normalization {
        return Err(refuse(
            "normalization",
            format!("{:?}", card.normalizers.inputs.method),
            format!("{:?}", meta.normalization),
        ));
    }
    if let Some(t) = train {
        let (nx, nu) = (meta.state_names.len(), meta.input_names.len());
        let sizes = layer_sizes(nx + nu, t.hidden_nodes, t.extra_hidden_layers, nx);
        if card.sizes != sizes {
            return Err(refuse("layer sizes", format!("{:?}", card.sizes), format!("{sizes:?}")));
        }
        if card.activation != t.activation {
            return Err(refuse("activation", format!("{:?}", card.activation), format!("{:?}", t.activation)));
        }
    }
    Ok(())
}

/// The checkpoints `train.start_from.checkpoint` names (`path`, resolved against the spec's directory): the file, or
/// every `.safetensors` of the directory, sorted.
pub fn start_files(path: &Path) -> Result<Vec<PathBuf>, ModelError> {
    if path.is_dir() {
        let mut files: Vec<PathBuf> = std::fs::read_dir(path)
            .map_err(|cause| ModelError::StartUnreadable { path: path.to_path_buf(), cause })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(ModelError::StartEmpty { path: path.to_path_buf() });
        }
        return Ok(files);
    }
    if !path.is_file() {
        return Err(ModelError::StartMissing { path: path.to_path_buf() });
    }
    Ok(vec![path.to_path_buf()])
}

/// The start of fine-tuning from `checkpoints`, checked against the dataset: the same signals, target and
/// normalization method. The models keep their normalization statistics (the network was trained on that scaling),
/// so the dataset is returned with them in place of its own.
pub fn fine_tuning_start(prepared: &Prepared, checkpoints: &[PathBuf]) -> Result<(Network, Prepared), ModelError> {
    let model = LearnedModel::load(checkpoints, tch::Device::Cpu, &(&prepared.dataset.meta).into())?;
    let card = &model.cards[0];
    check_start(card, &checkpoints[0], &prepared.dataset.meta, None)?;
    let mut dataset = prepared.dataset.clone();
    dataset.normalizers = card.normalizers.clone();
    let prepared = Prepared { dataset, dir: prepared.dir.clone(), reused: prepared.reused, rebuilt_because: None };
    Ok((model.network, prepared))
}
