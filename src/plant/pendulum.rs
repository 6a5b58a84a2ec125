//! The inverted pendulum: a point mass on a massless rod, driven by a torque at the pivot. The small, well-understood
//! plant on which the learning and control pipeline is checked before it meets the Grub.

use crate::plant::dynamics::{Bounds, Instances, Ode, Plant, Signal};
use crate::plant::rk4::OdeInstances;
use std::f64::consts::PI;

static STATES: [Signal; 2] = [Signal { name: "theta_dot", unit: "rad/s" }, Signal { name: "theta", unit: "rad" }];
static INPUTS: [Signal; 1] = [Signal { name: "torque", unit: "N·m" }];

/// Physical constants of the pendulum; the moment of inertia about the pivot is m l².
#[derive(Clone, Debug, PartialEq)]
pub struct PendulumParams {
    /// kg
    pub mass: f64,
    /// Pivot to mass, m.
    pub length: f64,
    /// Viscous friction at the pivot, N·m·s/rad.
    pub damping: f64,
    /// m/s²
    pub gravity: f64,
}

impl Default for PendulumParams {
    fn default() -> Self {
        Self { mass: 0.2, length: 1.0, damping: 0.1, gravity: 9.81 }
    }
}

/// State [θ̇, θ] with θ = 0 upright and positive θ the direction positive torque drives; I θ̈ = τ − b θ̇ + m g l sin θ.
#[derive(Clone, Debug)]
pub struct Pendulum {
    params: PendulumParams,
    bounds: Bounds,
}

impl Pendulum {
    pub fn new(params: PendulumParams) -> Self {
        // θ covers one full turn; θ̇ = 4π rad/s is above the speed reached by falling from upright
        // (2 √(g/l) ≈ 6.3 rad/s at the default constants); 2 N·m just exceeds the largest gravity torque
        // m g l ≈ 1.96 N·m, so every angle can be held.
        let bounds =
            Bounds { x_min: vec![-4.0 * PI, -PI], x_max: vec![4.0 * PI, PI], u_min: vec![-2.0], u_max: vec![2.0] };
        Self { params, bounds }
    }

    pub fn params(&self) -> &PendulumParams {
        &self.params
    }
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new(PendulumParams::default())
    }
}

impl Plant for Pendulum {
    fn name(&self) -> &'static str {
        "pendulum"
    }

    fn states(&self) -> &'static [Signal] {
        &STATES
    }

    fn inputs(&self) -> &'static [Signal] {
        &INPUTS
    }

    fn bounds(&self) -> &Bounds {
        &self.bounds
    }

    /// At rest 0.1 rad from upright, so that an uncontrolled run visibly falls and a controller has work to do.
    fn default_state(&self) -> Vec<f64> {
        vec![0.0, 0.1]
    }
    fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
        OdeInstances::boxed(self.clone(), x0)
    }
}

impl Ode for Pendulum {
    fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
        debug_assert_eq!(x.len() % 2, 0);
        debug_assert_eq!(u.len(), x.len() / 2);
        debug_assert_eq!(dx.len(), x.len());
        let p = &self.params;
        let inertia = p.mass * p.length * p.length;
        let mgl = p.mass * p.gravity * p.length;
        for ((x, &tau), dx) in x.chunks_exact(2).zip(u).zip(dx.chunks_exact_mut(2)) {
            let (theta_dot, theta) = (x[0], x[1]);
            dx[0] = (tau - p.damping * theta_dot + mgl * theta.sin()) / inertia;
            dx[1] = theta_dot;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::rk4::Rk4;

    fn energy(p: &PendulumParams, x: &[f64]) -> f64 {
        let inertia = p.mass * p.length * p.length;
        0.5 * inertia * x[0] * x[0] + p.mass * p.gravity * p.length * x[1].cos()
    }

    #[test]
    fn energy_is_conserved_without_friction_or_torque() {
        let params = PendulumParams { damping: 0.0, ..Default::default() };
        let plant = Pendulum::new(params.clone());
        // A large swing through the bottom and back: the nonlinearity matters here.
        let mut x = vec![3.0, 0.5];
        let e0 = energy(&params, &x);
        let scale = params.mass * params.gravity * params.length;
        let mut rk = Rk4::new();
        let mut worst: f64 = 0.0;
        for _ in 0..5000 {
            rk.step(&plant, &mut x, &[0.0], 1e-3, 1);
            worst = worst.max((energy(&params, &x) - e0).abs());
        }
        assert!(worst < 1e-9 * scale, "energy drift {worst}");
        // With friction the same run must lose energy, or the check above could not tell.
        let damped = Pendulum::default();
        let mut x = vec![3.0, 0.5];
        for _ in 0..5000 {
            rk.step(&damped, &mut x, &[0.0], 1e-3, 1);
        }
        assert!(energy(&params, &x) < e0 - 0.01 * scale);
    }

    #[test]
    fn small_angles_grow_at_the_linearized_rate() {
        // Linearized about upright: I θ̈ = m g l θ − b θ̇, so θ ∝ e^{λt} with I λ² + b λ − m g l = 0.
        for damping in [0.0, 0.1] {
            let params = PendulumParams { damping, ..Default::default() };
            let plant = Pendulum::new(params.clone());
            let inertia = params.mass * params.length * params.length;
            let mgl = params.mass * params.gravity * params.length;
            let lambda = (-damping + (damping * damping + 4.0 * inertia * mgl).sqrt()) / (2.0 * inertia);
            if damping == 0.0 {
                let free = (params.gravity / params.length).sqrt();
                assert!((lambda - free).abs() < 1e-12);
            }
            let theta0 = 1e-7;
            let mut x = vec![lambda * theta0, theta0];
            let mut rk = Rk4::new();
            let t = 1.5;
            for _ in 0..1500 {
                rk.step(&plant, &mut x, &[0.0], t / 1500.0, 1);
            }
            let expect = theta0 * (lambda * t).exp();
            assert!((x[1] / expect - 1.0).abs() < 1e-6, "b = {damping}: θ {} vs {expect}", x[1]);
            assert!((x[0] / (lambda * expect) - 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn a_constant_torque_holds_the_angle_it_balances() {
        let plant = Pendulum::default();
        let p = plant.params().clone();
        let mgl = p.mass * p.gravity * p.length;
        // Above horizontal the balance point is unstable, so check that it is one exactly.
        let theta: f64 = 0.5;
        let tau = -mgl * theta.sin();
        let mut dx = [1.0; 2];
        plant.derivative(&[0.0, theta], &[tau], &mut dx);
        assert!(dx[0].abs() < 1e-12 && dx[1] == 0.0, "{dx:?}");
        // Below horizontal it is stable: friction must bring the pendulum there from elsewhere.
        let theta: f64 = 2.5;
        let tau = -mgl * theta.sin();
        assert!(tau.abs() <= plant.bounds().u_max[0]);
        let mut x = vec![0.0, 2.2];
        let mut rk = Rk4::new();
        for _ in 0..60_000 {
            rk.step(&plant, &mut x, &[tau], 1e-3, 1);
        }
        assert!((x[1] - theta).abs() < 1e-6 && x[0].abs() < 1e-6, "{x:?}");
    }

    #[test]
    fn signals_bounds_and_default_state_agree() {
        let plant = Pendulum::default();
        let b = plant.bounds();
        assert_eq!(plant.state_dim(), 2);
        assert_eq!(plant.input_dim(), 1);
        assert_eq!(b.x_min.len(), 2);
        assert_eq!(b.u_min.len(), 1);
        let x = plant.default_state();
        assert!(x.iter().zip(&b.x_min).zip(&b.x_max).all(|((v, lo), hi)| lo <= v && v <= hi));
        // Any angle can be held inside the torque bounds.
        let p = plant.params();
        assert!(b.u_max[0] > p.mass * p.gravity * p.length && b.u_min[0] < -p.mass * p.gravity * p.length);
    }
}
