//! The controllers live control drives: NEMPC on a learned model (with delay compensation), the differential PID,
//! and a data-collection schedule replayed open-loop. Each is built on the solver thread from parts that are Send.

use crate::control::{ControlError, Controller, Gains, LearnedRollout, Nempc, Pid, Reference};
use crate::model::LearnedModel;
use crate::plant::Plant;
use crate::spec::ControlSpec;

use super::session::{ControllerFactory, LiveController, Solution};

/// NEMPC on one learned model; with `compensate`, it plans from the model's state one period ahead.
struct NempcLive {
    nempc: Nempc,
    compensate: bool,
    period: f64,
    nu: usize,
}

impl LiveController for NempcLive {
    fn name(&self) -> String {
        Controller::name(&self.nempc)
    }

    fn compensates_delay(&self) -> bool {
        self.compensate
    }

    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        applied: &[f64],
        reference: &Reference,
    ) -> Result<Solution, ControlError> {
        let (x, t) = if self.compensate {
            (self.nempc.predict(measured, applied)?, t + self.period)
        } else {
            (measured.to_vec(), t)
        };
        let command = self.nempc.act(step, t, &x, applied, reference)?;
        // Entry 0 of the plan is this command; the rest are the periods after it.
        let plan = self.nempc.plan().chunks_exact(self.nu).skip(1).map(<[f64]>::to_vec).collect();
        Ok(Solution { command, plan })
    }
}

/// The NEMPC of `control.nempc` on `model` (its first member), seeded by `seed`, states of interest `states`.
pub fn nempc(
    model: LearnedModel,
    control: ControlSpec,
    bounds: crate::plant::Bounds,
    states: Vec<usize>,
    seed: u64,
    compensate: bool,
) -> ControllerFactory {
    Box::new(move || {
        let nu = model.input_dim;
        let rollout = Box::new(LearnedRollout::for_spec(model, control.nempc.precision));
        let nempc = Nempc::new(rollout, &control, &bounds, &states, &[seed])?;
        Ok(Box::new(NempcLive { nempc, compensate, period: control.period(), nu }) as Box<dyn LiveController>)
    })
}

/// The differential PID.
struct PidLive {
    pid: Pid,
}

impl LiveController for PidLive {
    fn name(&self) -> String {
        Controller::name(&self.pid)
    }

    fn compensates_delay(&self) -> bool {
        false
    }

    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        applied: &[f64],
        reference: &Reference,
    ) -> Result<Solution, ControlError> {
        let command = self.pid.act(step, t, measured, applied, reference)?;
        Ok(Solution { command, plan: Vec::new() })
    }
}

/// The PID with `gains` on `plant` (which names its joints), states of interest `states`.
pub fn pid(
    plant: Box<dyn Plant>,
    gains: Gains,
    control: &ControlSpec,
    states: Vec<usize>,
) -> Result<ControllerFactory, ControlError> {
    // Built here, so that a robot the PID does not know is refused before anything moves.
    let pid = Pid::new(plant.as_ref(), &states, vec![gains], control.pid.derivative_filter, control.period())?;
    Ok(Box::new(move || Ok(Box::new(PidLive { pid }) as Box<dyn LiveController>)))
}

/// A command schedule replayed open-loop, one row per period (the last held): data collection over the link.
struct ScheduleLive {
    rows: Vec<Vec<f64>>,
}

impl LiveController for ScheduleLive {
    fn name(&self) -> String {
        "schedule".into()
    }

    fn compensates_delay(&self) -> bool {
        false
    }

    fn solve(&mut self, step: usize, _: f64, _: &[f64], _: &[f64], _: &Reference) -> Result<Solution, ControlError> {
        let at = |i: usize| self.rows[i.min(self.rows.len() - 1)].clone();
        Ok(Solution { command: at(step), plan: (1..=4).map(|i| at(step + i)).collect() })
    }
}

/// Replays `rows` (each one command, one per period).
pub fn schedule(rows: Vec<Vec<f64>>) -> Result<ControllerFactory, ControlError> {
    if rows.is_empty() {
        return Err(ControlError::Setup("the schedule has no rows".into()));
    }
    Ok(Box::new(move || Ok(Box::new(ScheduleLive { rows }) as Box<dyn LiveController>)))
}
