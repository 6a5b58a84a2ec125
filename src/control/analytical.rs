//! `AnalyticalModel`: the ground-truth plant as a planner's model ("analytical NEMPC", the best any learned model
//! can do), stepped on the host in f64 as the trial runner steps it: RK4 with the spec's substeps at the control
//! period, or the simulator's own steps (MuJoCo's, on copies of its data).

use std::sync::{Arc, Mutex};

use tch::{Device, Kind, Tensor};

use crate::control::rollout::RolloutModel;
use crate::plant::{Instances, Plant};

/// The plant stepped exactly as the trial runner steps it, for `members` trials.
pub struct AnalyticalModel {
    plant: Arc<dyn Plant>,
    period: f64,
    substeps: usize,
    members: usize,
    /// Copies of the plant, one per candidate, kept between calls so that a simulator's are made once.
    copies: Mutex<Box<dyn Instances>>,
}

impl AnalyticalModel {
    /// `period` s per step in `substeps` RK4 steps (the closed loop's own discretization, so that the model is
    /// exact), serving `members` trials.
    pub fn new(plant: Arc<dyn Plant>, period: f64, substeps: usize, members: usize) -> Self {
        let copies = Mutex::new(plant.instances(&[]));
        Self { plant, period, substeps: substeps.max(1), members, copies }
    }

    /// Puts the copies at the states `x` (rows × nx) and hands them to `each` for steps 0 … steps − 1.
    fn run(&self, x: &[f64], steps: usize, mut each: impl FnMut(usize, &mut dyn Instances)) {
        let mut copies = self.copies.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        copies.reset(x);
        for i in 0..steps {
            each(i, copies.as_mut());
        }
    }
}

/// The values of `t` as f64, in order.
fn host(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(&t.to_kind(Kind::Double).contiguous().view([-1])).expect("analytical model: f64 values")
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
        let (shape, us) = (x.size(), host(u));
        let mut next = Vec::new();
        self.run(&host(x), 1, |_, copies| {
            copies.step(None, &us, self.period, self.substeps);
            next = copies.states().to_vec();
        });
        Tensor::from_slice(&next).view(shape.as_slice())
    }

    /// Each candidate's copy carries its whole state through the horizon (a simulator's unobserved parts too),
    /// rather than being put back at the observed state at every step.
    fn rollout(&self, x0: &Tensor, u: &Tensor) -> Tensor {
        let size = u.size();
        let (horizon, nu, nx) = (size[2] as usize, size[3] as usize, self.state_dim());
        let rows = (size[0] * size[1]) as usize;
        let us = host(u);
        let mut out = vec![0.0; rows * horizon * nx];
        let mut step_u = vec![0.0; rows * nu];
        self.run(&host(x0), horizon, |h, copies| {
            for r in 0..rows {
                step_u[r * nu..(r + 1) * nu].copy_from_slice(&us[(r * horizon + h) * nu..(r * horizon + h + 1) * nu]);
            }
            copies.step(None, &step_u, self.period, self.substeps);
            for (r, x) in copies.states().chunks_exact(nx).enumerate() {
                out[(r * horizon + h) * nx..(r * horizon + h + 1) * nx].copy_from_slice(x);
            }
        });
        Tensor::from_slice(&out).view([size[0], size[1], size[2], nx as i64])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Pendulum, Rk4};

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
        let pendulum = Pendulum::default();
        Rk4::new().step(&pendulum, &mut expect, &u, 0.02, 3);
        assert_eq!(got, expect);

        // Three steps under commands that change per step.
        let us: Vec<f64> = (0..12).map(|i| (i as f64 * 0.37).sin()).collect();
        let u_all = Tensor::from_slice(&us).view([2, 2, 3, 1]);
        let states = model.rollout(&x, &u_all);
        assert_eq!(states.size(), [2, 2, 3, 2]);
        for row in 0..4 {
            let mut xr = x0[2 * row..2 * row + 2].to_vec();
            for h in 0..3 {
                Rk4::new().step(&pendulum, &mut xr, &us[row * 3 + h..row * 3 + h + 1], 0.02, 3);
                let (e, p) = (row as i64 / 2, row as i64 % 2);
                for (j, v) in xr.iter().enumerate() {
                    assert_eq!(states.double_value(&[e, p, h as i64, j as i64]), *v, "row {row} step {h}");
                }
            }
        }
    }
}
