//! `AnalyticalModel`: the ground-truth plant as NEMPC's model ("analytical NEMPC", the best any learned model can
//! do): f64 RK4 on the host with the spec's substeps at the control period.

use std::sync::Arc;

use tch::{Device, Kind, Tensor};

use crate::control::rollout::RolloutModel;
use crate::plant::{Plant, Rk4};

/// The plant integrated exactly as the trial runner integrates it, for `members` trials.
pub struct AnalyticalModel {
    plant: Arc<dyn Plant>,
    period: f64,
    substeps: usize,
    members: usize,
}

impl AnalyticalModel {
    /// `period` s per step in `substeps` RK4 steps (the closed loop's own discretization, so that the model is
    /// exact), serving `members` trials.
    pub fn new(plant: Arc<dyn Plant>, period: f64, substeps: usize, members: usize) -> Self {
        Self { plant, period, substeps: substeps.max(1), members }
    }
}

impl RolloutModel for AnalyticalModel {
    fn name(&self) -> String {
        "analytical".into()
    }
    fn members(&self) -> usize {
        self.members
    }
    fn state_dim(&self) -> usize {
        self.plant.state_dim()
    }
    fn input_dim(&self) -> usize {
        self.plant.input_dim()
    }
    fn device(&self) -> Device {
        Device::Cpu
    }
    fn kind(&self) -> Kind {
        Kind::Double
    }

    fn step(&self, x: &Tensor, u: &Tensor) -> Tensor {
        let shape = x.size();
        let flat = |t: &Tensor| Vec::<f64>::try_from(&t.to_kind(Kind::Double).contiguous().view([-1]));
        let mut xs = flat(x).expect("analytical model: states convert to f64");
        let us = flat(u).expect("analytical model: commands convert to f64");
        Rk4::new().step(self.plant.as_ref(), &mut xs, &us, self.period, self.substeps);
        Tensor::from_slice(&xs).view(shape.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::Pendulum;

    #[test]
    fn a_step_equals_the_trial_runners_rk4_and_the_rollout_chains_steps() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let model = AnalyticalModel::new(plant.clone(), 0.02, 3, 2);
        // Two members × two candidates with distinct states and torques.
        let x0 = [0.1, 0.2, -0.3, 0.4, 0.5, -0.6, 0.0, 1.0];
        let u = [0.5, -1.0, 2.0, 0.0];
        let x = Tensor::from_slice(&x0).view([2, 2, 2]);
        let got = Vec::<f64>::try_from(&model.step(&x, &Tensor::from_slice(&u).view([2, 2, 1])).view([-1])).unwrap();
        let mut expect = x0.to_vec();
        Rk4::new().step(plant.as_ref(), &mut expect, &u, 0.02, 3);
        assert_eq!(got, expect);

        // Three steps under commands that change per step.
        let us: Vec<f64> = (0..12).map(|i| (i as f64 * 0.37).sin()).collect();
        let u_all = Tensor::from_slice(&us).view([2, 2, 3, 1]);
        let states = model.rollout(&x, &u_all);
        assert_eq!(states.size(), [2, 2, 3, 2]);
        for row in 0..4 {
            let mut xr = x0[2 * row..2 * row + 2].to_vec();
            for h in 0..3 {
                Rk4::new().step(plant.as_ref(), &mut xr, &us[row * 3 + h..row * 3 + h + 1], 0.02, 3);
                let (e, p) = (row as i64 / 2, row as i64 % 2);
                for (j, v) in xr.iter().enumerate() {
                    assert_eq!(states.double_value(&[e, p, h as i64, j as i64]), *v, "row {row} step {h}");
                }
            }
        }
    }
}
