//! The table of the dry run: per stage, its jobs, how many are done, the pending work in its units, and what that
//! work costs (worker-seconds, CPU-hours, wall-clock seconds on the run's workers). Numbers only: `report` writes
//! them.

use crate::pipeline::keys::BaselineJob;
use crate::spec::ExperimentSpec;

use super::costs::Costs;
use super::layout::{ConfigJob, JobLayout, Machine};

/// The pending work of a stage, in its own units.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum PendingWork {
    /// Nothing pending.
    Nothing,
    /// The dataset is built from `samples` samples.
    DatasetBuilt {
        samples: usize,
    },
    /// The dataset is in the results directory already: only its record is pending.
    DatasetCached,
    /// `levels` tuning studies of `trials` trials of `epochs` epochs each on `rows` samples: `units`
    /// trial-sample-epochs.
    Tune {
        levels: usize,
        trials: usize,
        epochs: f64,
        rows: usize,
        units: f64,
    },
    /// `configs` trainings, `units` member-sample-epochs; `each` (seeds, epochs) when they all share them.
    Train {
        configs: usize,
        each: Option<(usize, usize)>,
        rows: usize,
        units: f64,
    },
    /// The data (from `data.source: source`) has no open-loop truth to validate against.
    NoOpenLoopTruth {
        source: &'static str,
    },
    /// `models` models validated over `steps` steps: `units` model-steps.
    Validate {
        models: usize,
        steps: usize,
        units: f64,
    },
    /// The plant has no simulator to control.
    NoSimulator,
    /// `configs` NEMPC jobs of `trials` trials over `steps` steps, and the pending `baselines`.
    Control {
        configs: usize,
        trials: usize,
        steps: usize,
        baselines: Vec<&'static str>,
    },
    /// `count` figures, drawn on every run.
    Figures {
        count: usize,
    },
    NoFigures,
}

/// One stage's line of the table.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Row {
    pub(super) stage: &'static str,
    pub(super) jobs: usize,
    pub(super) done: usize,
    pub(super) work: PendingWork,
    /// Worker-seconds of the pending jobs; None when not estimated.
    pub(super) seconds: Option<f64>,
    /// The part of `seconds` the coordinator computes itself, on one thread (the dataset, the baselines).
    pub(super) coordinator: f64,
    /// Wall-clock seconds of the stage on the workers.
    pub(super) wall: f64,
    /// CPU-hours of the pending jobs: a job's work on its threads, the coordinator's on one; None when not
    /// estimated.
    pub(super) cpu_hours: Option<f64>,
}

/// The table: its rows and their totals.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct CostTable {
    pub(super) rows: Vec<Row>,
    pub(super) cpu_hours: f64,
    /// Wall-clock seconds of the stages one after another.
    pub(super) wall: f64,
}

/// How the dataset is had: from the results directory (`cached`), or built in memory in `seconds`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DatasetBuild {
    pub(super) cached: bool,
    pub(super) seconds: f64,
}

/// The table's rows, one per stage, and their totals.
pub(super) fn table(
    spec: &ExperimentSpec,
    layout: &JobLayout,
    costs: &Costs,
    dataset: DatasetBuild,
    machine: &Machine,
) -> CostTable {
    let w = machine.workers;
    let mut rows = vec![
        dataset_row(layout, dataset),
        tune_row(spec, layout, costs, w),
        train_row(layout, costs, w),
        validate_row(layout, costs, w),
        control_row(layout, costs, w),
        figures_row(spec),
    ];
    for r in &mut rows {
        r.cpu_hours = cpu_hours(r, machine.threads);
    }
    let cpu_hours: f64 = rows.iter().filter_map(|r| r.cpu_hours).sum();
    let wall: f64 = rows.iter().map(|r| r.wall).sum();
    CostTable { rows, cpu_hours, wall }
}

impl Row {
    fn new(stage: &'static str, jobs: usize, done: usize, work: PendingWork) -> Self {
        Self { stage, jobs, done, work, seconds: Some(0.0), coordinator: 0.0, wall: 0.0, cpu_hours: None }
    }
}

/// A row's CPU-hours: a job's work runs on its `threads`, the coordinator's own on one. None when not estimated.
pub(super) fn cpu_hours(r: &Row, threads: usize) -> Option<f64> {
    r.seconds.map(|s| (s - r.coordinator) * threads as f64 / 3600.0 + r.coordinator / 3600.0)
}

/// Wall-clock seconds of jobs taking `each` worker-seconds on `workers` workers: shared perfectly, but never less
/// than the longest job.
pub(super) fn wall(each: &[f64], workers: usize) -> f64 {
    if each.is_empty() {
        return 0.0;
    }
    let total: f64 = each.iter().sum();
    let longest = each.iter().copied().fold(0.0, f64::max);
    (total / workers.clamp(1, each.len()) as f64).max(longest)
}

fn dataset_row(layout: &JobLayout, dataset: DatasetBuild) -> Row {
    let seconds = if layout.dataset_done || dataset.cached { 0.0 } else { dataset.seconds };
    let work = if layout.dataset_done {
        PendingWork::Nothing
    } else if dataset.cached {
        PendingWork::DatasetCached
    } else {
        PendingWork::DatasetBuilt { samples: layout.train_rows + layout.validation_rows }
    };
    let row = Row::new("dataset", 1, usize::from(layout.dataset_done), work);
    Row { seconds: Some(seconds), coordinator: seconds, wall: seconds, ..row }
}

fn tune_row(spec: &ExperimentSpec, layout: &JobLayout, costs: &Costs, workers: usize) -> Row {
    let pending_levels = layout.pending_levels();
    let row = Row::new("tune", layout.levels.len(), layout.levels.len() - pending_levels, PendingWork::Nothing);
    let (Some(tune), Some(e)) = (&spec.tune, &layout.tune_epochs) else { return row };
    if pending_levels == 0 {
        return row;
    }
    let rows = layout.train_rows;
    let per_level = tune.trials as f64 * e.used * rows as f64;
    let units = layout.tune_units(spec);
    let work = PendingWork::Tune { levels: pending_levels, trials: tune.trials, epochs: e.used, rows, units };
    let each = costs.tune.map(|c| vec![per_level * c.seconds; pending_levels]);
    let seconds = each.as_ref().map(|e| e.iter().sum());
    Row { work, seconds, wall: each.map_or(0.0, |e| wall(&e, workers)), ..row }
}

fn train_row(layout: &JobLayout, costs: &Costs, workers: usize) -> Row {
    let rows = layout.train_rows;
    let pending: Vec<(&ConfigJob, Option<f64>)> = layout
        .configs
        .iter()
        .zip(&costs.train)
        .filter(|(c, _)| !c.trained)
        .map(|(c, k)| (c, k.map(|k| k.seconds)))
        .collect();
    let each: Vec<f64> =
        pending.iter().filter_map(|(c, k)| k.map(|v| (c.train.seeds * c.train.epochs * rows) as f64 * v)).collect();
    let units = layout.train_units();
    let uniform = pending
        .windows(2)
        .all(|p| (p[0].0.train.seeds, p[0].0.train.epochs) == (p[1].0.train.seeds, p[1].0.train.epochs));
    let work = match pending.first() {
        None => PendingWork::Nothing,
        Some((c, _)) => PendingWork::Train {
            configs: pending.len(),
            each: uniform.then_some((c.train.seeds, c.train.epochs)),
            rows,
            units,
        },
    };
    let row = Row::new("train", layout.configs.len(), layout.configs.iter().filter(|c| c.trained).count(), work);
    Row { seconds: (each.len() == pending.len()).then(|| each.iter().sum()), wall: wall(&each, workers), ..row }
}

fn validate_row(layout: &JobLayout, costs: &Costs, workers: usize) -> Row {
    if let Some(source) = layout.no_validation {
        return Row::new("validate", 0, 0, PendingWork::NoOpenLoopTruth { source });
    }
    let pending: Vec<&ConfigJob> = layout.configs.iter().filter(|c| !c.validated).collect();
    let each: Vec<f64> = pending
        .iter()
        .map(|c| c.train.seeds as f64 * layout.validate_steps as f64 * costs.validate.unwrap_or(0.0))
        .collect();
    let models: usize = pending.iter().map(|c| c.train.seeds).sum();
    let work = if models == 0 {
        PendingWork::Nothing
    } else {
        PendingWork::Validate { models, steps: layout.validate_steps, units: layout.validate_units() }
    };
    let done = layout.configs.len() - pending.len();
    let row = Row::new("validate", layout.configs.len(), done, work);
    Row { seconds: Some(each.iter().sum()), wall: wall(&each, workers), ..row }
}

fn control_row(layout: &JobLayout, costs: &Costs, workers: usize) -> Row {
    if layout.no_control.is_some() {
        return Row::new("control", 0, 0, PendingWork::NoSimulator);
    }
    let steps = layout.control_steps as f64;
    let mut baselines_s = 0.0;
    let mut names = Vec::new();
    for (job, done) in &layout.baselines {
        if *done {
            continue;
        }
        names.push(job.name());
        baselines_s += match job {
            BaselineJob::Pid => costs.pid.unwrap_or(0.0),
            BaselineJob::Analytical(planner) => {
                costs.analytical.iter().find(|(p, _)| p == planner).map_or(0.0, |(_, c)| c.seconds * steps)
            }
        };
    }
    let each: Vec<f64> = costs.nempc.iter().flatten().map(|c| c.seconds * steps).collect();
    let pending = layout.configs.iter().filter(|c| !c.controlled);
    let work = PendingWork::Control {
        configs: pending.clone().count(),
        trials: pending.map(|c| c.control_models).sum(),
        steps: layout.control_steps,
        baselines: names,
    };
    let done = layout.configs.iter().filter(|c| c.controlled).count() + layout.baselines.iter().filter(|b| b.1).count();
    let nempc_s: f64 = each.iter().sum();
    let row = Row::new("control", layout.configs.len() + layout.baselines.len(), done, work);
    Row {
        seconds: Some(nempc_s + baselines_s),
        coordinator: baselines_s,
        wall: baselines_s + wall(&each, workers),
        ..row
    }
}

fn figures_row(spec: &ExperimentSpec) -> Row {
    let work = if spec.figures.is_empty() {
        PendingWork::NoFigures
    } else {
        PendingWork::Figures { count: spec.figures.len() }
    };
    Row { seconds: None, ..Row::new("figures", 1, 0, work) }
}
