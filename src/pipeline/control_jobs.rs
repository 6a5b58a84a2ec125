//! Control jobs: the closed-loop trials of each configuration's models (NEMPC), and the baselines (differential PID
//! with tuned gains, analytical NEMPC), each recorded with its IAE, solve times and trajectory.

use std::time::Instant;

use serde::Serialize;

use super::log::log;
use crate::control::{run_trials, states_of_interest, tune_pid, Gains, Pid, Reference, TrialResult, TrialStatus};
use crate::hash::content_key;
use crate::plant::Plant;
use crate::spec::{ControlSpec, ExperimentSpec, PlantSpec};
use crate::store::{
    ControlTrialRecord, Controller, JobKind, JobState, OutcomeState, RunId, SolveTimes, Store, Trajectory, Tx,
};

/// Part of every control job key.
const CONTROL_FORMAT: u32 = 1;

/// The control task every trial of an experiment shares.
pub struct Task {
    pub plant: Box<dyn Plant>,
    pub states: Vec<usize>,
    pub reference: Reference,
    pub x0: Vec<f64>,
}

impl Task {
    pub fn new(spec: &ExperimentSpec, spec_dir: &std::path::Path) -> Result<Self, crate::Error> {
        let plant = crate::plant::build(&spec.plant);
        let states =
            states_of_interest(&spec.control, plant.as_ref()).map_err(|e| crate::Error::BadInput(e.to_string()))?;
        let reference = Reference::new(&spec.control.reference, plant.as_ref(), &states, spec_dir)
            .map_err(|e| crate::Error::BadInput(e.to_string()))?;
        let x0 = plant.default_state();
        Ok(Self { plant, states, reference, x0 })
    }
}

#[derive(Serialize)]
struct BaselineKey<'a> {
    format: u32,
    experiment: &'a str,
    controller: &'a str,
    plant: &'a PlantSpec,
    control: &'a ControlSpec,
    seed: u64,
}

/// The key of a baseline job.
pub fn baseline_key(spec: &ExperimentSpec, controller: &str) -> String {
    let k = BaselineKey {
        format: CONTROL_FORMAT,
        experiment: &spec.name,
        controller,
        plant: &spec.plant,
        control: &spec.control,
        seed: spec.seed,
    };
    format!("baseline/{controller}/{}", content_key(&k))
}

/// The seed of the control trials' measurement noise.
fn control_seed(spec: &ExperimentSpec) -> u64 {
    crate::rng::Rng::new(spec.seed).fork(4).next_u64()
}

/// Tunes the differential PID's gains on the task (when `control.pid.tune`), runs it and records it.
pub fn pid_baseline(
    spec: &ExperimentSpec,
    task: &Task,
    store: &mut Store,
    run: RunId,
) -> Result<(String, bool), crate::Error> {
    let key = baseline_key(spec, "pid");
    if store.job_state(&key)? == Some(JobState::Done) {
        return Ok((key, true));
    }
    store.begin_job(&key, JobKind::Baseline, run)?;
    let started = Instant::now();
    let c = &spec.control;
    let seed = control_seed(spec);
    let plant = task.plant.as_ref();
    let outcome = (|| {
        let (gains, tuning) = if c.pid.tune {
            let t = tune_pid(plant, c, &task.reference, &task.states, &task.x0, seed)?;
            (t.gains, Some(t))
        } else {
            (Gains::from_spec(&c.pid), None)
        };
        let mut pid = Pid::new(plant, &task.states, vec![gains], c.pid.derivative_filter, c.period())?;
        let result = run_trials(plant, &mut pid, c, &task.reference, &task.states, &task.x0, seed)?;
        Ok::<_, crate::control::ControlError>((gains, tuning, result))
    })();
    let (gains, tuning, result) = match outcome {
        Ok(v) => v,
        Err(e) => {
            store.fail_job(&key, &e.to_string())?;
            return Err(crate::Error::Run(e.to_string()));
        }
    };
    let settings = serde_json::json!({
        "kp": gains.kp, "ki": gains.ki, "kd": gains.kd,
        "derivative_filter": c.pid.derivative_filter,
        "tuned": tuning.as_ref().map(|t| serde_json::json!({
            "evaluations": t.evaluations, "initial_iae": t.initial_iae, "tuned_iae": t.iae,
        })),
    });
    let seconds = started.elapsed().as_secs_f64();
    store.transaction(|tx| {
        record_trial(tx, &key, Controller::Pid, None, &result[0], plant, c, settings, seconds)?;
        tx.finish_job(&key, seconds)
    })?;
    log(format!(
        "baseline pid: kp {:.4}, ki {:.4}, kd {:.4}, IAE {:.3}",
        gains.kp, gains.ki, gains.kd, result[0].iae.total
    ));
    Ok((key, false))
}

/// Writes one trial's row and its trajectory (`tracking`: time, the states of interest and their references, the
/// commands) under job `key`.
#[allow(clippy::too_many_arguments)]
pub fn record_trial(
    tx: &Tx,
    key: &str,
    controller: Controller,
    model_job: Option<String>,
    r: &TrialResult,
    plant: &dyn Plant,
    c: &ControlSpec,
    settings: serde_json::Value,
    seconds: f64,
) -> Result<(), crate::store::StoreError> {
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
            on_time_fraction: Some(r.batch_solve.within_period),
            state,
            error,
            settings,
            seconds: Some(seconds),
        },
    )?;
    tx.put_trajectory(key, &tracking(r, plant))?;
    Ok(())
}

/// The trajectory the tracking figure draws: one row per control step.
fn tracking(r: &TrialResult, plant: &dyn Plant) -> Trajectory {
    let t = &r.trajectory;
    let (nx, nu, n) = (plant.state_dim(), plant.input_dim(), r.states.len());
    let rows = t.time.len();
    let state_ix: Vec<usize> =
        r.states.iter().map(|name| plant.states().iter().position(|s| s.name == name).unwrap_or(0)).collect();
    let mut columns = vec!["time".to_string()];
    columns.extend(r.states.iter().cloned());
    columns.extend(r.states.iter().map(|s| format!("{s}_ref")));
    columns.extend(plant.inputs().iter().map(|s| s.name.to_string()));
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
    Trajectory { name: "tracking".into(), columns, data }
}
