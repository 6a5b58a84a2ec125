//! Trains one configuration for all its seeds as one ensemble, saves each seed's best checkpoint, and runs the
//! open-loop validation on every model: the work of `moldy train` and of the study's train jobs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::data::{held_commands, Prepared};
use crate::hash::content_key;
use crate::model::{
    open_loop, save_checkpoint, train, EpochReport, LearnedModel, MemberEnd, MemberResult, ModelCard, Trained,
    CHECKPOINT_FORMAT,
};
use crate::rng::Rng;
use crate::spec::{DataSpec, ExperimentSpec, TrainSpec};

/// One seed's outcome.
#[derive(Debug, Clone)]
pub struct SeedOutcome {
    pub index: usize,
    pub seed: u64,
    pub best_epoch: Option<usize>,
    pub best_val_loss: f64,
    pub end: MemberEnd,
    pub checkpoint: PathBuf,
    pub curve: Vec<crate::model::EpochRecord>,
    /// The open-loop validation (None when the data has no simulator to compare with).
    pub open_loop: Option<OpenLoopOutcome>,
}

/// One model's open-loop validation: IAE per state and total, and the rollout beside the truth for the figures.
#[derive(Debug, Clone)]
pub struct OpenLoopOutcome {
    pub iae: Vec<f64>,
    pub total: f64,
    /// Named `open_loop_prediction`; columns `time` then the state names.
    pub prediction: crate::store::TrajectoryTable,
    /// Named `open_loop_truth`; same columns.
    pub truth: crate::store::TrajectoryTable,
}

#[derive(Debug)]
pub struct TrainingReport {
    pub dir: PathBuf,
    pub seeds: Vec<SeedOutcome>,
    pub epochs: usize,
    pub seconds: f64,
    pub note: Option<String>,
}

/// The ground truth of an open-loop check: held random commands (steps × nu) and the plant's states under them
/// ((steps + 1) × nx, from its default state), from RNG stream `stream` of the experiment seed.
pub struct OpenLoopTruth {
    pub commands: Vec<f64>,
    pub states: Vec<f64>,
    pub nx: usize,
}

/// The open-loop truth of `spec`'s `validate:` settings; None when the data is recorded (no simulator to ask).
pub fn open_loop_truth(spec: &ExperimentSpec, plant: &dyn crate::plant::Plant, stream: u64) -> Option<OpenLoopTruth> {
    let DataSpec::Simulate(s) = &spec.data else { return None };
    let mut rng = Rng::new(spec.seed).fork(stream);
    let v = &spec.validate;
    let truth = held_commands(plant, v.steps, s.dt, s.substeps, (v.hold_min, v.hold_max), &mut rng);
    let mut states = truth.x.clone();
    states.extend_from_slice(&truth.x_next[truth.x_next.len() - truth.nx..]);
    Some(OpenLoopTruth { commands: truth.u, states, nx: truth.nx })
}

/// The seed of member `index` of a configuration, derived from the experiment seed.
pub fn member_seed(experiment_seed: u64, index: usize) -> u64 {
    // 63 bits, so the seed reads the same in SQLite (signed 64-bit integers).
    Rng::new(experiment_seed).fork(crate::rng::streams::MEMBERS + index as u64).next_u64() >> 1
}

#[derive(Serialize)]
struct ModelsKey<'a> {
    format: &'a str,
    dataset: &'a str,
    train: &'a TrainSpec,
    seeds: &'a [u64],
}

/// Trains `train` on the prepared dataset and writes `seed-NN.safetensors` under `results/models/<key>/`.
/// `observer` sees every epoch (as `model::train`'s does); a member it stops means the training was abandoned
/// (Ctrl-C): nothing is written and the result is `Error::Interrupted`.
pub fn train_configuration(
    spec: &ExperimentSpec,
    prepared: &Prepared,
    train_spec: &TrainSpec,
    results: &Path,
    device: tch::Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<TrainingReport, crate::Error> {
    let seeds: Vec<u64> = (0..train_spec.seeds).map(|k| member_seed(spec.seed, k)).collect();
    let key = content_key(&ModelsKey {
        format: CHECKPOINT_FORMAT,
        dataset: &prepared.dataset.meta.key,
        train: train_spec,
        seeds: &seeds,
    });
    let dir = results.join("models").join(&key);
    let started = Instant::now();
    let trained = train(&prepared.dataset, train_spec, &seeds, device, observer)?;
    if trained.members.iter().any(|m| matches!(m.end, MemberEnd::Stopped { .. })) {
        return Err(crate::Error::Interrupted);
    }
    let seconds = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&dir).map_err(|source| crate::Error::Io { action: "create", path: dir.clone(), source })?;
    let plant = spec.plant.build();
    let cards = cards(spec, prepared, train_spec, &trained, plant.as_ref());
    let mut outcomes = Vec::new();
    for (k, (m, card)) in trained.members.iter().zip(&cards).enumerate() {
        let path = dir.join(format!("seed-{k:02}.safetensors"));
        save_checkpoint(&path, &trained.network, k, card)?;
        outcomes.push(SeedOutcome {
            index: k,
            seed: m.seed,
            best_epoch: m.best_epoch,
            best_val_loss: m.best_val_loss,
            end: m.end.clone(),
            checkpoint: path,
            curve: m.curve.clone(),
            open_loop: None,
        });
    }
    Ok(TrainingReport { dir, seeds: outcomes, epochs: train_spec.epochs, seconds, note: None })
}

impl TrainingReport {
    /// Validates every seed's checkpoint open-loop (`validate_checkpoints`) and keeps the results with the seeds.
    pub fn validate(&mut self, spec: &ExperimentSpec, device: tch::Device) -> Result<(), crate::Error> {
        let paths: Vec<PathBuf> = self.seeds.iter().map(|o| o.checkpoint.clone()).collect();
        match validate_checkpoints(spec, &paths, device)? {
            Some(results) => {
                for (o, r) in self.seeds.iter_mut().zip(results) {
                    o.open_loop = Some(r);
                }
            }
            None => self.note = Some(NO_OPEN_LOOP_TRUTH.to_string()),
        }
        Ok(())
    }
}

/// Why models learned from recorded data get no open-loop validation.
pub const NO_OPEN_LOOP_TRUTH: &str =
    "open-loop validation of models learned from recorded data is not built yet (there is no simulator to compare with)";

/// The open-loop validation (paper Fig. 8) of each checkpoint, all rolled out together under the spec's `validate:`
/// commands; None when the data is recorded. Each prediction is named `open_loop_prediction`.
pub fn validate_checkpoints(
    spec: &ExperimentSpec,
    checkpoints: &[PathBuf],
    device: tch::Device,
) -> Result<Option<Vec<OpenLoopOutcome>>, crate::Error> {
    let DataSpec::Simulate(s) = &spec.data else { return Ok(None) };
    if checkpoints.is_empty() {
        return Ok(Some(Vec::new()));
    }
    let plant = spec.plant.build();
    let truth =
        open_loop_truth(spec, plant.as_ref(), crate::rng::streams::VALIDATE).expect("simulated data has a truth");
    let states = &truth.states;
    let model = LearnedModel::load(checkpoints, device)?;
    let ol = open_loop(&model, &states[..truth.nx], &truth.commands, states);
    let mut columns = vec!["time".to_string()];
    columns.extend(model.cards[0].state_names.iter().cloned());
    let with_time = |rows: &mut dyn Iterator<Item = Vec<f32>>| -> Vec<f32> {
        rows.enumerate().flat_map(|(t, r)| std::iter::once((t as f64 * s.dt) as f32).chain(r)).collect()
    };
    let truth_rows = with_time(&mut states.chunks(truth.nx).map(|r| r.iter().map(|&v| v as f32).collect()));
    let trajectory = |name: &str, data: Vec<f32>| crate::store::TrajectoryTable {
        name: name.to_string(),
        columns: columns.clone(),
        data,
    };
    Ok(Some(
        (0..checkpoints.len())
            .map(|k| OpenLoopOutcome {
                iae: ol.iae[k].clone(),
                total: ol.total[k],
                prediction: trajectory(
                    "open_loop_prediction",
                    with_time(&mut ol.rollouts[k].chunks(truth.nx).map(<[f32]>::to_vec)),
                ),
                truth: trajectory("open_loop_truth", truth_rows.clone()),
            })
            .collect(),
    ))
}

fn cards(
    spec: &ExperimentSpec,
    prepared: &Prepared,
    t: &TrainSpec,
    trained: &Trained,
    plant: &dyn crate::plant::Plant,
) -> Vec<ModelCard> {
    let sizes = &trained.network.sizes;
    trained.members.iter().map(|m| card(spec, prepared, t, sizes, m, plant)).collect()
}

/// The metadata of one trained member.
pub fn card(
    spec: &ExperimentSpec,
    prepared: &Prepared,
    t: &TrainSpec,
    sizes: &[usize],
    m: &MemberResult,
    plant: &dyn crate::plant::Plant,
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
        x_min: plant.bounds().x_min.clone(),
        x_max: plant.bounds().x_max.clone(),
        u_min: plant.bounds().u_min.clone(),
        u_max: plant.bounds().u_max.clone(),
        seed: m.seed,
        best_epoch: m.best_epoch,
        best_val_loss: m.best_val_loss,
        dataset_key: meta.key.clone(),
        spec_hash: content_key(spec),
        moldy_version: env!("CARGO_PKG_VERSION").to_string(),
    }
}

impl TrainingReport {
    pub fn render(&self) -> String {
        let mut s = format!(
            "trained {} seeds × {} epochs in {:.1} s ({:.3} s per epoch for the ensemble); checkpoints in {}\n",
            self.seeds.len(),
            self.epochs,
            self.seconds,
            self.seconds / self.epochs.max(1) as f64,
            self.dir.display()
        );
        let _ =
            writeln!(s, "{:>4} {:>10} {:>14} {:>16}  state", "seed", "best epoch", "best val loss", "open-loop IAE");
        for o in &self.seeds {
            let state = match &o.end {
                MemberEnd::Finished => "ok".to_string(),
                MemberEnd::Diverged { epoch, reason } => format!("diverged at epoch {epoch}: {reason}"),
                MemberEnd::Stopped { epoch } => format!("stopped at epoch {epoch}"),
            };
            let epoch = o.best_epoch.map_or("-".to_string(), |e| e.to_string());
            let iae = o.open_loop.as_ref().map_or("-".to_string(), |v| format!("{:.3}", v.total));
            let _ = writeln!(s, "{:>4} {:>10} {:>14.6e} {:>16}  {state}", o.index, epoch, o.best_val_loss, iae);
        }
        if let Some(n) = &self.note {
            let _ = writeln!(s, "note: {n}");
        }
        s
    }
}
