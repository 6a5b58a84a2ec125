//! What the control stage's baselines compute on a task, apart from recording it: the differential PID (its gains
//! tuned on the task when `control.pid.tune`) and the analytical model NEMPC runs on (the spec's own simulator).
//! The dry run times the same code.

use std::sync::Arc;

use crate::control::{run_trials, tune_pid, AnalyticalModel, ClosedLoopResult, ControlError, Gains, Pid, PidTuning};
use crate::pipeline::work::control_task::Task;
use crate::plant::Plant;
use crate::spec::{ControlSpec, ExperimentSpec};

/// What the PID baseline computes on `task` under control settings `c`: its gains (tuned when `c.pid.tune`), the
/// tuning, and its trials.
pub(crate) fn pid_trial(
    task: &Task,
    c: &ControlSpec,
    seed: u64,
) -> Result<(Gains, Option<PidTuning>, Vec<ClosedLoopResult>), ControlError> {
    let plant = task.plant.as_ref();
    let (gains, tuning) = if c.pid.tune {
        let t = tune_pid(plant, c, &task.reference, &task.states, &task.x0, seed)?;
        (t.gains, Some(t))
    } else {
        (Gains::from_spec(&c.pid), None)
    };
    let mut pid = Pid::new(plant, &task.states, &c.pid.joints, vec![gains], c.pid.derivative_filter, c.period())?;
    let result = run_trials(plant, &mut pid, c, &task.reference, &task.states, &task.x0, seed)?;
    Ok((gains, tuning, result))
}

/// The analytical baseline's model: the spec's own simulator, stepped at the control period. NEMPC with it is the
/// best a learned model can hope for.
pub(crate) fn analytical_model(spec: &ExperimentSpec) -> Result<AnalyticalModel, crate::Error> {
    let c = &spec.control;
    let plant: Arc<dyn Plant> = Arc::from(spec.plant.simulator().ok_or_else(|| {
        crate::pipeline::PipelineError::NoBaseline { reason: spec.plant.no_simulator().unwrap_or_default() }
    })?);
    Ok(AnalyticalModel::new(plant, c.period(), c.substeps, 1))
}
