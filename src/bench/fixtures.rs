//! What the training and control rows train and control: random grub datasets and grub models of the paper's shapes.

use crate::plant::{Grub, Plant};
use crate::util::rng::Rng;

/// `samples` random grub transitions at 100 Hz, split 80/20 and max-normalized, all draws from `Rng::new(seed)`.
pub(super) fn random_grub_dataset(samples: usize, key: &str, seed: u64) -> crate::data::Dataset {
    let plant = Grub::default();
    let spec = crate::spec::SimulateSpec {
        generator: Default::default(),
        samples,
        dt: 0.01,
        substeps: 1,
        target: Default::default(),
        normalization: Default::default(),
        validation_fraction: 0.2,
    };
    let mut rng = Rng::new(seed);
    let t = crate::data::simulate(&plant, &spec, &mut rng);
    let meta = crate::data::DatasetMeta {
        format: crate::data::DATASET_FORMAT,
        key: key.into(),
        plant: "grub".into(),
        source: "random".into(),
        state_names: plant.states().iter().map(|s| s.name.to_string()).collect(),
        input_names: plant.inputs().iter().map(|s| s.name.to_string()).collect(),
        dt: 0.01,
        target: Default::default(),
        normalization: Default::default(),
        sequential: false,
        train_rows: 0,
        validation_rows: 0,
        sessions: Vec::new(),
        held_out_sessions: Vec::new(),
    };
    t.into_dataset(meta, 0.2, &mut rng)
}

/// A grub model of the paper's controlled shape (12 → 1024 → 8 ReLU, Δx, max-normalized), trained for `epochs`
/// so that its weights and normalization are realistic.
pub(super) fn bench_grub_model(epochs: usize) -> crate::model::LearnedModel {
    use crate::spec::{LossMetric, TrainSpec};
    grub_model(&TrainSpec { hidden_nodes: 1024, loss: LossMetric::SmoothL1, epochs, ..Default::default() })
}

/// A grub model trained with `train` on random grub data.
pub(super) fn grub_model(train: &crate::spec::TrainSpec) -> crate::model::LearnedModel {
    use crate::model::{LearnedModel, ModelCard, CHECKPOINT_FORMAT};
    let plant = Grub::default();
    let dataset = random_grub_dataset(30_000, "bench-nempc", 3);
    let trained =
        crate::model::train(&dataset, train, &[1], tch::Device::Cpu, &mut |_| Vec::new()).expect("bench training runs");
    let b = plant.bounds();
    let card = ModelCard {
        format: CHECKPOINT_FORMAT.into(),
        sizes: trained.network.sizes.clone(),
        activation: train.activation,
        dropout: 0.0,
        target: dataset.meta.target,
        dt: 0.01,
        plant: "grub".into(),
        state_names: dataset.meta.state_names.clone(),
        input_names: dataset.meta.input_names.clone(),
        normalizers: dataset.normalizers.clone(),
        x_min: b.x_min.clone(),
        x_max: b.x_max.clone(),
        u_min: b.u_min.clone(),
        u_max: b.u_max.clone(),
        seed: 1,
        best_epoch: trained.members[0].best_epoch,
        best_val_loss: trained.members[0].best_val_loss,
        dataset_key: "bench-nempc".into(),
        spec_hash: String::new(),
        moldy_version: String::new(),
        state_units: vec![],
        input_units: vec![],
        wraps: vec![],
    };
    LearnedModel::new(trained.network, vec![card]).expect("bench model builds")
}
