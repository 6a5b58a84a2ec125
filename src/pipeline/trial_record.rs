//! How a closed-loop trial is recorded, wherever it ran: its row (IAE, solve times, settings with the number of
//! trials that shared each solve) and the trajectory the tracking figure draws. The control stage records its
//! NEMPC trials and baselines so, and `moldy live` its live trials.

use crate::control::{ClosedLoopResult, TrialStatus};
use crate::plant::Robot;
use crate::spec::{ControlSpec, ControllerChoice};
use crate::store::{ControlTrialRecord, ControllerKind, OutcomeState, SolveTimes, TrajectoryTable, Tx};

/// The store's name of `controller` planning on a learned model.
pub fn learned_kind(controller: ControllerChoice) -> ControllerKind {
    match controller {
        ControllerChoice::Nempc => ControllerKind::Nempc,
        ControllerChoice::Mppi => ControllerKind::Mppi,
        ControllerChoice::Cem => ControllerKind::Cem,
    }
}

/// What the trials of `controller` record as their settings: NEMPC's section as it always was; another planner's
/// section with the cost it plans on (NEMPC's `q`, `r` and `terminal_weight`).
pub fn planner_settings(c: &ControlSpec, controller: ControllerChoice) -> serde_json::Value {
    let cost = || serde_json::json!({ "q": c.nempc.q, "r": c.nempc.r, "terminal_weight": c.nempc.terminal_weight });
    match controller {
        ControllerChoice::Nempc => serde_json::to_value(&c.nempc).unwrap_or_default(),
        ControllerChoice::Mppi => serde_json::json!({ "mppi": c.mppi, "cost": cost() }),
        ControllerChoice::Cem => serde_json::json!({ "cem": c.cem, "cost": cost() }),
    }
}

/// One closed-loop trial as `record_trial` records it.
pub struct FinishedTrial<'a> {
    pub controller: ControllerKind,
    /// The train job of the model the controller planned on (none for a baseline or the PID).
    pub model_job: Option<String>,
    pub result: &'a ClosedLoopResult,
    /// The controller's settings, as the trial's row keeps them.
    pub settings: serde_json::Value,
    /// What the trial took, as its job records it.
    pub seconds: f64,
}

/// Writes one trial's row and its trajectory (`tracking`: time, the states of interest and their references, the
/// commands) under job `key`.
pub fn record_trial(
    tx: &Tx,
    key: &str,
    trial: FinishedTrial,
    robot: &Robot,
    c: &ControlSpec,
) -> Result<(), crate::store::StoreError> {
    let FinishedTrial { controller, model_job, result: r, settings, seconds } = trial;
    let (state, error) = match &r.status {
        TrialStatus::Ok => (OutcomeState::Ok, None),
        TrialStatus::Failed { step, reason } => (OutcomeState::Failed, Some(format!("step {step}: {reason}"))),
    };
    let ok = state == OutcomeState::Ok;
    tx.put_control_trial(
        key,
        &ControlTrialRecord {
            controller,
            model_job,
            steps: r.iae.steps as i64,
            dt: c.period(),
            states: r.states.clone(),
            iae_per_state: ok.then(|| r.iae.per_state.clone()),
            total_iae: ok.then_some(r.iae.total),
            iae_time_normalized: ok.then_some(r.iae.total_seconds),
            solve: Some(SolveTimes { mean: r.solve.mean, p50: r.solve.p50, p99: r.solve.p99, max: r.solve.max }),
            on_time_fraction: Some(r.solve.within_period),
            state,
            error,
            settings: with_lockstep(settings, r.lockstep),
            seconds: Some(seconds),
        },
    )?;
    tx.put_trajectory(key, &tracking(r, robot))?;
    Ok(())
}

/// `settings` with `lockstep_trials`: how many trials each recorded solve served (its time is theirs together).
fn with_lockstep(mut settings: serde_json::Value, lockstep: usize) -> serde_json::Value {
    if let Some(map) = settings.as_object_mut() {
        map.insert("lockstep_trials".into(), lockstep.into());
    }
    settings
}

/// `with_lockstep` undone: how many trials shared the solves of a trial recorded with `settings`, when its other
/// settings are `expected`; None when they are not.
pub(super) fn lockstep_of(settings: &str, expected: &serde_json::Value) -> Option<usize> {
    let mut v: serde_json::Value = serde_json::from_str(settings).ok()?;
    let lockstep = v.as_object_mut()?.remove("lockstep_trials").and_then(|l| l.as_u64()).unwrap_or(1);
    (v == *expected).then_some(lockstep.max(1) as usize)
}

/// The trajectory the tracking figure draws: one row per control step.
fn tracking(r: &ClosedLoopResult, robot: &Robot) -> TrajectoryTable {
    let t = &r.trajectory;
    let (nx, nu, n) = (robot.state_dim(), robot.input_dim(), r.states.len());
    let rows = t.time.len();
    let state_ix: Vec<usize> =
        r.states.iter().map(|name| robot.states.iter().position(|s| &s.name == name).unwrap_or(0)).collect();
    let mut columns = vec!["time".to_string()];
    columns.extend(r.states.iter().cloned());
    columns.extend(r.states.iter().map(|s| format!("{s}_ref")));
    columns.extend(robot.input_names());
    columns.push("solve_seconds".into());
    let mut data = Vec::with_capacity(rows * columns.len());
    for i in 0..rows {
        data.push(t.time[i] as f32);
        data.extend(state_ix.iter().map(|&s| t.state[i * nx + s] as f32));
        data.extend((0..n).map(|j| t.reference[i * n + j] as f32));
        // The last row has no command after it: repeat the previous one (zero-order hold).
        let ci = i.min(rows.saturating_sub(2));
        data.extend((0..nu).map(|j| t.command.get(ci * nu + j).copied().unwrap_or(f64::NAN) as f32));
        data.push(t.solve_seconds.get(i).copied().unwrap_or(0.0) as f32);
    }
    TrajectoryTable { name: "tracking".into(), columns, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lockstep_count_written_with_the_settings_is_read_back_for_the_same_settings_only() {
        let nempc = serde_json::json!({"population": 50, "horizon": 10});
        let recorded = with_lockstep(nempc.clone(), 4).to_string();
        assert_eq!(lockstep_of(&recorded, &nempc), Some(4));
        // Settings recorded before the count existed served one trial each.
        assert_eq!(lockstep_of(&nempc.to_string(), &nempc), Some(1));
        let other = serde_json::json!({"population": 60, "horizon": 10});
        assert_eq!(lockstep_of(&recorded, &other), None);
        assert_eq!(lockstep_of("not json", &nempc), None);
    }
}
