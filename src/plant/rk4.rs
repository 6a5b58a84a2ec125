//! Classical fourth-order Runge–Kutta for batches of plant states under zero-order-hold inputs: the integrator of
//! every `Ode` plant, behind data generation and closed-loop simulation, and those plants' `Instances`.

use crate::plant::dynamics::{Instances, Ode};

/// Rows integrated together: small enough that the stage buffers stay in cache, large enough that the per-call
/// overhead of `Ode::derivative` vanishes.
const BLOCK_ROWS: usize = 256;

/// Owns the stage buffers so that repeated steps never allocate; keep one per thread.
#[derive(Clone, Debug, Default)]
pub struct Rk4 {
    stage: Vec<f64>,
    slope: Vec<f64>,
    sum: Vec<f64>,
}

impl Rk4 {
    pub fn new() -> Self {
        Self::default()
    }

    /// Advances every row of `x` (rows × nx) in place by `dt`, holding `u` (rows × nu) constant, in `substeps`
    /// equal RK4 steps of `dt / substeps`.
    pub fn step(&mut self, plant: &dyn Ode, x: &mut [f64], u: &[f64], dt: f64, substeps: usize) {
        let nx = plant.state_dim();
        let nu = plant.input_dim();
        assert!(nx > 0, "a plant needs at least one state");
        assert!(substeps >= 1, "RK4 needs at least one sub-step");
        assert_eq!(x.len() % nx, 0, "state batch is not a whole number of rows");
        let rows = x.len() / nx;
        assert_eq!(u.len(), rows * nu, "input batch does not match the state batch");

        let want = BLOCK_ROWS.min(rows) * nx;
        if self.stage.len() < want {
            self.stage.resize(want, 0.0);
            self.slope.resize(want, 0.0);
            self.sum.resize(want, 0.0);
        }
        let h = dt / substeps as f64;
        // Block-wise rather than whole-batch stages: rows are independent, so the result is the same and the
        // working set stays in cache.
        for start in (0..rows).step_by(BLOCK_ROWS) {
            let end = rows.min(start + BLOCK_ROWS);
            let xb = &mut x[start * nx..end * nx];
            let ub = &u[start * nu..end * nu];
            for _ in 0..substeps {
                self.single(plant, xb, ub, h);
            }
        }
    }

    fn single(&mut self, plant: &dyn Ode, x: &mut [f64], u: &[f64], h: f64) {
        let n = x.len();
        let stage = &mut self.stage[..n];
        let slope = &mut self.slope[..n];
        let sum = &mut self.sum[..n];

        plant.derivative(x, u, slope);
        sum.copy_from_slice(slope);
        for ((s, &x0), &k) in stage.iter_mut().zip(x.iter()).zip(slope.iter()) {
            *s = x0 + 0.5 * h * k;
        }
        for (weight, reach) in [(2.0, 0.5), (2.0, 1.0)] {
            plant.derivative(stage, u, slope);
            for (((s, acc), &x0), &k) in stage.iter_mut().zip(sum.iter_mut()).zip(x.iter()).zip(slope.iter()) {
                *acc += weight * k;
                *s = x0 + reach * h * k;
            }
        }
        plant.derivative(stage, u, slope);
        for ((x0, &acc), &k) in x.iter_mut().zip(sum.iter()).zip(slope.iter()) {
            *x0 += h / 6.0 * (acc + k);
        }
    }
}

/// `Instances` of an `Ode` plant: the states are the whole state, integrated by RK4.
pub struct OdeInstances<P> {
    plant: P,
    x: Vec<f64>,
    rk: Rk4,
    /// The rows advanced by a partial step, gathered.
    part: Vec<f64>,
}

impl<P: Ode + 'static> OdeInstances<P> {
    pub fn boxed(plant: P, x0: &[f64]) -> Box<dyn Instances> {
        Box::new(Self { plant, x: x0.to_vec(), rk: Rk4::new(), part: Vec::new() })
    }
}

impl<P: Ode> Instances for OdeInstances<P> {
    fn states(&self) -> &[f64] {
        &self.x
    }

    fn reset(&mut self, x: &[f64]) {
        self.x.clear();
        self.x.extend_from_slice(x);
    }

    fn step(&mut self, rows: Option<&[usize]>, u: &[f64], dt: f64, substeps: usize) {
        let Some(rows) = rows else {
            return self.rk.step(&self.plant, &mut self.x, u, dt, substeps);
        };
        let nx = self.plant.state_dim();
        self.part.clear();
        for &k in rows {
            self.part.extend_from_slice(&self.x[k * nx..(k + 1) * nx]);
        }
        self.rk.step(&self.plant, &mut self.part, u, dt, substeps);
        for (i, &k) in rows.iter().enumerate() {
            self.x[k * nx..(k + 1) * nx].copy_from_slice(&self.part[i * nx..(i + 1) * nx]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::dynamics::{Bounds, Plant, Signal};

    static OSC_STATES: [Signal; 2] = [Signal { name: "x", unit: "m" }, Signal { name: "x_dot", unit: "m/s" }];
    static ONE_INPUT: [Signal; 1] = [Signal { name: "f", unit: "N" }];

    /// Damped linear oscillator ẋ = A x + B u with A = [[0, 1], [−w², −2 z w]], B = [0, 1].
    #[derive(Clone)]
    struct Oscillator {
        w: f64,
        z: f64,
        bounds: Bounds,
    }

    impl Oscillator {
        fn new(w: f64, z: f64) -> Self {
            let bounds = Bounds { x_min: vec![-1.0; 2], x_max: vec![1.0; 2], u_min: vec![-1.0], u_max: vec![1.0] };
            Self { w, z, bounds }
        }
        fn a(&self) -> [[f64; 2]; 2] {
            [[0.0, 1.0], [-self.w * self.w, -2.0 * self.z * self.w]]
        }
    }

    impl Plant for Oscillator {
        fn name(&self) -> &'static str {
            "oscillator"
        }
        fn states(&self) -> &'static [Signal] {
            &OSC_STATES
        }
        fn inputs(&self) -> &'static [Signal] {
            &ONE_INPUT
        }
        fn bounds(&self) -> &Bounds {
            &self.bounds
        }
        fn default_state(&self) -> Vec<f64> {
            vec![0.0; 2]
        }
        fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
            OdeInstances::boxed(self.clone(), x0)
        }
    }

    impl Ode for Oscillator {
        fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
            let a = self.a();
            for ((x, u), dx) in x.chunks_exact(2).zip(u).zip(dx.chunks_exact_mut(2)) {
                dx[0] = a[0][0] * x[0] + a[0][1] * x[1];
                dx[1] = a[1][0] * x[0] + a[1][1] * x[1] + u;
            }
        }
    }

    static SCALAR_STATE: [Signal; 1] = [Signal { name: "y", unit: "1" }];

    /// A nonlinear scalar plant ẏ = −y³ + u sin y, so that mixing rows or inputs up would show.
    #[derive(Clone)]
    struct Cubic {
        bounds: Bounds,
    }

    impl Plant for Cubic {
        fn name(&self) -> &'static str {
            "cubic"
        }
        fn states(&self) -> &'static [Signal] {
            &SCALAR_STATE
        }
        fn inputs(&self) -> &'static [Signal] {
            &ONE_INPUT
        }
        fn bounds(&self) -> &Bounds {
            &self.bounds
        }
        fn default_state(&self) -> Vec<f64> {
            vec![0.0]
        }
        fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
            OdeInstances::boxed(self.clone(), x0)
        }
    }

    impl Ode for Cubic {
        fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
            for ((y, u), d) in x.iter().zip(u).zip(dx.iter_mut()) {
                *d = -y * y * y + u * y.sin();
            }
        }
    }

    fn mat_vec(a: &[[f64; 2]; 2], x: [f64; 2]) -> [f64; 2] {
        [a[0][0] * x[0] + a[0][1] * x[1], a[1][0] * x[0] + a[1][1] * x[1]]
    }

    #[test]
    fn one_step_equals_fourth_order_taylor_polynomial_of_the_matrix_exponential() {
        // For ẋ = A x + B u, one RK4 step is exactly Σ_{j≤4} (hA)^j/j! x0 + h Σ_{j≤3} (hA)^j/(j+1)! B u.
        let plant = Oscillator::new(3.0, 0.2);
        let a = plant.a();
        let h = 0.07;
        let (x0, u) = ([0.3, -0.8], 0.6);
        let mut x = vec![x0[0], x0[1]];
        Rk4::new().step(&plant, &mut x, &[u], h, 1);

        let mut expect = x0;
        let mut term = x0; // (hA)^j x0 / j!
        let mut forced = [0.0, h * u]; // h (hA)^j B u / (j+1)!
        let mut expect_forced = forced;
        for j in 1..=4 {
            let t = mat_vec(&a, term);
            term = [t[0] * h / j as f64, t[1] * h / j as f64];
            expect = [expect[0] + term[0], expect[1] + term[1]];
            if j <= 3 {
                let f = mat_vec(&a, forced);
                forced = [f[0] * h / (j + 1) as f64, f[1] * h / (j + 1) as f64];
                expect_forced = [expect_forced[0] + forced[0], expect_forced[1] + forced[1]];
            }
        }
        for i in 0..2 {
            let e = expect[i] + expect_forced[i];
            assert!((x[i] - e).abs() < 1e-14, "component {i}: {} vs {e}", x[i]);
        }
    }

    /// Closed-form response of the undamped oscillator to a constant force.
    fn exact_undamped(w: f64, x0: [f64; 2], u: f64, t: f64) -> [f64; 2] {
        let rest = u / (w * w);
        let (s, c) = (w * t).sin_cos();
        let d = x0[0] - rest;
        [rest + d * c + x0[1] / w * s, -w * d * s + x0[1] * c]
    }

    #[test]
    fn global_error_is_fourth_order() {
        let plant = Oscillator::new(2.0, 0.0);
        let (x0, u, horizon) = ([0.5, 0.1], 0.4, 2.0);
        let exact = exact_undamped(2.0, x0, u, horizon);
        let mut errors = Vec::new();
        for steps in [20, 40, 80] {
            let mut x = x0.to_vec();
            let mut rk = Rk4::new();
            for _ in 0..steps {
                rk.step(&plant, &mut x, &[u], horizon / steps as f64, 1);
            }
            errors.push(((x[0] - exact[0]).powi(2) + (x[1] - exact[1]).powi(2)).sqrt());
        }
        for pair in errors.windows(2) {
            let ratio = pair[0] / pair[1];
            assert!((14.0..18.0).contains(&ratio), "error ratio {ratio} from {errors:?}");
        }
        assert!(errors[2] < 1e-5, "{errors:?}");
    }

    #[test]
    fn substeps_equal_repeated_shorter_steps() {
        let plant =
            Cubic { bounds: Bounds { x_min: vec![-1.0], x_max: vec![1.0], u_min: vec![-1.0], u_max: vec![1.0] } };
        let x0 = vec![0.9, -0.4, 1.3];
        let u = vec![0.5, -2.0, 1.0];
        let mut a = x0.clone();
        Rk4::new().step(&plant, &mut a, &u, 0.2, 2);
        let mut b = x0.clone();
        let mut rk = Rk4::new();
        rk.step(&plant, &mut b, &u, 0.1, 1);
        rk.step(&plant, &mut b, &u, 0.1, 1);
        for (p, q) in a.iter().zip(&b) {
            assert!((p - q).abs() <= 1e-15 * q.abs().max(1.0), "{a:?} vs {b:?}");
        }
        // And a sub-stepped step is not the same as one long step, so the sub-steps really happen.
        let mut c = x0;
        Rk4::new().step(&plant, &mut c, &u, 0.2, 1);
        assert!(c.iter().zip(&a).any(|(p, q)| (p - q).abs() > 1e-9));
    }

    #[test]
    fn batch_equals_row_by_row_across_blocks() {
        let plant =
            Cubic { bounds: Bounds { x_min: vec![-2.0], x_max: vec![2.0], u_min: vec![-3.0], u_max: vec![3.0] } };
        let mut rng = crate::util::rng::Rng::new(11);
        let rows = 2 * BLOCK_ROWS + 37;
        let x0 = plant.sample_states(&mut rng, rows);
        let u = plant.sample_inputs(&mut rng, rows);
        let mut batch = x0.clone();
        let mut rk = Rk4::new();
        rk.step(&plant, &mut batch, &u, 0.3, 3);
        for r in 0..rows {
            let mut single = [x0[r]];
            Rk4::new().step(&plant, &mut single, &u[r..r + 1], 0.3, 3);
            assert_eq!(single[0], batch[r], "row {r}");
        }
        // The oscillator checks that two-state rows keep their components together.
        let osc = Oscillator::new(1.5, 0.3);
        let xs = vec![0.1, 0.2, -0.3, 0.4, 0.5, -0.6];
        let us = vec![0.7, -0.8, 0.9];
        let mut batch = xs.clone();
        rk.step(&osc, &mut batch, &us, 0.05, 1);
        for r in 0..3 {
            let mut single = xs[2 * r..2 * r + 2].to_vec();
            Rk4::new().step(&osc, &mut single, &us[r..r + 1], 0.05, 1);
            assert_eq!(single, batch[2 * r..2 * r + 2].to_vec(), "row {r}");
        }
    }
}
