//! The train and validate jobs around `model::ConfigurationTraining`: the models' content key and directory, each
//! seed's best checkpoint saved there, the report, the models fine-tuning starts from (found on disk or in the
//! results database), and the open-loop validation of every model (whose trajectories are the store's tables):
//! the work of `moldy train` and of the study's train and validate jobs.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::data::{held_commands, Prepared};
use crate::model::{
    check_start, open_loop, save_checkpoint, ConfigurationTraining, EpochReport, LearnedModel, MemberEnd,
    CHECKPOINT_FORMAT,
};
/// Re-exported where the stages, the objective and the dry run have always found them.
pub use crate::model::{member_card as card, member_seed};
use crate::pipeline::error::PipelineError;
use crate::spec::{DataSpec, ExperimentSpec, TrainSpec};
use crate::util::hash::content_key;
use crate::util::rng::Rng;

/// One seed's outcome.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct OpenLoopOutcome {
    pub iae: Vec<f64>,
    pub total: f64,
    /// Named `open_loop_prediction`; columns `time` then the state names.
    pub prediction: crate::store::TrajectoryTable,
    /// Named `open_loop_truth`; same columns.
    pub truth: crate::store::TrajectoryTable,
}

#[derive(Debug, serde::Serialize, serde::Deserialize)]
pub struct TrainingReport {
    pub dir: PathBuf,
    pub seeds: Vec<SeedOutcome>,
    pub epochs: usize,
    pub seconds: f64,
    pub note: Option<String>,
    /// What trained the models (`model::TrainingPath`'s words, e.g. `avx2 kernel`, `libtorch`); absent from the
    /// result file of a worker older than the column.
    #[serde(default)]
    pub path: Option<String>,
}

/// The ground truth of an open-loop check: held random commands (steps × nu) and the plant's states under them
/// ((steps + 1) × nx, from its default state), from RNG stream `stream` of the experiment seed.
pub struct OpenLoopTruth {
    pub commands: Vec<f64>,
    pub states: Vec<f64>,
    pub nx: usize,
}

/// The open-loop truth of `spec`'s `validate:` settings; None when the data is recorded (no simulator to ask).
pub fn open_loop_truth(spec: &ExperimentSpec, stream: u64) -> Option<OpenLoopTruth> {
    let DataSpec::Simulate(s) = &spec.data else { return None };
    let plant = spec.plant.simulator()?;
    let plant = plant.as_ref();
    let mut rng = Rng::new(spec.seed).fork(stream);
    let v = &spec.validate;
    let truth = held_commands(plant, v.steps, s.dt, s.substeps, (v.hold_min, v.hold_max), &mut rng);
    let mut states = truth.x.clone();
    states.extend_from_slice(&truth.x_next[truth.x_next.len() - truth.nx..]);
    Some(OpenLoopTruth { commands: truth.u, states, nx: truth.nx })
}

#[derive(Serialize)]
struct ModelsKey<'a> {
    format: &'a str,
    dataset: &'a str,
    train: &'a TrainSpec,
    seeds: &'a [u64],
    /// The sha256 of each checkpoint fine-tuning starts from.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    start: Vec<String>,
}

/// The models fine-tuning starts from (`train.start_from`), resolved and checked once per run: their files and the
/// sha256 of each, which the jobs that train from them depend on. Empty without `start_from`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Start {
    pub files: Vec<PathBuf>,
    pub sha256: Vec<String>,
}

/// The checkpoints `train.start_from` names: a file, every `.safetensors` of a directory (sorted), or the models of an
/// experiment's configuration in the results database `database` (its ok models, in seed order).
fn start_checkpoints(train: &TrainSpec, spec_dir: &Path, database: &Path) -> Result<Vec<PathBuf>, crate::Error> {
    let Some(start) = &train.start_from else { return Ok(Vec::new()) };
    if let Some(p) = &start.checkpoint {
        return Ok(crate::model::start_files(&spec_dir.join(p))?);
    }
    let experiment = start.experiment.as_deref().unwrap_or_default();
    let level = start.level.as_deref().unwrap_or_default();
    let source = match start.source.unwrap_or(crate::spec::Source::Uniform) {
        crate::spec::Source::Tuned => crate::store::HparamSource::Tuned,
        crate::spec::Source::Uniform => crate::store::HparamSource::Uniform,
    };
    if !database.exists() {
        let (experiment, db) = (experiment.to_string(), database.to_path_buf());
        return Err(PipelineError::StartNoDatabase { experiment, db }.into());
    }
    let store = crate::store::Store::open_read_only(database)?;
    let paths = store.checkpoints_of(experiment, level, source)?;
    if paths.is_empty() {
        let (experiment, level, db) = (experiment.to_string(), level.to_string(), database.to_path_buf());
        return Err(PipelineError::StartNoModels { experiment, level, source_kind: source, db }.into());
    }
    Ok(paths.into_iter().map(PathBuf::from).collect())
}

/// The checkpoints `train.start_from` names, checked against the dataset and the `train` section before anything is
/// written: every refusal is bad input.
pub fn check_start_from(
    train: &TrainSpec,
    spec_dir: &Path,
    database: &Path,
    meta: &crate::data::DatasetMeta,
) -> Result<Start, crate::Error> {
    let files = start_checkpoints(train, spec_dir, database)?;
    let mut sha256 = Vec::with_capacity(files.len());
    for file in &files {
        let (card, _) = crate::model::open_checkpoint(file, &meta.into())?;
        check_start(&card, file, meta, Some(train))?;
        sha256.push(crate::util::hash::sha256_file(file).map_err(|source| crate::Error::Io {
            action: "read",
            path: file.clone(),
            source,
        })?);
    }
    Ok(Start { files, sha256 })
}

/// Trains `train` on the prepared dataset (`model::ConfigurationTraining::train`) and writes `seed-NN.safetensors`
/// under `results/models/<key>/`. `observer` sees every epoch (as `model::Training::run`'s does); a member it stops
/// means the training was abandoned (Ctrl-C): nothing is written and the result is `Error::Interrupted`.
pub fn train_configuration(
    spec: &ExperimentSpec,
    prepared: &Prepared,
    train_spec: &TrainSpec,
    results: &Path,
    start: &Start,
    device: tch::Device,
    observer: &mut dyn FnMut(&EpochReport) -> Vec<bool>,
) -> Result<TrainingReport, crate::Error> {
    let configuration = ConfigurationTraining { spec, prepared, train: train_spec };
    let seeds = configuration.seeds();
    let key = content_key(&ModelsKey {
        format: CHECKPOINT_FORMAT,
        dataset: &prepared.dataset.meta.key,
        train: train_spec,
        seeds: &seeds,
        start: start.sha256.clone(),
    });
    let dir = results.join("models").join(&key);
    let started = Instant::now();
    let (trained, cards) = configuration.train(&seeds, &start.files, device, observer)?;
    if trained.members.iter().any(|m| matches!(m.end, MemberEnd::Stopped { .. })) {
        return Err(crate::Error::Interrupted);
    }
    let seconds = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&dir).map_err(|source| crate::Error::Io { action: "create", path: dir.clone(), source })?;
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
    let path = Some(trained.path.to_string());
    Ok(TrainingReport { dir, seeds: outcomes, epochs: train_spec.epochs, seconds, note: None, path })
}

impl TrainingReport {
    /// Validates every seed's checkpoint open-loop (`validate_checkpoints`) and keeps the results with the seeds.
    pub fn validate(
        &mut self,
        spec: &ExperimentSpec,
        dataset: &crate::data::Dataset,
        device: tch::Device,
    ) -> Result<(), crate::Error> {
        let paths: Vec<PathBuf> = self.seeds.iter().map(|o| o.checkpoint.clone()).collect();
        match validate_checkpoints(spec, dataset, &paths, device)? {
            Some(results) => {
                for (o, r) in self.seeds.iter_mut().zip(results) {
                    o.open_loop = Some(r);
                }
            }
            None => self.note = Some(nothing_validated(spec, dataset)),
        }
        Ok(())
    }
}

/// The steps of an open-loop validation: the spec's `validate.steps` on the simulator, or every step of the held-out
/// stretches of recordings (the store tells validations of different settings apart by it).
pub fn open_loop_steps(spec: &ExperimentSpec, dataset: &crate::data::Dataset) -> usize {
    match &spec.data {
        DataSpec::Recordings(_) => {
            dataset.held_out.iter().map(|h| h.states.len() / dataset.state_dim().max(1) - 1).sum()
        }
        _ => spec.validate.steps,
    }
}

/// Whether the data has a truth to validate models open-loop against: a simulator, or held-out recordings.
pub fn has_open_loop_truth(spec: &ExperimentSpec, dataset: &crate::data::Dataset) -> bool {
    matches!(spec.data, DataSpec::Simulate(_)) || !dataset.held_out.is_empty()
}

/// Why models learned from a single recorded file get no open-loop validation.
pub const NO_OPEN_LOOP_TRUTH: &str =
    "no open-loop validation for `data.source: file` (no simulator and no held-out session; `data.source: \
     recordings` validates on held-out sessions)";

/// Why no model was validated open-loop, naming the spec's real data source: a single recorded file has nothing to
/// compare with, nor have recordings that held out no stretch, nor a robot without a simulator; otherwise the truth
/// was there and no configuration trained a model to compare with it (every training failed or was stopped).
pub fn nothing_validated(spec: &ExperimentSpec, dataset: &crate::data::Dataset) -> String {
    let source = match &spec.data {
        DataSpec::Simulate(_) => "simulate",
        DataSpec::File(_) => return NO_OPEN_LOOP_TRUTH.to_string(),
        DataSpec::Recordings(_) => "recordings",
    };
    let why = match (&spec.data, spec.plant.no_simulator()) {
        (DataSpec::Simulate(_), Some(no_simulator)) => no_simulator,
        (DataSpec::Recordings(_), _) if dataset.held_out.is_empty() => {
            "the split held out no stretch of a session to compare with".to_string()
        }
        _ => "no configuration trained a model to validate".to_string(),
    };
    format!("no open-loop validation for `data.source: {source}`: {why}")
}

/// The open-loop validation (paper Fig. 8) of each checkpoint: all rolled out together under the spec's `validate:`
/// commands on the simulator, or from the first state of every held-out stretch of the recordings under its recorded
/// commands (IAE summed over the stretches; the figure shows the longest). None for `data.source: file`. Each
/// prediction is named `open_loop_prediction`.
pub fn validate_checkpoints(
    spec: &ExperimentSpec,
    dataset: &crate::data::Dataset,
    checkpoints: &[PathBuf],
    device: tch::Device,
) -> Result<Option<Vec<OpenLoopOutcome>>, crate::Error> {
    let (truth, dt, start) = match &spec.data {
        DataSpec::Simulate(s) => (open_loop_truth(spec, crate::util::rng::streams::VALIDATE), s.dt, 0.0),
        DataSpec::Recordings(_) if !dataset.held_out.is_empty() => (None, dataset.meta.dt, 0.0),
        _ => return Ok(None),
    };
    if checkpoints.is_empty() {
        return Ok(Some(Vec::new()));
    }
    let model = LearnedModel::load(checkpoints, device, &(&dataset.meta).into())?;
    let nx = model.state_dim;
    // (x0, commands, states) of each stretch checked, and which one the figure draws.
    type Stretch<'a> = (&'a [f64], Vec<f64>, &'a [f64]);
    let (stretches, shown, start): (Vec<Stretch>, usize, f64) = match &truth {
        Some(t) => (vec![(&t.states[..nx], t.commands.clone(), &t.states[..])], 0, start),
        None => {
            let nu = model.input_dim;
            let h = &dataset.held_out;
            let longest = (0..h.len()).max_by_key(|&k| h[k].states.len()).unwrap_or(0);
            let list = h
                .iter()
                .map(|h| {
                    let steps = h.states.len() / nx - 1;
                    (&h.states[..nx], h.commands[..steps * nu].to_vec(), &h.states[..])
                })
                .collect();
            (list, longest, h[longest].start)
        }
    };
    let runs: Vec<crate::model::OpenLoop> =
        stretches.iter().map(|(x0, commands, states)| open_loop(&model, x0, commands, states)).collect();
    let ol = &runs[shown];
    let states = stretches[shown].2;
    let mut columns = vec!["time".to_string()];
    columns.extend(model.cards[0].state_names.iter().cloned());
    let with_time = |rows: &mut dyn Iterator<Item = Vec<f32>>| -> Vec<f32> {
        rows.enumerate().flat_map(|(t, r)| std::iter::once((start + t as f64 * dt) as f32).chain(r)).collect()
    };
    let truth_rows = with_time(&mut states.chunks(nx).map(|r| r.iter().map(|&v| v as f32).collect()));
    let trajectory = |name: &str, data: Vec<f32>| crate::store::TrajectoryTable {
        name: name.to_string(),
        columns: columns.clone(),
        data,
    };
    Ok(Some(
        (0..checkpoints.len())
            .map(|k| {
                let iae: Vec<f64> = (0..nx).map(|i| runs.iter().map(|r| r.iae[k][i]).sum()).collect();
                OpenLoopOutcome {
                    total: iae.iter().sum(),
                    iae,
                    prediction: trajectory(
                        "open_loop_prediction",
                        with_time(&mut ol.rollouts[k].chunks(nx).map(<[f32]>::to_vec)),
                    ),
                    truth: trajectory("open_loop_truth", truth_rows.clone()),
                }
            })
            .collect(),
    ))
}

impl TrainingReport {
    pub fn render(&self) -> String {
        let on = self.path.as_ref().map_or(String::new(), |p| format!(" ({p})"));
        let mut s = format!(
            "trained {} seeds × {} epochs{on} in {:.1} s ({:.3} s per epoch for the ensemble); checkpoints in {}\n",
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::{Dataset, HeldOut};
    use crate::model::{ModelCard, Network};
    use crate::spec::{Activation, Normalization, SpecSource, Target};
    use tch::{Device, Kind, Tensor};

    /// A checkpoint of the known model x⁺ = x + (0.5, −0.25): a network whose weights are zero and whose output
    /// bias is that Δx (no normalization).
    fn drift_checkpoint(dir: &Path) -> PathBuf {
        let zeros = |s: &[i64]| Tensor::zeros(s, (Kind::Float, Device::Cpu));
        let w = vec![zeros(&[1, 3, 4]), zeros(&[1, 4, 2])];
        let b = vec![zeros(&[1, 1, 4]), Tensor::from_slice(&[0.5f32, -0.25]).view([1, 1, 2])];
        let net = Network::from_tensors(vec![3, 4, 2], Activation::Relu, 0.0, w, b);
        let card = ModelCard {
            dt: 0.1,
            plant: "probe".into(),
            state_names: vec!["a".into(), "b".into()],
            input_names: vec!["c".into()],
            x_min: vec![-1e6; 2],
            x_max: vec![1e6; 2],
            ..ModelCard::for_test(&[3, 4, 2])
        };
        let path = dir.join("drift.safetensors");
        crate::model::save_checkpoint(&path, &net, 0, &card).unwrap();
        path
    }

    #[test]
    fn held_out_recordings_are_predicted_open_loop_from_their_first_state() {
        let dir = crate::test_dir::TempDir::new("recorded-open-loop");
        let checkpoint = drift_checkpoint(&dir.0);
        let spec = SpecSource::from_text(
            Path::new("t.yaml"),
            "name: t\nplant: {kind: robot, name: probe, states: [{name: a, min: -100, max: 100}, {name: b, min: -100, \
             max: 100}], inputs: [{name: c, min: -1, max: 1}]}\ndata: {source: recordings, files: [x.csv], period: 0.1}\n"
                .into(),
        )
        .load()
        .unwrap();
        // Two held-out stretches: one the model's own motion (error 0), one drifting twice as fast, whose error at
        // step k is k·(0.5, 0.25): Σ_{k=0}^{4} k = 10, so IAE (5, 2.5).
        let own: Vec<f64> = (0..=3).flat_map(|k| [1.0 + 0.5 * k as f64, -0.25 * k as f64]).collect();
        let fast: Vec<f64> = (0..=4).flat_map(|k| [1.0 * k as f64, -0.5 * k as f64]).collect();
        let stretch = |session: &str, start: f64, states: Vec<f64>| HeldOut {
            session: session.into(),
            start,
            commands: vec![0.0; states.len() / 2],
            states,
        };
        let mut dataset = empty_dataset();
        dataset.held_out = vec![stretch("s1", 0.0, own), stretch("s2", 3.0, fast)];
        let outcome = validate_checkpoints(&spec, &dataset, &[checkpoint], Device::Cpu).unwrap().unwrap();
        assert_eq!(outcome.len(), 1);
        assert!(
            (outcome[0].iae[0] - 5.0).abs() < 1e-6 && (outcome[0].iae[1] - 2.5).abs() < 1e-6,
            "{:?}",
            outcome[0].iae
        );
        assert!((outcome[0].total - 7.5).abs() < 1e-6);
        assert_eq!(open_loop_steps(&spec, &dataset), 3 + 4);
        // The figure's stretch is the longest, at its own times: 3.0, 3.1, … 3.4 s.
        let truth = &outcome[0].truth;
        assert_eq!(truth.columns, ["time", "a", "b"]);
        let times: Vec<f32> = truth.data.chunks(3).map(|r| r[0]).collect();
        assert_eq!(times.len(), 5);
        assert!((times[4] - 3.4).abs() < 1e-5, "{times:?}");
        let predicted: Vec<f32> = outcome[0].prediction.data.chunks(3).map(|r| r[1]).collect();
        assert_eq!(predicted, [0.0, 0.5, 1.0, 1.5, 2.0]);
    }

    #[test]
    fn the_reason_nothing_was_validated_names_the_real_data_source() {
        let load = |plant: &str, data: &str| {
            SpecSource::from_text(Path::new("t.yaml"), format!("name: t\nplant: {plant}\ndata: {data}\n"))
                .load()
                .unwrap()
        };
        let robot = "{kind: robot, name: probe, states: [{name: a, min: -100, max: 100}, {name: b, min: -100, max: \
                     100}], inputs: [{name: c, min: -1, max: 1}]}";
        let pendulum = "{kind: pendulum}";
        let simulate = "{source: simulate, samples: 100}";
        let recordings = "{source: recordings, files: [x.csv], period: 0.1}";
        let file = "{source: file, path: x.csv, period: 0.05, states: [theta, omega], inputs: [tau]}";
        let none_held = empty_dataset();
        let mut held = empty_dataset();
        held.held_out =
            vec![HeldOut { session: "s1".into(), start: 0.0, states: vec![0.0; 4], commands: vec![0.0; 2] }];
        let cases = [
            // The case: a simulated study whose trainings all failed or were stopped.
            (load(pendulum, simulate), &none_held, "simulate", "no configuration trained a model to validate"),
            (
                load(robot, simulate),
                &none_held,
                "simulate",
                "the robot `probe` is declared by its signals and has no simulator",
            ),
            (load(robot, recordings), &held, "recordings", "no configuration trained a model to validate"),
            (load(robot, recordings), &none_held, "recordings", "the split held out no stretch of a session"),
            (load(pendulum, file), &held, "file", "no simulator and no held-out session"),
        ];
        for (spec, dataset, source, why) in cases {
            let message = nothing_validated(&spec, dataset);
            assert!(message.contains(why), "{source}: {message}");
            // The spec's own source, and only it, is the one the message is for.
            for named in ["simulate", "recordings", "file"] {
                let for_it = format!("no open-loop validation for `data.source: {named}`");
                assert_eq!(message.starts_with(&for_it), named == source, "{source}: {message}");
            }
        }
    }

    fn empty_dataset() -> Dataset {
        use crate::data::{DatasetMeta, Split, Table};
        let table = |cols| Table { rows: 0, cols, data: vec![] };
        let meta = DatasetMeta {
            format: crate::data::DATASET_FORMAT,
            key: "k".into(),
            plant: "probe".into(),
            source: "recordings:s1,s2".into(),
            state_names: vec!["a".into(), "b".into()],
            input_names: vec!["c".into()],
            dt: 0.1,
            target: Target::DeltaX,
            normalization: Normalization::None,
            sequential: true,
            train_rows: 0,
            validation_rows: 0,
            sessions: vec![],
            held_out_sessions: vec!["s1".into(), "s2".into()],
        };
        let split = || Split { inputs: table(3), targets: table(2) };
        Dataset::new(meta, split(), split())
    }
}
