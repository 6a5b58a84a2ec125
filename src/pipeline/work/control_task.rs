//! The control task of an experiment (its plant, states of interest, reference and start) and a planner's trials on
//! it (NEMPC, MPPI or CEM): what the control stage, tuning's closed-loop objective and `moldy control` share, so
//! that the same checkpoints give the same trials from each.

use std::ops::ControlFlow;

use crate::control::{states_of_interest, ClosedLoopResult, Reference};
use crate::pipeline::error::PipelineError;
use crate::plant::Plant;
use crate::spec::{ControllerChoice, ExperimentSpec};
use crate::util::rng::streams;

/// The control task every trial of an experiment shares.
pub struct Task {
    pub plant: Box<dyn Plant>,
    pub robot: crate::plant::Robot,
    pub states: Vec<usize>,
    pub reference: Reference,
    pub x0: Vec<f64>,
}

impl Task {
    pub fn new(spec: &ExperimentSpec, spec_dir: &std::path::Path) -> Result<Self, crate::Error> {
        let plant = spec.plant.simulator().ok_or_else(|| PipelineError::NoSimulator {
            needed_by: "control trials",
            reason: spec.plant.no_simulator().unwrap_or_default(),
        })?;
        let robot = crate::plant::Robot::of(plant.as_ref());
        let states = states_of_interest(&spec.control, &robot).map_err(PipelineError::ControlSetup)?;
        let reference =
            Reference::new(&spec.control.reference, &robot, &states, spec_dir).map_err(PipelineError::ControlSetup)?;
        let x0 = plant.default_state();
        Ok(Self { plant, robot, states, reference, x0 })
    }
}

/// The seed of the control trials' measurement noise.
pub(crate) fn control_seed(spec: &ExperimentSpec) -> u64 {
    crate::util::rng::Rng::new(spec.seed).fork(streams::CONTROL).next_u64()
}

/// The seeds of `controller` for a configuration's `trials` models, model k's from the experiment seed, the
/// controller's stream and k: `moldy control` with a study's checkpoints in its order repeats the study's trials.
pub fn planner_seeds(spec: &ExperimentSpec, controller: ControllerChoice, trials: usize) -> Vec<u64> {
    let stream = planner_stream(spec, controller);
    (0..trials).map(|k| stream.fork(k as u64).next_u64()).collect()
}

/// The seed of `controller` planning on the true plant (the analytical baseline).
pub fn analytical_seed(spec: &ExperimentSpec, controller: ControllerChoice) -> u64 {
    planner_stream(spec, controller).fork(streams::ANALYTICAL).next_u64()
}

fn planner_stream(spec: &ExperimentSpec, controller: ControllerChoice) -> crate::util::rng::Rng {
    let id = match controller {
        ControllerChoice::Nempc => streams::NEMPC,
        ControllerChoice::Mppi => streams::MPPI,
        ControllerChoice::Cem => streams::CEM,
    };
    crate::util::rng::Rng::new(spec.seed).fork(id)
}

/// `controller` over `model` (one member per trial, trial k seeded by `seeds[k]`) on the experiment's control
/// task; `observer` sees every step and may stop the trials (`Error::Interrupted`).
pub fn planner_trials(
    spec: &ExperimentSpec,
    task: &Task,
    controller: ControllerChoice,
    model: Box<dyn crate::control::RolloutModel>,
    seeds: &[u64],
    observer: &mut dyn FnMut(usize, usize) -> ControlFlow<()>,
) -> Result<Vec<ClosedLoopResult>, crate::Error> {
    let c = &spec.control;
    let mut planner = crate::control::planner(controller, model, c, task.plant.bounds(), &task.states, seeds)
        .map_err(PipelineError::ControlSetup)?;
    let closed_loop = crate::control::ClosedLoop {
        plant: task.plant.as_ref(),
        spec: c,
        reference: &task.reference,
        states: &task.states,
        x0: &task.x0,
    };
    // One noise stream per trial, as `run_trials` gives them.
    let streams: Vec<u64> = (0..planner.trials() as u64).collect();
    closed_loop.run_observed(planner.as_mut(), control_seed(spec), &streams, observer).map_err(|e| match e {
        crate::control::ControlError::Stopped { .. } => crate::Error::Interrupted,
        e => crate::Error::Control(e),
    })
}
