//! The controllers live control drives: NEMPC, MPPI or CEM on a learned model (with delay compensation), the
//! differential PID, and a data-collection schedule replayed open-loop. Each is built on the solver thread from
//! parts that are Send.

use crate::control::{ControlError, Controller, Gains, LearnedRollout, Pid, Planner, Reference};
use crate::model::LearnedModel;
use crate::plant::Plant;
use crate::spec::ControlSpec;

use super::worker::{ControllerFactory, LiveController};

/// A planner planning from its model's prediction of the state one period ahead: where the robot will be when the
/// command solved now lands.
struct Ahead {
    planner: Box<dyn Planner>,
    period: f64,
}

impl Controller for Ahead {
    fn name(&self) -> String {
        self.planner.name()
    }

    fn trials(&self) -> usize {
        self.planner.trials()
    }

    fn act(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        applied: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, ControlError> {
        let predicted = self.planner.predict(measured, applied)?;
        self.planner.act(step, t + self.period, &predicted, applied, reference)
    }

    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        self.planner.plan_ahead()
    }
}

/// The `control.controller` planner (NEMPC, MPPI or CEM) on `model` (its first member), seeded by `seed`, states
/// of interest `states`; with `compensate`, it plans from the state one period ahead.
pub fn planner(
    model: LearnedModel,
    control: ControlSpec,
    bounds: crate::plant::Bounds,
    states: Vec<usize>,
    seed: u64,
    compensate: bool,
) -> ControllerFactory {
    Box::new(move || {
        let kind = control.controller;
        let rollout = Box::new(LearnedRollout::for_spec(model, control.precision(kind)));
        let planner = crate::control::planner(kind, rollout, &control, &bounds, &states, &[seed])?;
        let controller: Box<dyn Controller> =
            if compensate { Box::new(Ahead { planner, period: control.period() }) } else { planner };
        Ok(LiveController { controller, compensates_delay: compensate })
    })
}

/// The PID with `gains` on `plant` (which names its joints), states of interest `states`.
pub fn pid(
    plant: Box<dyn Plant>,
    gains: Gains,
    control: &ControlSpec,
    states: Vec<usize>,
) -> Result<ControllerFactory, ControlError> {
    // Built here, so that a robot the PID does not know is refused before anything moves.
    let pid = Pid::new(
        plant.as_ref(),
        &states,
        &control.pid.joints,
        vec![gains],
        control.pid.derivative_filter,
        control.period(),
    )?;
    Ok(Box::new(move || Ok(LiveController { controller: Box::new(pid), compensates_delay: false })))
}

/// A command schedule replayed open-loop, one row per period (the last held): data collection over the link.
struct Schedule {
    rows: Vec<Vec<f64>>,
    /// The step of the last `act`.
    step: usize,
}

impl Schedule {
    fn row(&self, step: usize) -> Vec<f64> {
        self.rows[step.min(self.rows.len() - 1)].clone()
    }
}

impl Controller for Schedule {
    fn name(&self) -> String {
        "schedule".into()
    }

    fn trials(&self) -> usize {
        1
    }

    fn act(&mut self, step: usize, _: f64, _: &[f64], _: &[f64], _: &Reference) -> Result<Vec<f64>, ControlError> {
        self.step = step;
        Ok(self.row(step))
    }

    /// The next four rows: a missed deadline replays the schedule as it was written.
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        (1..=4).map(|i| self.row(self.step + i)).collect()
    }
}

/// Replays `rows` (each one command, one per period).
pub fn schedule(rows: Vec<Vec<f64>>) -> Result<ControllerFactory, ControlError> {
    if rows.is_empty() {
        return Err(ControlError::Setup("the schedule has no rows".into()));
    }
    Ok(Box::new(move || {
        Ok(LiveController { controller: Box::new(Schedule { rows, step: 0 }), compensates_delay: false })
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn reference() -> Reference {
        let robot = crate::plant::Robot::of(&crate::plant::Pendulum::default());
        let spec =
            crate::spec::ReferenceSpec::Steps(crate::spec::StepsReference { points: vec![vec![0.0]], hold: 1.0 });
        Reference::new(&spec, &robot, &[1], Path::new(".")).unwrap()
    }

    #[test]
    fn a_schedule_plays_its_rows_and_plans_the_next_four_holding_the_last() {
        let rows: Vec<Vec<f64>> = (0..6).map(|i| vec![i as f64]).collect();
        let live = schedule(rows).unwrap()().unwrap();
        assert!(!live.compensates_delay);
        let mut c = live.controller;
        let r = reference();
        assert_eq!(c.act(0, 0.0, &[0.0, 0.0], &[0.0], &r).unwrap(), [0.0]);
        assert_eq!(c.plan_ahead(), [[1.0], [2.0], [3.0], [4.0]]);
        assert_eq!(c.act(3, 0.3, &[0.0, 0.0], &[0.0], &r).unwrap(), [3.0]);
        assert_eq!(c.plan_ahead(), [[4.0], [5.0], [5.0], [5.0]], "the last row is held");
        assert!(schedule(Vec::new()).is_err());
    }
}
