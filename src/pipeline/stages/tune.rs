//! The tune stage: one hyperparameter study per level that needs one (ask/tell with the spec's sampler and
//! scheduler, trials trained in ensembles of shared architecture), resumed from its recorded trials.

use std::collections::BTreeMap;
use std::time::Instant;

use crate::data::Prepared;
use crate::model::MemberEnd;
use crate::pipeline::console::interrupt;
use crate::pipeline::console::log::log;
use crate::pipeline::jobs::{epoch_record, level_train, render_params, Context, Outputs, Trouble};
use crate::pipeline::keys::{best_params, recorded_study, tune_key, tune_levels};
use crate::pipeline::plan::StageKind;
use crate::pipeline::runner::StageOutcome;
use crate::pipeline::work::job::{MemberDone, Report, TrialsWork, Work};
use crate::pipeline::work::training::member_seed;
use crate::spec::{with_params, TrainSpec, TuneSpec};
use crate::store::{EpochRow, HparamSource, JobKind, Store, TrialState, TuningReport, TuningTrialRecord};
use crate::tune::{Decision, ParamValue, Study, TrialResult};

/// Tunes every level that needs it, in parallel; a failed study is recorded and the others go on.
pub(in crate::pipeline) fn run(
    cx: &Context,
    _: &mut Store,
    out: &mut Outputs,
    trouble: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    let levels = tune_levels(cx.spec(), &out.configs);
    let prepared = out.prepared();
    let tuned = super::in_parallel(cx, &levels, |(level, value)| tune_job(cx, prepared, level, value.as_ref()));
    let mut tune_summary = Vec::new();
    for ((level, _), result) in levels.iter().cloned().zip(tuned) {
        match result {
            Ok(p) => {
                tune_summary.push(format!("{level}: {}", render_params(&p)));
                out.tuned.insert(level, p);
            }
            Err(stop) => {
                tune_summary.push(format!("{level}: {}", stop.word()));
                trouble.file(format!("tune {level}"), stop);
            }
        }
    }
    Ok(if levels.is_empty() {
        StageOutcome::Done("nothing to tune (no `tuned` source)".into())
    } else {
        StageOutcome::Done(tune_summary.join("; "))
    })
}

/// Tunes one level (resuming its recorded trials) and returns the chosen hyperparameters.
fn tune_job(
    cx: &Context,
    p: &Prepared,
    level: &str,
    value: Option<&ParamValue>,
) -> Result<BTreeMap<String, ParamValue>, crate::Error> {
    let spec = cx.spec();
    let tune = spec.tune.as_ref().ok_or(crate::pipeline::PipelineError::NoTuneSection)?;
    let base = level_train(spec, value)?;
    let key = tune_key(spec, tune, &p.dataset.meta.key, level, &base);
    let mut store = cx.store()?;
    let done = cx.reusable(&mut store, &key, StageKind::Tune)?;
    if !done {
        store.begin_job(&key, JobKind::Tune, cx.run)?;
    }
    let recorded = if done {
        store.tuning_trials(&spec.name, level)?
    } else {
        store.transaction(|tx| tx.resume_study(&key, level))?
    };
    let resumed = recorded.len();
    let mut study = recorded_study(spec, tune, level, &recorded, !cx.objective.is_validation_loss(), &cx.db)?;
    if done {
        cx.progress.reused(1);
        return best_params(&study, level);
    }
    let started = Instant::now();
    let start = format!("{} trials of up to {} epochs", tune.trials, tune.max_epochs);
    // A step per trial epoch, all trials run to the last: pruned trials end early, so the ETA is an upper bound.
    let bar = cx.progress.job(format!("tune {level}"), (tune.trials * tune.max_epochs) as u64, &start).at_most();
    if resumed > 0 {
        log(format!("tune {level}: resuming after {resumed} recorded trials"));
    }
    // Trials a crashed run left running are redone with their own parameters, so numbering stays as it was.
    let pending: Vec<(usize, BTreeMap<String, ParamValue>)> =
        study.trials().iter().filter(|t| t.result.is_none()).map(|t| (t.number, t.params.clone())).collect();
    let mut queue: std::collections::VecDeque<(usize, BTreeMap<String, ParamValue>)> = pending.into();
    while study.trials().iter().filter(|t| t.result.is_some()).count() < tune.trials {
        if interrupt::requested() {
            return Err(crate::Error::Interrupted);
        }
        let finished = study.trials().iter().filter(|t| t.result.is_some()).count();
        // Up to `tune.batch` trials at once (the sampler lies about the pending ones so they differ), the crashed
        // run's first.
        let mut batch: Vec<TrialToRun> = Vec::new();
        while batch.len() < tune.batch.max(1).min(tune.trials - finished) {
            match queue.pop_front() {
                Some(t) => batch.push(t),
                None => {
                    let t = study.ask()?;
                    batch.push((t.number, t.params));
                }
            }
        }
        bar.set(
            (finished * tune.max_epochs) as u64,
            format!("{} of {}", trial_names(batch.iter().map(|t| t.0)), tune.trials),
        );
        let groups = shared_architectures(batch);
        for (i, group) in groups.iter().enumerate() {
            if group.len() > 1 {
                let numbers: Vec<String> = group.iter().map(|t| t.0.to_string()).collect();
                log(format!("tune {level}: trials {} train as one ensemble", numbers.join(", ")));
            }
            // The later groups' trials go on record as running too: a stop during this group must not leave a gap
            // in the trial numbers (a group can hold trials 0 and 2 and the next one trial 1), which a resumed
            // study could not be rebuilt from.
            let waiting: Vec<TrialToRun> = groups[i + 1..].iter().flatten().cloned().collect();
            let job = LevelJob { cx, prepared: p, key: &key, level, base: &base, tune, bar: &bar };
            run_trials(&job, &mut study, group, &waiting)?;
        }
    }
    let best = study
        .best_trial()
        .cloned()
        .ok_or_else(|| crate::pipeline::PipelineError::EveryTrialFailed { level: level.to_string() })?;
    store.transaction(|tx| {
        let trials = tx.resume_study(&key, level)?;
        if let Some(t) = trials.iter().find(|t| t.record.number == best.number as i64) {
            tx.choose_trial(&key, level, HparamSource::Tuned, t.id)?;
        }
        tx.finish_job(&key, started.elapsed().as_secs_f64())
    })?;
    bar.finish(format!("done, best trial {} ({})", best.number, render_params(&best.params)));
    Ok(best.params)
}

/// A tuning trial to train: its number and parameters.
type TrialToRun = (usize, BTreeMap<String, ParamValue>);

/// Splits trials into groups that can train as one batched ensemble: equal parameters but for `learning_rate`,
/// which each member of an ensemble has its own of. Groups keep the trials' order.
fn shared_architectures(trials: Vec<TrialToRun>) -> Vec<Vec<TrialToRun>> {
    let mut groups: Vec<(BTreeMap<String, ParamValue>, Vec<TrialToRun>)> = Vec::new();
    for t in trials {
        let mut shape = t.1.clone();
        shape.remove("learning_rate");
        match groups.iter_mut().find(|(s, _)| *s == shape) {
            Some((_, g)) => g.push(t),
            None => groups.push((shape, vec![t])),
        }
    }
    groups.into_iter().map(|(_, g)| g).collect()
}

/// One level's tuning job, as each of its groups of trials sees it.
struct LevelJob<'a> {
    cx: &'a Context<'a>,
    prepared: &'a Prepared,
    key: &'a str,
    level: &'a str,
    /// The level's train options the trials' parameters are set on.
    base: &'a TrainSpec,
    tune: &'a TuneSpec,
    /// The level's progress line, which every epoch of its trials updates.
    bar: &'a crate::pipeline::console::progress::JobBar,
}

/// A tuning trial as it is recorded.
struct TrialOutcome<'a> {
    number: usize,
    params: &'a BTreeMap<String, ParamValue>,
    state: TrialState,
    epochs: Vec<EpochRow>,
    objective: Option<f64>,
    pruned_at: Option<i64>,
    error: Option<String>,
    reports: Vec<TuningReport>,
    /// What trained it (`model::TrainingPath`'s words); None before it trained.
    training_path: Option<String>,
}

impl<'a> TrialOutcome<'a> {
    /// A trial in `state` with nothing trained yet.
    fn new(number: usize, params: &'a BTreeMap<String, ParamValue>, state: TrialState) -> Self {
        Self {
            number,
            params,
            state,
            epochs: Vec::new(),
            objective: None,
            pruned_at: None,
            error: None,
            reports: Vec::new(),
            training_path: None,
        }
    }
}

/// Trains tuning trials that share an architecture as one ensemble (one member each, with its own learning rate
/// and seed), reporting each member's epochs to the study's scheduler, which stops members one by one; then
/// records them all in one transaction, so that a crash leaves the whole group to redo. `waiting`, the trials of the
/// batch's later groups, are recorded as running beside them.
fn run_trials(
    job: &LevelJob,
    study: &mut Study,
    trials: &[TrialToRun],
    waiting: &[TrialToRun],
) -> Result<(), crate::Error> {
    let started = Instant::now();
    let mut store = job.cx.store()?;
    let running: Vec<TrialOutcome> =
        trials.iter().chain(waiting).map(|(n, p)| TrialOutcome::new(*n, p, TrialState::Running)).collect();
    record_trials(&mut store, job, started, &running)?;
    // Parameters that do not make a training spec fail the trial alone.
    let mut members = Vec::new();
    let mut failed = Vec::new();
    for (number, params) in trials {
        match with_params(job.base, params) {
            Ok(t) => members.push((*number, params, TrainSpec { epochs: job.tune.max_epochs, seeds: 1, ..t })),
            Err(reason) => {
                study.tell(*number, TrialResult::Failed(reason.clone()))?;
                failed.push(TrialOutcome {
                    error: Some(reason),
                    ..TrialOutcome::new(*number, params, TrialState::Failed)
                });
            }
        }
    }
    if members.is_empty() {
        return record_trials(&mut store, job, started, &failed).map_err(Into::into);
    }
    let work = TrialsWork {
        level: job.level.to_string(),
        members: members.iter().map(|m| (m.0, m.2.clone())).collect(),
        seeds: members
            .iter()
            .map(|m| member_seed(job.cx.spec().seed, crate::util::rng::streams::TUNING_MEMBERS as usize + m.0))
            .collect(),
        rates: members.iter().map(|m| m.2.learning_rate).collect(),
    };
    let done = train_group(job, study, work)?;
    if let (Some(first), Some(m)) = (done.first(), members.first()) {
        job.cx.note_path(first.path.as_deref(), &m.2, job.prepared, (0, done.len()));
    }
    let mut outcomes = failed;
    for ((number, params, _), m) in members.iter().zip(done) {
        let (result, outcome) = judged(*number, params, m);
        study.tell(*number, result)?;
        outcomes.push(outcome);
    }
    record_trials(&mut store, job, started, &outcomes)?;
    Ok(())
}

/// Records `outcomes` under the level's job in one transaction, each with the seconds since its group `started`.
fn record_trials(
    store: &mut Store,
    job: &LevelJob,
    started: Instant,
    outcomes: &[TrialOutcome],
) -> Result<(), crate::store::StoreError> {
    store.transaction(|tx| {
        for o in outcomes {
            let id = tx.put_tuning_trial(
                job.key,
                &TuningTrialRecord {
                    level: job.level.to_string(),
                    number: o.number as i64,
                    params: serde_json::to_value(o.params).unwrap_or_default(),
                    state: o.state,
                    epochs: o.epochs.len() as i64,
                    pruned_at: o.pruned_at,
                    objective: o.objective,
                    error: o.error.clone(),
                    seconds: Some(started.elapsed().as_secs_f64()),
                    training_path: o.training_path.clone(),
                },
            )?;
            tx.put_tuning_epochs(id, &o.epochs)?;
            tx.put_tuning_reports(id, &o.reports)?;
        }
        Ok::<(), crate::store::StoreError>(())
    })
}

/// Trains the group of trials `work` here or as a Slurm job; the study hears the reports in the order the trainer
/// made them, wherever it runs.
fn train_group(job: &LevelJob, study: &mut Study, work: TrialsWork) -> Result<Vec<MemberDone>, crate::Error> {
    let cx = job.cx;
    let (max, rungs) = (job.tune.max_epochs, crate::pipeline::work::trials::rung_epochs(job.tune));
    let mut judge = |reports: &[Report]| -> Result<Vec<bool>, crate::Error> {
        let pruned: Vec<bool> =
            reports.iter().map(|r| matches!(study.report(r.number, r.step, r.value), Ok(Decision::Prune))).collect();
        if let Some(step) = reports.iter().map(|r| r.step).max() {
            let finished = finished_trials(study);
            job.bar
                .set((finished * max + step) as u64, tuning_line(study, finished, reports, &pruned, step, max, &rungs));
        }
        Ok(pruned)
    };
    match cx.executor.remote() {
        None => crate::pipeline::work::trials::compute_trials(
            cx.spec(),
            &cx.plan.spec_dir,
            &cx.plan.results_dir,
            &cx.objective,
            cx.plan.device,
            &work,
            &mut judge,
        ),
        Some(remote) => {
            let numbers: Vec<String> = work.members.iter().map(|m| m.0.to_string()).collect();
            let bar = cx.progress.part(format!("tune {} trials {}", job.level, numbers.join(",")), "to Slurm");
            let done = remote.run(cx.run, job.key, Work::Trials(work), &mut judge, &bar)?.trials()?;
            bar.finish("done");
            Ok(done)
        }
    }
}

/// `trial 4`, or `trials 4,5`: tuning trials by their numbers.
fn trial_names(numbers: impl Iterator<Item = usize>) -> String {
    let numbers: Vec<String> = numbers.map(|n| n.to_string()).collect();
    match numbers.as_slice() {
        [one] => format!("trial {one}"),
        _ => format!("trials {}", numbers.join(",")),
    }
}

/// Trials of the study that have ended (complete, pruned or failed).
fn finished_trials(study: &Study) -> usize {
    study.trials().iter().filter(|t| t.result.is_some()).count()
}

/// A tuning level's progress after an epoch: `trials 4,5: epoch 3/9 (rung 1 of 2), best 0.0123; 3 done (1 pruned),
/// 2 running`: the trials of the group reporting, the epoch, the highest ASHA rung it reached, the best reported
/// value, and the study's counts (`finished` of its trials have ended).
fn tuning_line(
    study: &Study,
    finished: usize,
    reports: &[Report],
    pruned: &[bool],
    step: usize,
    max: usize,
    rungs: &[usize],
) -> String {
    let rung = match rungs.iter().filter(|&&m| m <= step).count() {
        0 => String::new(),
        r => format!(" (rung {r} of {})", rungs.len()),
    };
    let best = reports.iter().map(|r| r.value).filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min);
    let value =
        if best.is_finite() { format!(", best {}", crate::util::numbers::significant(best, 4)) } else { String::new() };
    let pruned_trials = study.trials().iter().filter(|t| matches!(t.result, Some(TrialResult::Pruned(_)))).count();
    let running = pruned.iter().filter(|p| !**p).count();
    format!(
        "{}: epoch {step}/{max}{rung}{value}; {} done ({pruned_trials} pruned), {running} running",
        trial_names(reports.iter().map(|r| r.number)),
        finished
    )
}

/// How a trained trial ended, as the study hears it and as it is recorded.
fn judged(number: usize, params: &BTreeMap<String, ParamValue>, m: MemberDone) -> (TrialResult, TrialOutcome<'_>) {
    let epochs: Vec<EpochRow> = m.curve.iter().map(epoch_record).collect();
    let (state, result, pruned_at, error) = match &m.end {
        MemberEnd::Diverged { epoch, reason } => (
            TrialState::Failed,
            TrialResult::Failed(format!("diverged at epoch {epoch}: {reason}")),
            None,
            Some(reason.clone()),
        ),
        MemberEnd::Stopped { epoch } if m.pruned => {
            let last = match m.reports.last() {
                Some(r) => r.value.unwrap_or(f64::NAN),
                None => m.curve.last().map_or(f64::NAN, |e| e.val_loss),
            };
            (TrialState::Pruned, TrialResult::Pruned(last), Some(*epoch as i64 + 1), None)
        }
        _ => (TrialState::Complete, TrialResult::Complete(m.objective.unwrap_or(m.best_val_loss)), None, None),
    };
    let objective = match &result {
        TrialResult::Complete(v) | TrialResult::Pruned(v) => Some(*v),
        TrialResult::Failed(_) => None,
    };
    let outcome = TrialOutcome {
        number,
        params,
        state,
        epochs,
        objective,
        pruned_at,
        error,
        reports: m.reports,
        training_path: m.path,
    };
    (result, outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tune::{Direction, NoScheduler, RandomSampler, SearchSpace};

    #[test]
    fn the_tuning_line_names_the_trials_epoch_rung_best_value_and_the_studys_counts() {
        let space = SearchSpace::builder().loguniform("learning_rate", 1e-4, 1e-2).build().unwrap();
        let mut study = Study::new(space, RandomSampler, NoScheduler, Direction::Minimize, 1);
        for result in [TrialResult::Complete(0.5), TrialResult::Pruned(0.9), TrialResult::Complete(0.4)] {
            let t = study.ask().unwrap();
            study.tell(t.number, result).unwrap();
        }
        let reports = [Report { number: 3, step: 4, value: 0.25 }, Report { number: 4, step: 4, value: f64::NAN }];
        let finished = finished_trials(&study);
        assert_eq!(finished, 3, "complete, pruned and complete: all three ended");
        let line = tuning_line(&study, finished, &reports, &[false, true], 4, 9, &[1, 3, 9]);
        assert_eq!(line, "trials 3,4: epoch 4/9 (rung 2 of 3), best 0.2500; 3 done (1 pruned), 1 running");
        let before_a_rung = tuning_line(&study, finished, &reports[1..], &[false], 1, 9, &[3, 9]);
        assert_eq!(before_a_rung, "trial 4: epoch 1/9; 3 done (1 pruned), 1 running");
    }
}
