//! The per-unit costs of each kind of work, each saying where it came from (measured here just now, or recorded by
//! an earlier run), and the table they give: each stage's pending units (from the layout) times their cost, in
//! worker-seconds, CPU-hours and wall-clock seconds. Numbers worked out from others (tuning's mean shape between two
//! measured ones, NEMPC scaled by multiply-adds) carry how they were worked out.

use std::collections::BTreeSet;

use crate::control::LearnedRollout;
use crate::pipeline::keys::BaselineJob;
use crate::pipeline::plan::Plan;
use crate::pipeline::work::control_task::Task;
use crate::spec::{ControllerChoice, ExperimentSpec, Objective, TuneSpec};

use super::layout::{ConfigJob, JobLayout, Machine};
use super::measure::{self, Trainings, MEASURE_TRIALS, PID_STEPS};
use super::recorded::{median, Recorded};
use super::shape::Shape;

/// Where a cost came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum CostOrigin {
    /// Timed here, just now.
    Measured,
    /// Timed by an earlier run of the experiment with the same settings, and read from the database.
    Recorded,
}

/// Seconds per unit of some work, and where the number came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Cost {
    pub(super) seconds: f64,
    pub(super) origin: CostOrigin,
}

impl Cost {
    pub(super) fn measured(seconds: f64) -> Self {
        Self { seconds, origin: CostOrigin::Measured }
    }
    fn recorded(seconds: f64) -> Self {
        Self { seconds, origin: CostOrigin::Recorded }
    }
}

/// How the tuning trials' cost per trial-sample-epoch was measured here: one shape, or the space's mean
/// multiply-adds interpolated between its smallest and largest shape (both measured with one trial).
#[derive(Debug, Clone, PartialEq)]
pub(super) enum TuneMeasure {
    One { shape: Shape, seconds: f64 },
    AtMean { seconds: f64, mean_macs: f64, small: (Shape, f64), large: (Shape, f64) },
}

impl TuneMeasure {
    fn seconds(&self) -> f64 {
        match self {
            TuneMeasure::One { seconds, .. } | TuneMeasure::AtMean { seconds, .. } => *seconds,
        }
    }
}

/// How a per-unit cost was arrived at, one line of the report each, in its order.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Note {
    /// Tuning per trial-sample-epoch: the measurement here, used unless `recorded` (the mean of that many trials).
    Tune { here: TuneMeasure, recorded: Option<(f64, usize)> },
    /// Training of one known shape per member-sample-epoch: `used`, and what `members` members took here.
    Train { shape: Shape, used: Cost, here: f64, members: usize },
    /// Trainings whose shape tuning has not chosen yet cost what tuning does.
    TrainAsTuning(Cost),
    /// Validation per model-step (always measured).
    Validate { seconds: f64, shape: Shape },
    /// The planners per step per lock-step trial (all of a controller study's together): `used`, what `trials`
    /// trials in lock-step took here, and (when recorded) how many recorded trials gave the median; each planner
    /// with its candidates and horizon.
    Nempc {
        used: Cost,
        here: f64,
        trials: usize,
        recorded_trials: Option<usize>,
        shape: Shape,
        planners: Vec<(ControllerChoice, usize, usize)>,
    },
    /// The whole PID baseline, from a cut of `cut` steps (its gains `tuned` there too).
    Pid { seconds: f64, tuned: bool, cut: usize },
    /// A planner's analytical baseline per step: `used`, and what it took here.
    Analytical { planner: ControllerChoice, used: Cost, here: f64 },
}

/// An assumption the costs rest on.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Assumption {
    /// Done is decided by each job's own key.
    DoneByKey,
    /// The database's latest run of the experiment had another spec.
    OtherSpec,
    /// `--force` from this stage.
    Forced(crate::pipeline::plan::StageKind),
    /// The epochs of a tuning trial.
    TuneEpochs(super::layout::TuneEpochs),
    /// Without pruning: every trial trains `max_epochs`, taking `cpu_hours`.
    TuneUnpruned { max_epochs: usize, cpu_hours: f64 },
    /// Tuning's parameters drawn uniformly.
    TuneUniformDraws,
    /// Trials batched `batch` at a time, costed as if alone.
    TuneBatch(usize),
    /// The batch size is searched but measured at the train section's.
    TuneBatchSizeSearched(usize),
    /// An IAE objective's rollouts or trials are not counted.
    TuneObjectiveUncounted,
    /// Shapes tuning has not chosen are costed at the space's mean.
    TrainAtSpaceMean,
    /// NEMPC costed from `trials` trials in lock-step.
    ControlLockstep { trials: usize },
    /// A Slurm job computes on `job` threads, the measurements here on `here`.
    SlurmThreads { job: usize, here: usize },
    /// The figures are not estimated.
    FiguresNotEstimated,
    /// The stages share `workers` workers perfectly.
    WallClock { workers: usize },
}

/// Worker-seconds per unit of each kind of work.
#[derive(Debug, Default)]
pub(super) struct Costs {
    /// Per configuration (in `JobLayout::configs` order), when its training is pending: seconds per
    /// member-sample-epoch.
    pub(super) train: Vec<Option<Cost>>,
    /// Seconds per trial-sample-epoch of tuning at the space's mean shape.
    pub(super) tune: Option<Cost>,
    /// Seconds per model-step of open-loop validation (measured).
    pub(super) validate: Option<f64>,
    /// Per configuration, when its control job is pending: seconds per control step of all its models in
    /// lock-step (scaled from the measured or recorded trials by model count and multiply-adds).
    pub(super) nempc: Vec<Option<Cost>>,
    /// Seconds of the whole PID baseline (tuning included, measured), and of each pending planner's analytical
    /// baseline per step.
    pub(super) pid: Option<f64>,
    pub(super) analytical: Vec<(ControllerChoice, Cost)>,
    /// How each cost was arrived at, for the report.
    pub(super) notes: Vec<Note>,
    /// Assumptions the costs rest on.
    pub(super) assumptions: Vec<Assumption>,
}

/// Measures (or reads from `recorded`) the cost of each kind of pending work, on the threads a job computes on.
pub(super) fn measure(
    plan: &Plan,
    dataset: &crate::data::Dataset,
    layout: &JobLayout,
    recorded: &Recorded,
    machine: &Machine,
) -> Result<Costs, crate::Error> {
    let previous_threads = tch::get_num_threads();
    tch::set_num_threads(machine.measured_threads as i32);
    let mut trainings = Trainings::new(dataset, plan.device);
    let result = measure_on(plan, &mut trainings, layout, recorded);
    tch::set_num_threads(previous_threads);
    result.map(|mut c| {
        if machine.measured_threads != machine.threads {
            c.assumptions.push(Assumption::SlurmThreads { job: machine.threads, here: machine.measured_threads });
        }
        c
    })
}

fn measure_on(
    plan: &Plan,
    trainings: &mut Trainings,
    layout: &JobLayout,
    recorded: &Recorded,
) -> Result<Costs, crate::Error> {
    let spec = &plan.spec;
    let mut costs = Costs::default();
    let unknown_shapes = layout.configs.iter().any(|c| !c.trained && !c.shape_known);
    if let Some(tune) = spec.tune.as_ref().filter(|_| layout.pending_levels() > 0 || unknown_shapes) {
        tune_cost(spec, tune, trainings, layout, recorded, &mut costs)?;
    }
    train_costs(trainings, layout, recorded, unknown_shapes, &mut costs)?;
    if layout.validate_units() > 0.0 || layout.control_units() > 0.0 {
        validate_and_nempc_costs(plan, trainings, layout, recorded, &mut costs)?;
    }
    if layout.no_control.is_none() {
        baseline_costs(plan, layout, recorded, &mut costs)?;
    }
    Ok(costs)
}

/// Tuning, and trainings whose shape tuning has yet to choose: the space's mean network, the cost taken as linear
/// in multiply-adds between its smallest and largest shapes (both measured, one trial each).
fn tune_cost(
    spec: &ExperimentSpec,
    tune: &TuneSpec,
    trainings: &mut Trainings,
    layout: &JobLayout,
    recorded: &Recorded,
    costs: &mut Costs,
) -> Result<(), crate::Error> {
    let dims = layout.dims;
    let mean_macs = mean_macs(layout);
    let by_macs = |s: &Shape| s.macs(dims);
    let smallest = layout.space.iter().map(|s| s.0).min_by(|a, b| by_macs(a).total_cmp(&by_macs(b)));
    let largest = layout.space.iter().map(|s| s.0).max_by(|a, b| by_macs(a).total_cmp(&by_macs(b)));
    let (Some(small), Some(large)) = (smallest, largest) else {
        return Err(crate::pipeline::PipelineError::NoNetworkShape.into());
    };
    let c_small = trainings.per_unit(small, &spec.train, 1)?;
    let here = if small == large {
        TuneMeasure::One { shape: small, seconds: c_small }
    } else {
        let c_large = trainings.per_unit(large, &spec.train, 1)?;
        let (m0, m1) = (by_macs(&small), by_macs(&large));
        let at = c_small + (c_large - c_small) * (mean_macs - m0) / (m1 - m0);
        TuneMeasure::AtMean { seconds: at, mean_macs, small: (small, c_small), large: (large, c_large) }
    };
    // Recorded trials of this dataset average over the shapes TPE actually drew.
    let recorded_tune = recorded.tune_cost.filter(|_| layout.dataset_done && tune.batch == 1);
    let recorded_per_unit = recorded_tune.map(|(per_epoch, n)| (per_epoch / layout.train_rows.max(1) as f64, n));
    costs.tune = Some(match recorded_per_unit {
        Some((per_unit, _)) => Cost::recorded(per_unit),
        None => Cost::measured(here.seconds()),
    });
    costs.notes.push(Note::Tune { here, recorded: recorded_per_unit });
    costs.assumptions.push(Assumption::TuneUniformDraws);
    if tune.batch > 1 {
        costs.assumptions.push(Assumption::TuneBatch(tune.batch));
    }
    if tune.space.contains_key("batch_size") {
        costs.assumptions.push(Assumption::TuneBatchSizeSearched(spec.train.batch_size));
    }
    if tune.objective != Objective::ValidationLoss {
        costs.assumptions.push(Assumption::TuneObjectiveUncounted);
    }
    Ok(())
}

/// The multiply-adds of the search space's mean network.
fn mean_macs(layout: &JobLayout) -> f64 {
    layout.space.iter().map(|(s, p)| p * s.macs(layout.dims)).sum()
}

/// Trainings: each pending configuration's own shape when it is known (measured with up to 4 members, or
/// recorded for the same shape), else tuning's mean.
fn train_costs(
    trainings: &mut Trainings,
    layout: &JobLayout,
    recorded: &Recorded,
    unknown_shapes: bool,
    costs: &mut Costs,
) -> Result<(), crate::Error> {
    for c in &layout.configs {
        if c.trained {
            costs.train.push(None);
            continue;
        }
        if !c.shape_known {
            costs.train.push(costs.tune);
            continue;
        }
        let shape = Shape::of(&c.train);
        let recorded_cost =
            median(&recorded.train_costs.iter().filter(|(s, _)| *s == shape).map(|(_, v)| *v).collect::<Vec<_>>());
        let members = c.train.seeds.clamp(1, MEASURE_TRIALS);
        let measured = trainings.per_unit(shape, &c.train, members)?;
        costs.train.push(Some(match recorded_cost {
            Some(v) => Cost::recorded(v),
            None => Cost::measured(measured),
        }));
    }
    let mut shapes_seen = BTreeSet::new();
    for (c, cost) in layout.configs.iter().zip(&costs.train) {
        let Some(used) = cost else { continue };
        let shape = Shape::of(&c.train);
        if !c.shape_known || !shapes_seen.insert(shape) {
            continue;
        }
        let members = c.train.seeds.clamp(1, MEASURE_TRIALS);
        // Already measured above: the cached value.
        let here = trainings.per_unit(shape, &c.train, members)?;
        costs.notes.push(Note::Train { shape, used: *used, here, members });
    }
    if let Some(tune) = costs.tune.filter(|_| unknown_shapes) {
        costs.notes.push(Note::TrainAsTuning(tune));
    }
    if unknown_shapes {
        costs.assumptions.push(Assumption::TrainAtSpaceMean);
    }
    Ok(())
}

/// Validation and NEMPC, on the smallest known shape of a configuration (else the train section's), trained for a
/// few epochs on the slice: a big tuned network does not make the measurement long, and the others are scaled
/// from it by their multiply-adds.
fn validate_and_nempc_costs(
    plan: &Plan,
    trainings: &mut Trainings,
    layout: &JobLayout,
    recorded: &Recorded,
    costs: &mut Costs,
) -> Result<(), crate::Error> {
    let spec = &plan.spec;
    let dims = layout.dims;
    let first = layout
        .configs
        .iter()
        .filter(|c| c.shape_known)
        .min_by(|a, b| {
            let macs = |c: &ConfigJob| Shape::of(&c.train).macs(dims);
            macs(a).total_cmp(&macs(b))
        })
        .map_or(&spec.train, |c| &c.train);
    let shape = Shape::of(first);
    let members = first.seeds.clamp(1, MEASURE_TRIALS);
    let t = trainings.timed(shape, first, members)?;
    if layout.validate_units() > 0.0 {
        let seconds = measure::time_validation(spec, t)?;
        costs.validate = Some(seconds);
        costs.notes.push(Note::Validate { seconds, shape });
    }
    if layout.control_units() > 0.0 {
        let task = Task::new(spec, &plan.spec_dir)?;
        let trials = layout
            .configs
            .iter()
            .filter(|c| !c.controlled)
            .map(|c| c.control_models)
            .max()
            .unwrap_or(1)
            .clamp(1, MEASURE_TRIALS);
        // Each planner of the run is timed here; NEMPC alone may use its recorded solves.
        let controllers = spec.controllers();
        let mut here = 0.0;
        for &controller in &controllers {
            let model = measure::learned_model(spec, t, trials)?;
            let rollout = Box::new(LearnedRollout::for_spec(model, spec.control.precision(controller)));
            here += measure::time_planner(spec, &task, controller, rollout, trials)? / trials as f64;
        }
        let (used, recorded_trials) = match recorded.nempc_cost {
            Some((v, rows)) if controllers == [ControllerChoice::Nempc] => (Cost::recorded(v), Some(rows)),
            _ => (Cost::measured(here), None),
        };
        let planners = controllers
            .iter()
            .map(|&k| {
                let (p, h) = spec.control.rollout_shape(k);
                (k, p, h)
            })
            .collect();
        costs.notes.push(Note::Nempc { used, here, trials, recorded_trials, shape, planners });
        let (base_macs, mean_macs) = (shape.macs(dims), mean_macs(layout));
        for c in &layout.configs {
            if c.controlled {
                costs.nempc.push(None);
                continue;
            }
            let macs = if c.shape_known { Shape::of(&c.train).macs(dims) } else { mean_macs };
            let seconds = used.seconds * macs / base_macs * c.control_models as f64;
            costs.nempc.push(Some(Cost { seconds, origin: used.origin }));
        }
        costs.assumptions.push(Assumption::ControlLockstep { trials });
    }
    Ok(())
}

/// The baselines still pending: the PID one timed on a cut of the task, each planner's analytical one per step (or,
/// NEMPC's, as recorded).
fn baseline_costs(plan: &Plan, layout: &JobLayout, recorded: &Recorded, costs: &mut Costs) -> Result<(), crate::Error> {
    let spec = &plan.spec;
    let pending: Vec<BaselineJob> = layout.baselines.iter().filter(|(_, done)| !done).map(|(b, _)| *b).collect();
    if pending.is_empty() {
        return Ok(());
    }
    let task = Task::new(spec, &plan.spec_dir)?;
    for job in pending {
        match job {
            BaselineJob::Pid => {
                let seconds = measure::time_pid(spec, &task)?;
                costs.pid = Some(seconds);
                let cut = PID_STEPS.min(spec.control.steps());
                costs.notes.push(Note::Pid { seconds, tuned: spec.control.pid.tune, cut });
            }
            BaselineJob::Analytical(planner) => {
                let here = measure::analytical_step(spec, &task, planner)?;
                // The recorded solves of the `analytical` controller are NEMPC's.
                let used = match recorded.analytical_cost {
                    Some(v) if planner == ControllerChoice::Nempc => Cost::recorded(v),
                    _ => Cost::measured(here),
                };
                costs.analytical.push((planner, used));
                costs.notes.push(Note::Analytical { planner, used, here });
            }
        }
    }
    Ok(())
}

/// Every assumption of the report, in its order: how done is decided, what the database and `--force` change, the
/// tuning's epochs and their bound, the costs' own, the figures, and the wall-clock.
pub(super) fn assumptions(
    plan: &Plan,
    recorded: &Recorded,
    layout: &JobLayout,
    costs: &Costs,
    machine: &Machine,
) -> Vec<Assumption> {
    let spec = &plan.spec;
    let mut all = vec![Assumption::DoneByKey];
    if recorded.other_spec {
        all.push(Assumption::OtherSpec);
    }
    if let Some(first) = plan.force_from {
        all.push(Assumption::Forced(first));
    }
    if let (Some(tune), Some(e)) = (&spec.tune, &layout.tune_epochs) {
        all.push(Assumption::TuneEpochs(e.clone()));
        if let Some(c) = costs.tune {
            let units = layout.pending_levels() * tune.trials * e.max_epochs * layout.train_rows;
            let bound = units as f64 * c.seconds;
            let cpu_hours = bound * machine.threads as f64 / 3600.0;
            all.push(Assumption::TuneUnpruned { max_epochs: e.max_epochs, cpu_hours });
        }
    }
    all.extend(costs.assumptions.iter().cloned());
    if !spec.figures.is_empty() {
        all.push(Assumption::FiguresNotEstimated);
    }
    all.push(Assumption::WallClock { workers: machine.workers });
    all
}
