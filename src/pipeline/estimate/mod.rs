//! `moldy run --dry-run`: the jobs a run would do, which of them the database holds done, and the CPU-hours the
//! pending ones would take.
//!
//! Nothing is written: the dataset is read or built in memory (as a run does before it writes anything), the
//! database is opened read-only and only when it exists, and the per-unit costs are measured on in-memory data in a
//! few seconds: a short training of the spec's network shapes on a slice of its own dataset (the trainer the
//! pipeline runs), and a few NEMPC steps of its control settings on its plant. Where the database recorded timings
//! of this experiment with the same settings, those are used instead, and the output says which is which.
//!
//! The dry run goes through its modules in order: `recorded` (what the database knows), `layout` (the jobs, which
//! are done, where they run), `measure` (timings taken here), `costs` (per-unit costs with their origin),
//! `table` (each stage's pending work and its cost), and `report`, a pure function of those to text.

mod costs;
mod layout;
mod measure;
mod recorded;
mod report;
mod shape;
mod table;

#[cfg(test)]
mod tests;

use std::time::Instant;

use crate::data::Pending;
use crate::pipeline::plan::{Plan, StageKind};
use crate::spec::ExecutorSpec;
use crate::store::Store;

use layout::{JobLayout, Machine};
use report::{Closing, DatasetLine, DryRun, ExecutorLine, Measured};
use table::DatasetBuild;

/// The dry run's report.
pub fn dry_run(plan: &Plan) -> Result<String, crate::Error> {
    // The same refusals as a run, before anything is read or measured.
    crate::pipeline::plan::check_results_dir(&plan.results_dir)?;
    Store::check_existing(&plan.database)?;
    let spec = &plan.spec;
    let started = Instant::now();
    let pending =
        crate::data::prepare_dataset(spec, &plan.spec_dir, &plan.results_dir, plan.redoes(StageKind::Dataset))?;
    let build =
        DatasetBuild { cached: matches!(pending, Pending::Cached(_)), seconds: started.elapsed().as_secs_f64() };
    let dataset = pending.dataset();
    // Models to fine-tune from are checked as a run checks them (this only reads).
    let start =
        crate::pipeline::work::training::check_start_from(&spec.train, &plan.spec_dir, &plan.database, &dataset.meta)?;
    let recorded = recorded::read(plan, dataset, &start.sha256)?;
    let layout = JobLayout::new(plan, dataset, &recorded)?;
    let machine = Machine::of(plan);
    let measured_at = Instant::now();
    let costs = costs::measure(plan, dataset, &layout, &recorded, &machine)?;
    let measured = Measured {
        seconds: measured_at.elapsed().as_secs_f64(),
        threads: machine.measured_threads,
        debug_build: cfg!(debug_assertions),
    };
    let m = &dataset.meta;
    let report = DryRun {
        experiment: spec.name.clone(),
        executor: executor(plan, &machine),
        cpu: (crate::util::machine::cpu_description(), machine.cores),
        database: recorded.database.clone(),
        dataset: DatasetLine {
            train_rows: m.train_rows,
            validation_rows: m.validation_rows,
            key: m.key.clone(),
            cached_at: build.cached.then(|| crate::data::dataset_dir(&plan.results_dir, &m.key)),
            seconds: build.seconds,
        },
        measured,
        table: table::table(spec, &layout, &costs, build, &machine),
        dims: layout.dims,
        assumptions: costs::assumptions(plan, &recorded, &layout, &costs, &machine),
        notes: costs.notes,
        closing: Closing {
            workers: machine.workers,
            slurm: match &spec.resources.executor {
                ExecutorSpec::Slurm(s) => Some((layout.sbatch_jobs(spec), s.cpus_per_task)),
                ExecutorSpec::Local(_) => None,
            },
        },
    };
    Ok(report::render(&report))
}

/// What the cost model says of the jobs a run has yet to finish, stage by stage (`dataset`, `tune`, `train`,
/// `validate`, `control`; the figures are not estimated): how many are pending, and the worker-seconds each takes
/// on average. A running `moldy run` sets the whole run's ETA from it.
#[derive(Debug, Clone, PartialEq)]
pub struct PendingCosts {
    pub stages: Vec<StageCost>,
    /// Jobs that run at once.
    pub workers: usize,
}

/// One stage's pending jobs and the worker-seconds each takes.
#[derive(Debug, Clone, PartialEq)]
pub struct StageCost {
    pub stage: &'static str,
    pub jobs: usize,
    pub seconds_each: f64,
}

/// The dry run's cost model over `plan` with `dataset`, whose trainings start from the checkpoints hashed `start`
/// (the run checked them already): what the database holds done now, the per-unit costs measured here or recorded
/// by an earlier run, and each stage's pending work. `None`, with nothing measured, when the pending tuning and
/// training come to fewer than `at_least` trial- and member-sample-epochs.
pub fn pending_costs(
    plan: &Plan,
    dataset: &crate::data::Dataset,
    start: &[String],
    at_least: f64,
) -> Result<Option<PendingCosts>, crate::Error> {
    let spec = &plan.spec;
    let recorded = recorded::read(plan, dataset, start)?;
    let layout = JobLayout::new(plan, dataset, &recorded)?;
    if layout.tune_units(spec) + layout.train_units() < at_least {
        return Ok(None);
    }
    let machine = Machine::of(plan);
    let costs = costs::measure(plan, dataset, &layout, &recorded, &machine)?;
    let built = DatasetBuild { cached: true, seconds: 0.0 };
    let rows = table::table(spec, &layout, &costs, built, &machine).rows;
    let stages = rows
        .iter()
        .filter_map(|r| {
            let pending = r.jobs.saturating_sub(r.done);
            let seconds = r.seconds.filter(|s| pending > 0 && s.is_finite())?;
            Some(StageCost { stage: r.stage, jobs: pending, seconds_each: seconds / pending as f64 })
        })
        .collect();
    Ok(Some(PendingCosts { stages, workers: machine.workers }))
}

/// Where the jobs run, for the header.
fn executor(plan: &Plan, machine: &Machine) -> ExecutorLine {
    let device = crate::pipeline::device::describe(plan.device);
    match &plan.spec.resources.executor {
        ExecutorSpec::Local(_) => ExecutorLine::Local { workers: machine.workers, threads: machine.threads, device },
        ExecutorSpec::Slurm(s) => ExecutorLine::Slurm {
            partition: s.partition.clone(),
            cpus_per_task: s.cpus_per_task,
            max_jobs: s.max_jobs,
            device,
        },
    }
}
