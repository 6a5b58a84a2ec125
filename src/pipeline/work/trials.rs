//! A tuning group's job: its trials trained as one ensemble, every epoch's report judged by the study's scheduler
//! (here, or across a Slurm job's files), and the complete trials' objectives evaluated. What a tuning group
//! computes, wherever it runs.

use crate::model::{EpochReport, MemberEnd};
use crate::pipeline::console::interrupt;
use crate::pipeline::error::PipelineError;
use crate::pipeline::work::job::{Judge, MemberDone, Report, TrialsWork};
use crate::pipeline::work::objective::{TrialModel, TrialObjective};
use crate::spec::{ExperimentSpec, TrainSpec, TuneSpec};
use crate::store::TuningReport;

/// Trains the tuning trials of `work` as one ensemble, asking `judge` about every report (the study's scheduler,
/// here or across a Slurm job's files), and evaluates the complete trials' objectives. What a tuning group
/// computes, wherever it runs.
pub(crate) fn compute_trials(
    spec: &ExperimentSpec,
    spec_dir: &std::path::Path,
    results_dir: &std::path::Path,
    objective: &TrialObjective,
    device: tch::Device,
    work: &TrialsWork,
    judge: &mut Judge,
) -> Result<Vec<MemberDone>, crate::Error> {
    let tune = spec.tune.as_ref().ok_or(PipelineError::NoTuneSection)?;
    let members = &work.members;
    let Some(train_spec) = members.first().map(|m| m.1.clone()) else { return Ok(Vec::new()) };
    let prepared = crate::data::prepare(spec, spec_dir, results_dir)?;
    // An IAE objective costs a rollout or a control trial, so it is evaluated only where ASHA decides.
    let rungs = rung_epochs(tune);
    let mut pruned = vec![false; members.len()];
    let mut reports: Vec<Vec<TuningReport>> = vec![Vec::new(); members.len()];
    let mut failure: Option<crate::Error> = None;
    let evaluate = |network: &crate::model::Network, k: usize, member: &TrainSpec| {
        let candidate = TrialModel { train: member, network, member: k, seed: work.seeds[k] };
        objective.evaluate(spec, &prepared, candidate, device)
    };
    let mut observer = |r: &EpochReport| {
        let step = r.epoch + 1;
        let mut stop = vec![interrupt::requested(); r.records.len()];
        let mut asked: Vec<(usize, Report)> = Vec::new();
        for (k, rec) in r.records.iter().enumerate() {
            let Some(rec) = rec else { continue };
            let value = if objective.is_validation_loss() {
                rec.val_loss
            } else if rungs.contains(&step) && failure.is_none() {
                match evaluate(r.network, k - r.first, &members[k].1) {
                    Ok(v) => {
                        reports[k].push(TuningReport { step: step as i64, value: Some(v) });
                        v
                    }
                    Err(e) => {
                        failure = Some(e);
                        stop[k] = true;
                        continue;
                    }
                }
            } else {
                continue;
            };
            asked.push((k, Report { number: members[k].0, step, value }));
        }
        if !asked.is_empty() {
            let batch: Vec<Report> = asked.iter().map(|a| a.1).collect();
            match judge(&batch) {
                Ok(decisions) => {
                    for ((k, _), prune) in asked.iter().zip(decisions) {
                        pruned[*k] |= prune;
                        stop[*k] |= prune;
                    }
                }
                Err(e) => {
                    failure.get_or_insert(e);
                }
            }
        }
        if failure.is_some() {
            for (k, _) in &asked {
                stop[*k] = true;
            }
        }
        stop
    };
    let trained = crate::model::Training::new(&prepared.dataset, &train_spec, &work.seeds, device)
        .learning_rates(&work.rates)
        .run(&mut observer)?;
    if interrupt::requested() || matches!(failure, Some(crate::Error::Interrupted)) {
        // Left `running`: the next run redoes these trials with their own parameters.
        return Err(crate::Error::Interrupted);
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let mut done = Vec::with_capacity(members.len());
    for (k, (_, member)) in members.iter().enumerate() {
        let m = &trained.members[k];
        // The model a complete trial stands for is its best-epoch one, as downstream.
        let complete = match m.end {
            MemberEnd::Diverged { .. } => false,
            MemberEnd::Stopped { .. } => !pruned[k],
            MemberEnd::Finished => true,
        };
        let objective = if complete && !objective.is_validation_loss() {
            Some(evaluate(&trained.network, k, member)?)
        } else {
            None
        };
        done.push(MemberDone {
            curve: m.curve.clone(),
            end: m.end.clone(),
            pruned: pruned[k],
            reports: std::mem::take(&mut reports[k]),
            objective,
            best_val_loss: m.best_val_loss,
            path: Some(trained.path.to_string()),
        });
    }
    Ok(done)
}

/// The epochs after which ASHA judges a trial (its first report at or past each rung's milestone).
pub(crate) fn rung_epochs(tune: &TuneSpec) -> Vec<usize> {
    match &tune.scheduler {
        crate::spec::SchedulerSpec::Asha(a) => asha_rungs(a.grace_period, a.reduction_factor, tune.max_epochs),
        _ => Vec::new(),
    }
}

/// The epochs after which an ASHA scheduler of these settings judges a trial: the ceiling of each rung's milestone.
pub(crate) fn asha_rungs(grace: usize, eta: f64, max_epochs: usize) -> Vec<usize> {
    crate::tune::Asha::new(grace, eta, max_epochs)
        .map(|asha| asha.milestones().iter().map(|m| m.ceil() as usize).collect())
        .unwrap_or_default()
}
