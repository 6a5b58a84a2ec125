//! The validate stage: open-loop validation of each configuration's models (the control stage's top-k choice
//! reads it), recorded per model.

use std::path::PathBuf;
use std::time::Instant;

use crate::pipeline::jobs::{or_fail, source_name, Configuration, Context, Outputs, TrainOutcome, Trouble};
use crate::pipeline::keys::validate_key;
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::pipeline::work::job::{no_reports, Done, Work};
use crate::store::{JobKind, OpenLoopRecord, Store};

/// Validates the models of every configuration that trained.
pub(in crate::pipeline) fn run(
    cx: &Context,
    _: &mut Store,
    out: &mut Outputs,
    trouble: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    let Some(prepared) = out.prepared.as_ref() else {
        return Ok(StageOutcome::Done("no dataset".into()));
    };
    let dataset = &prepared.dataset;
    let trained: Vec<(&Configuration, &TrainOutcome)> =
        out.trained.iter().filter_map(|(c, r)| r.as_ref().ok().map(|o| (c, o))).collect();
    let validated = super::in_parallel(cx, &trained, |(c, o)| validate_job(cx, c, o, dataset));
    let mut validate_summary = Vec::new();
    for ((c, _), r) in trained.iter().zip(validated) {
        let name = format!("{}/{}", c.level, source_name(c.source));
        match r {
            Ok(Some(reused)) => validate_summary.push(format!("{name}{}", if reused { " (reused)" } else { "" })),
            Ok(None) => {}
            Err(stop) => {
                validate_summary.push(format!("{name}: {}", stop.word()));
                trouble.file(format!("validate {name}"), stop);
            }
        }
    }
    Ok(StageOutcome::Done(if validate_summary.is_empty() {
        crate::pipeline::work::training::nothing_validated(cx.spec(), dataset)
    } else {
        validate_summary.join("; ")
    }))
}

/// Validates a configuration's models open-loop (paper Fig. 8) and records each model's IAE and rollout; true when
/// the job was already done. A single recorded file has nothing to compare with, so it is skipped (None).
fn validate_job(
    cx: &Context,
    c: &Configuration,
    trained: &TrainOutcome,
    dataset: &crate::data::Dataset,
) -> Result<Option<bool>, crate::Error> {
    let spec = cx.spec();
    if !crate::pipeline::work::training::has_open_loop_truth(spec, dataset) {
        return Ok(None);
    }
    let key = validate_key(spec, &trained.key);
    let mut store = cx.store()?;
    if cx.reusable(&mut store, &key, StageKind::Validate)? {
        cx.progress.reused(1);
        return Ok(Some(true));
    }
    let mut models = Vec::new();
    for job in &trained.model_jobs {
        if let Some(path) = store.model(job)?.and_then(|m| m.checkpoint_path) {
            models.push((job.clone(), PathBuf::from(path)));
        }
    }
    store.begin_job(&key, JobKind::Validate, cx.run)?;
    let name = format!("validate {}/{}", c.level, source_name(c.source));
    let steps = crate::pipeline::work::training::open_loop_steps(spec, dataset);
    let bar = cx.progress.job(name, 1, &format!("{} models over {steps} steps", models.len()));
    let started = Instant::now();
    let paths: Vec<PathBuf> = models.iter().map(|m| m.1.clone()).collect();
    let result = match cx.executor.remote() {
        None => crate::pipeline::work::training::validate_checkpoints(spec, dataset, &paths, cx.plan.device),
        Some(remote) => {
            let checkpoints = paths.iter().map(|p| remote.worker_path(p)).collect();
            remote.run(cx.run, &key, Work::Validate { checkpoints }, &mut no_reports, &bar).and_then(Done::validate)
        }
    };
    let outcomes = or_fail(&mut store, &key, result)?.unwrap_or_default();
    let seconds = started.elapsed().as_secs_f64();
    store.transaction(|tx| {
        for ((model_job, _), ol) in models.iter().zip(&outcomes) {
            tx.put_open_loop(
                &key,
                &OpenLoopRecord {
                    model_job: model_job.clone(),
                    horizon_steps: steps as i64,
                    iae_per_state: ol.iae.clone(),
                    total_iae: ol.total,
                },
            )?;
            let name = crate::figures::trajectory::open_loop_prediction_of(model_job);
            tx.put_trajectory(&key, &crate::store::TrajectoryTable { name, ..ol.prediction.clone() })?;
        }
        if let Some(ol) = outcomes.first() {
            tx.put_trajectory(&key, &ol.truth)?;
        }
        tx.finish_job(&key, seconds)
    })?;
    let best = outcomes.iter().map(|o| o.total).fold(f64::INFINITY, f64::min);
    bar.finish(format!("best open-loop IAE {best:.3}, in {seconds:.1} s"));
    Ok(Some(false))
}
