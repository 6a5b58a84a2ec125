//! Timings taken here, now, on in-memory data: a short training of a network shape on a slice of the spec's own
//! dataset (the trainer the pipeline runs), an open-loop rollout, a few NEMPC steps on the spec's plant, and a cut
//! of the PID baseline. Each is the median of repeated steps after the first (which allocates and warms up).

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::PathBuf;
use std::time::Instant;

use crate::data::{Dataset, Prepared, Split};
use crate::model::{EpochReport, LearnedModel, MemberResult, Network};
use crate::pipeline::work::control_task::{control_seed, planner_seeds, planner_trials, Task};
use crate::pipeline::work::{baselines, training};
use crate::spec::ControllerChoice;
use crate::spec::{ExperimentSpec, TrainSpec};

use super::recorded::median;
use super::shape::Shape;

/// A measured training sees this many batches per epoch: enough to time steps, not the spec's whole dataset.
const MEASURE_BATCHES: usize = 2;
/// Epochs of a measured training at most; the first is not timed (allocation, first-touch page faults).
const MEASURE_EPOCHS: usize = 4;
/// A measured training stops after its second epoch once it has taken this long.
const TRAIN_BUDGET_S: f64 = 0.4;
/// Trials in lock-step when NEMPC is measured (more are scaled from it).
pub(super) const MEASURE_TRIALS: usize = 4;
/// Control steps of a measured NEMPC trial at most, and the seconds after which it stops (3 steps at least).
const MEASURE_STEPS: usize = 8;
const NEMPC_BUDGET_S: f64 = 1.0;
/// The PID baseline is tuned and run on a cut of this many steps of the task, then scaled.
pub(super) const PID_STEPS: usize = 50;
/// Open-loop steps of the measured validation rollout at most.
const VALIDATE_STEPS: usize = 200;

/// A timed training: seconds per member-sample-epoch, and the trained network (for the control measurement).
pub(super) struct Timed {
    pub(super) per_unit: f64,
    network: Network,
    members: Vec<MemberResult>,
    train: TrainSpec,
    subset: Dataset,
}

/// The trainings timed so far, by shape and members, so that each is timed once.
pub(super) struct Trainings<'a> {
    dataset: &'a Dataset,
    device: tch::Device,
    timed: BTreeMap<(Shape, usize), Timed>,
}

impl<'a> Trainings<'a> {
    pub(super) fn new(dataset: &'a Dataset, device: tch::Device) -> Self {
        Self { dataset, device, timed: BTreeMap::new() }
    }

    /// Seconds per member-sample-epoch of `members` members of `shape` with `base`'s other options: timed the
    /// first time it is asked for.
    pub(super) fn per_unit(&mut self, shape: Shape, base: &TrainSpec, members: usize) -> Result<f64, crate::Error> {
        Ok(self.timed(shape, base, members)?.per_unit)
    }

    /// The timed training of `members` members of `shape`, timed the first time it is asked for.
    pub(super) fn timed(&mut self, shape: Shape, base: &TrainSpec, members: usize) -> Result<&Timed, crate::Error> {
        if !self.timed.contains_key(&(shape, members)) {
            let t = time_training(self.dataset, &shape.apply(base), members, self.device)?;
            self.timed.insert((shape, members), t);
        }
        Ok(&self.timed[&(shape, members)])
    }
}

/// `count` training rows of `dataset` (at least one, at most all) and a validation slice in the dataset's
/// proportion, with the whole dataset's normalization.
fn slice(dataset: &Dataset, count: usize) -> Dataset {
    let train_rows = dataset.train.inputs.rows;
    let n = count.clamp(1, train_rows.max(1)).min(train_rows);
    let ratio = dataset.validation.inputs.rows as f64 / train_rows.max(1) as f64;
    let v = ((n as f64 * ratio).round() as usize).max(1).min(dataset.validation.inputs.rows);
    let first = |split: &Split, rows: usize| {
        let ix: Vec<usize> = (0..rows).collect();
        Split { inputs: split.inputs.select(&ix), targets: split.targets.select(&ix) }
    };
    Dataset {
        meta: dataset.meta.clone(),
        train: first(&dataset.train, n),
        validation: first(&dataset.validation, v),
        normalizers: dataset.normalizers.clone(),
        held_out: Vec::new(),
    }
}

/// Trains `members` members of `train` on a slice of `dataset` with the trainer tuning and training use, and
/// returns the seconds per member-sample-epoch (validation included, in the dataset's proportion), the median of
/// the epochs after the first.
fn time_training(
    dataset: &Dataset,
    train: &TrainSpec,
    members: usize,
    device: tch::Device,
) -> Result<Timed, crate::Error> {
    let subset = slice(dataset, train.batch_size.max(1) * MEASURE_BATCHES);
    let spec = TrainSpec { epochs: MEASURE_EPOCHS, seeds: members, start_from: None, ..train.clone() };
    let seeds: Vec<u64> = (0..members).map(|k| training::member_seed(0, k)).collect();
    let rates = vec![spec.learning_rate; members];
    let started = Instant::now();
    // Per epoch: the seconds of every group of members that ran it, summed, and how many groups did.
    let mut epochs: Vec<(f64, usize)> = Vec::new();
    let trained = {
        let mut observer = |r: &EpochReport| {
            if let Some(record) = r.records.iter().flatten().next() {
                if epochs.len() <= r.epoch {
                    epochs.resize(r.epoch + 1, (0.0, 0));
                }
                epochs[r.epoch].0 += record.seconds;
                epochs[r.epoch].1 += 1;
            }
            let enough = r.epoch >= 1 && started.elapsed().as_secs_f64() > TRAIN_BUDGET_S;
            vec![enough; r.records.len()]
        };
        crate::model::Training::new(&subset, &spec, &seeds, device).learning_rates(&rates).run(&mut observer)?
    };
    let groups = epochs.iter().map(|e| e.1).max().unwrap_or(0);
    let whole: Vec<f64> = epochs.iter().filter(|e| e.1 == groups).map(|e| e.0).collect();
    let seconds = median(whole.get(1..).filter(|w| !w.is_empty()).unwrap_or(&whole)).unwrap_or(0.0);
    let per_unit = seconds / (subset.train.inputs.rows.max(1) * members) as f64;
    Ok(Timed { per_unit, network: trained.network, members: trained.members, train: spec, subset })
}

/// `copies` members of the timed network as a learned model (members repeat when it has fewer).
pub(super) fn learned_model(spec: &ExperimentSpec, t: &Timed, copies: usize) -> Result<LearnedModel, crate::Error> {
    let prepared = Prepared { dataset: t.subset.clone(), dir: PathBuf::new(), reused: false, rebuilt_because: None };
    let robot = spec.plant.robot();
    let each: Vec<usize> = (0..copies).map(|k| k % t.members.len().max(1)).collect();
    let network = t.network.select(&each);
    let cards = each
        .iter()
        .map(|&k| training::card(spec, &prepared, &t.train, &network.sizes, &t.members[k], &robot))
        .collect();
    Ok(LearnedModel::new(network, cards)?)
}

/// Seconds per model-step of an open-loop rollout of the timed network's members.
pub(super) fn time_validation(spec: &ExperimentSpec, t: &Timed) -> Result<f64, crate::Error> {
    let members = t.members.len().max(1);
    let model = learned_model(spec, t, members)?;
    let (nx, nu) = (model.state_dim, model.input_dim);
    let steps = spec.validate.steps.clamp(1, VALIDATE_STEPS);
    // Any state and command will do for timing: the first training row's.
    let row: Vec<f64> = t.subset.train.inputs.row(0).iter().map(|&v| f64::from(v)).collect();
    let x0 = row[..nx].to_vec();
    let commands = row[nx..nx + nu].repeat(steps);
    let truth = x0.repeat(steps + 1);
    let started = Instant::now();
    std::hint::black_box(crate::model::open_loop(&model, &x0, &commands, &truth));
    Ok(started.elapsed().as_secs_f64() / (members * steps) as f64)
}

/// Seconds per control step of `controller` with `model` (`trials` members in lock-step) on the experiment's task:
/// the median step after the first (which draws the first population), over a few steps.
pub(super) fn time_planner(
    spec: &ExperimentSpec,
    task: &Task,
    controller: ControllerChoice,
    model: Box<dyn crate::control::RolloutModel>,
    trials: usize,
) -> Result<f64, crate::Error> {
    let mut short = spec.clone();
    let steps = spec.control.steps().clamp(1, MEASURE_STEPS);
    short.control.duration = steps as f64 / spec.control.rate;
    let seeds = planner_seeds(spec, controller, trials);
    let started = Instant::now();
    let mut marks = vec![started];
    let outcome = planner_trials(&short, task, controller, model, &seeds, &mut |_, _| {
        marks.push(Instant::now());
        // The first step warms up; one more is the least that times a step.
        if marks.len() > 2 && started.elapsed().as_secs_f64() > NEMPC_BUDGET_S {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    });
    match outcome {
        Ok(_) | Err(crate::Error::Interrupted) => {}
        Err(e) => return Err(e),
    }
    let steps: Vec<f64> = marks.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect();
    Ok(median(steps.get(1..).filter(|s| !s.is_empty()).unwrap_or(&steps)).unwrap_or(0.0))
}

/// Seconds per control step of `controller`'s analytical baseline (it plans on the true plant, one trial).
pub(super) fn analytical_step(
    spec: &ExperimentSpec,
    task: &Task,
    controller: ControllerChoice,
) -> Result<f64, crate::Error> {
    time_planner(spec, task, controller, Box::new(baselines::analytical_model(spec)?), 1)
}

/// Seconds of the whole PID baseline: its gains tuned (when `control.pid.tune`) and a trial run on a cut of the
/// task, scaled by the task's steps.
pub(super) fn time_pid(spec: &ExperimentSpec, task: &Task) -> Result<f64, crate::Error> {
    let steps = spec.control.steps();
    let cut = steps.clamp(1, PID_STEPS);
    let mut c = spec.control.clone();
    c.duration = cut as f64 / c.rate;
    let started = Instant::now();
    baselines::pid_trial(task, &c, control_seed(spec))?;
    Ok(started.elapsed().as_secs_f64() * steps as f64 / cut as f64)
}
