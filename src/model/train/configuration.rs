//! One configuration of an experiment trained: every seed of its `train` section (each derived from the experiment
//! seed) as one ensemble, from scratch or from the models fine-tuning starts from, with each member's model card.
//! Where the checkpoints go and what is recorded of them is the caller's.

use std::path::PathBuf;

use super::fine_tune::fine_tuning_start;
use super::outcome::{EpochReport, MemberResult, Trained};
use super::request::Training;
use crate::data::Prepared;
use crate::model::card::ModelCard;
use crate::model::checkpoint::CHECKPOINT_FORMAT;
use crate::model::error::ModelError;
use crate::plant::Robot;
use crate::spec::{ExperimentSpec, TrainSpec};
use crate::util::hash::content_key;
use crate::util::rng::Rng;

/// The seed of member `index` of a configuration, derived from the experiment seed.
pub fn member_seed(experiment_seed: u64, index: usize) -> u64 {
    // 63 bits, so the seed reads the same in SQLite (signed 64-bit integers).
    Rng::new(experiment_seed).fork(crate::util::rng::streams::MEMBERS + index as u64).next_u64() >> 1
}

/// A configuration of `spec`: its `train` section, trained on `prepared`.
#[derive(Clone, Copy)]
pub struct ConfigurationTraining<'a> {
    pub spec: &'a ExperimentSpec,
    pub prepared: &'a Prepared,
    pub train: &'a TrainSpec,
}

impl ConfigurationTraining<'_> {
    /// One seed per member: `train.seeds` of them.
    pub fn seeds(&self) -> Vec<u64> {
        (0..self.train.seeds).map(|k| member_seed(self.spec.seed, k)).collect()
    }

    /// Trains one member per seed of `seeds`, from member k (cycling) of the checkpoints `start` when it names any,
    /// and returns the ensemble with each member's card. `observer` sees every epoch, as `Training::run`'s does.
    pub fn train(
        &self,
        seeds: &[u64],
        start: &[PathBuf],
        device: tch::Device,
        observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
    ) -> Result<(Trained, Vec<ModelCard>), ModelError> {
        let tuned;
        let (trained, prepared) = if start.is_empty() {
            (Training::new(&self.prepared.dataset, self.train, seeds, device).run(observer)?, self.prepared)
        } else {
            let (network, with_theirs) = fine_tuning_start(self.prepared, start)?;
            tuned = with_theirs;
            let training = Training::new(&tuned.dataset, self.train, seeds, device).start_from(&network);
            (training.run(observer)?, &tuned)
        };
        let plant = self.spec.plant.robot();
        let sizes = &trained.network.sizes;
        let cards =
            trained.members.iter().map(|m| member_card(self.spec, prepared, self.train, sizes, m, &plant)).collect();
        Ok((trained, cards))
    }
}

/// The metadata of one trained member.
pub fn member_card(
    spec: &ExperimentSpec,
    prepared: &Prepared,
    t: &TrainSpec,
    sizes: &[usize],
    m: &MemberResult,
    plant: &Robot,
) -> ModelCard {
    let meta = &prepared.dataset.meta;
    ModelCard {
        format: CHECKPOINT_FORMAT.to_string(),
        sizes: sizes.to_vec(),
        activation: t.activation,
        dropout: t.dropout,
        target: meta.target,
        dt: meta.dt,
        plant: meta.plant.clone(),
        state_names: meta.state_names.clone(),
        input_names: meta.input_names.clone(),
        normalizers: prepared.dataset.normalizers.clone(),
        x_min: plant.bounds.x_min.clone(),
        x_max: plant.bounds.x_max.clone(),
        u_min: plant.bounds.u_min.clone(),
        u_max: plant.bounds.u_max.clone(),
        seed: m.seed,
        best_epoch: m.best_epoch,
        best_val_loss: m.best_val_loss,
        dataset_key: meta.key.clone(),
        spec_hash: content_key(&spec.computed()),
        moldy_version: env!("CARGO_PKG_VERSION").to_string(),
        state_units: plant.states.iter().map(|s| s.unit.clone()).collect(),
        input_units: plant.inputs.iter().map(|s| s.unit.clone()).collect(),
        wraps: plant.wraps.clone(),
    }
}
