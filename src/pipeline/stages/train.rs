//! The train stage: each configuration's ensemble of seeds, trained with its level's tuned (or the uniform)
//! hyperparameters, every model recorded with its checkpoint and training curve.

use std::collections::BTreeMap;

use crate::data::Prepared;
use crate::model::{EpochReport, MemberEnd};
use crate::pipeline::console::interrupt;
use crate::pipeline::jobs::{
    epoch_record, network_macs, or_fail, source_name, Configuration, Context, Outputs, Stop, TrainOutcome, Trouble,
};
use crate::pipeline::keys::{model_jobs, train_key};
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::pipeline::work::job::{no_reports, Done, Work};
use crate::pipeline::work::training::{train_configuration, Start, TrainingReport};
use crate::spec::Source;
use crate::store::{HparamSource, JobKind, JobState, ModelRecord, ModelState, Store};
use crate::tune::ParamValue;
use crate::util::hash::sha256_hex;

/// Trains every configuration, in parallel; a failed one is recorded (its control job will not start).
pub(in crate::pipeline) fn run(
    cx: &Context,
    _: &mut Store,
    out: &mut Outputs,
    trouble: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    let prepared = out.prepared();
    // A configuration's cost: its network's multiply-adds times its epochs and seeds (one that cannot be keyed
    // fails at once, so it weighs nothing).
    let spec = cx.spec();
    let cost = |c: &Configuration| {
        train_key(spec, &prepared.dataset.meta.key, c, &out.tuned, &cx.start.sha256)
            .map_or(0.0, |(_, t)| network_macs(&t, prepared) * (t.epochs * t.seeds) as f64)
    };
    let results = super::in_parallel_by_cost(cx, &out.configs, cost, |c| train_job(cx, prepared, c, &out.tuned));
    let trained: Vec<(Configuration, Result<TrainOutcome, Stop>)> = out.configs.iter().cloned().zip(results).collect();
    let mut train_summary = Vec::new();
    for (c, r) in &trained {
        match r {
            Ok(o) => train_summary.push(format!(
                "{}/{}: {} models{}",
                c.level,
                source_name(c.source),
                o.model_jobs.len(),
                if o.reused { " (reused)" } else { "" }
            )),
            Err(stop) => {
                train_summary.push(format!("{}/{}: {}", c.level, source_name(c.source), stop.word()));
                if !matches!(stop, Stop::Failed(_)) {
                    // Nor will its control job start.
                    trouble.interruption.not_started += 1;
                }
                trouble.file(format!("train {}/{}", c.level, source_name(c.source)), stop.clone());
            }
        }
    }
    out.trained = trained;
    Ok(StageOutcome::Done(train_summary.join("; ")))
}

/// Trains one configuration's seeds and records every model.
fn train_job(
    cx: &Context,
    p: &Prepared,
    c: &Configuration,
    tuned: &BTreeMap<String, BTreeMap<String, ParamValue>>,
) -> Result<TrainOutcome, crate::Error> {
    let spec = cx.spec();
    let (key, train_spec) = train_key(spec, &p.dataset.meta.key, c, tuned, &cx.start.sha256)?;
    let source = source_name(c.source);
    let model_jobs = model_jobs(&key, train_spec.seeds);
    let macs = network_macs(&train_spec, p);
    let mut store = cx.store()?;
    if cx.reusable(&mut store, &key, StageKind::Train)? {
        cx.progress.reused(1);
        return Ok(TrainOutcome { reused: true, key, model_jobs, macs });
    }
    store.begin_job(&key, JobKind::Train, cx.run)?;
    let epochs = train_spec.epochs;
    let what = format!("{} seeds × {epochs} epochs", train_spec.seeds);
    let bar = cx.progress.job(format!("train {}/{source}", c.level), epochs as u64, &what);
    let result = match cx.executor.remote() {
        None => {
            let mut observer = epoch_observer(&bar, epochs);
            train_configuration(spec, p, &train_spec, &cx.plan.results_dir, &cx.start, cx.plan.device, &mut observer)
        }
        Some(remote) => {
            let files = cx.start.files.iter().map(|f| remote.worker_path(f)).collect();
            let work = Work::Train { train: train_spec.clone(), start: Start { files, ..cx.start.clone() } };
            remote.run(cx.run, &key, work, &mut no_reports, &bar).and_then(Done::train).map(|mut r| {
                r.dir = remote.run_path(&r.dir);
                for s in &mut r.seeds {
                    s.checkpoint = remote.run_path(&s.checkpoint);
                }
                r
            })
        }
    };
    let report: TrainingReport = or_fail(&mut store, &key, result)?;
    for job in &model_jobs {
        if store.job_state(job)? != Some(JobState::Done) {
            store.begin_job(job, JobKind::Train, cx.run)?;
        }
    }
    let hparams = serde_json::to_value(&train_spec).unwrap_or_default();
    let hsource = match c.source {
        Source::Tuned => HparamSource::Tuned,
        Source::Uniform => HparamSource::Uniform,
    };
    store.transaction(|tx| {
        for (o, job) in report.seeds.iter().zip(&model_jobs) {
            let checkpoint = std::fs::read(&o.checkpoint).unwrap_or_default();
            let (state, error) = match &o.end {
                MemberEnd::Diverged { epoch, reason } => {
                    (ModelState::Diverged, Some(format!("diverged at epoch {epoch}: {reason}")))
                }
                _ => (ModelState::Ok, None),
            };
            tx.put_model(
                job,
                &ModelRecord {
                    level: c.level.clone(),
                    hparam_source: hsource,
                    hparams: hparams.clone(),
                    seed: o.seed as i64,
                    dataset_key: Some(p.dataset.meta.key.clone()),
                    epochs: o.curve.len() as i64,
                    best_validation_loss: o.best_val_loss.is_finite().then_some(o.best_val_loss),
                    best_epoch: o.best_epoch.map(|e| e as i64),
                    checkpoint_path: Some(o.checkpoint.display().to_string()),
                    checkpoint_sha256: Some(sha256_hex(&checkpoint)),
                    state,
                    error,
                    seconds: Some(report.seconds),
                    training_path: report.path.clone(),
                },
            )?;
            tx.put_training_epochs(job, &o.curve.iter().map(epoch_record).collect::<Vec<_>>())?;
            tx.finish_job(job, report.seconds)?;
        }
        tx.finish_job(&key, report.seconds)
    })?;
    cx.note_path(report.path.as_deref(), &train_spec, p, (report.seeds.len(), 0));
    bar.finish(format!("done in {:.1} s", report.seconds));
    Ok(TrainOutcome { reused: false, key, model_jobs, macs })
}

/// The observer of a train job's epochs: shows the epoch and the members' mean validation loss on `bar`, and stops
/// every member once Ctrl-C asked for it.
fn epoch_observer(
    bar: &crate::pipeline::console::progress::JobBar,
    epochs: usize,
) -> impl FnMut(&EpochReport) -> Vec<bool> + '_ {
    let mut calls = 0;
    move |r: &EpochReport| {
        calls += 1;
        // Members train in groups on the CPU, each group through all epochs: the line gets longer for each.
        if calls > epochs && r.epoch == 0 {
            bar.extend(epochs as u64);
        }
        bar.set(calls as u64, epoch_line(r, epochs));
        vec![interrupt::requested(); r.records.len()]
    }
}

/// The progress line of an epoch: the mean validation loss of the members it reports, to four significant digits
/// (losses near 1e-5 are common and must not read as 0).
fn epoch_line(r: &EpochReport, epochs: usize) -> String {
    let live: Vec<(usize, f64)> =
        r.records.iter().enumerate().filter_map(|(k, e)| e.as_ref().map(|e| (k, e.val_loss))).collect();
    let finite: Vec<f64> = live.iter().map(|&(_, v)| v).filter(|v| v.is_finite()).collect();
    let mean = finite.iter().sum::<f64>() / finite.len().max(1) as f64;
    let members = match (live.first(), live.last()) {
        (Some(first), Some(last)) if live.len() < r.records.len() => format!(" seeds {}-{}", first.0, last.0),
        _ => String::new(),
    };
    format!("epoch {}/{epochs}{members} val {}", r.epoch + 1, crate::util::numbers::significant(mean, 4))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_progress_line_shows_small_losses_in_significant_digits() {
        use crate::model::{EpochRecord, Network};
        let net = Network::new(
            &[2, 4, 1],
            crate::spec::Activation::Relu,
            0.0,
            crate::spec::Init::XavierUniform,
            &[1, 2],
            tch::Device::Cpu,
        );
        let record = |val_loss| Some(EpochRecord { epoch: 4, train_loss: 1.0, val_loss, lr: 1e-3, seconds: 0.1 });
        let records = [record(1.2e-5), record(1.6e-5)];
        let line = epoch_line(&EpochReport { epoch: 4, records: &records, network: &net, first: 0 }, 10);
        assert_eq!(line, "epoch 5/10 val 1.400e-5");
    }
}
