//! MPPI (Williams et al. 2017, information-theoretic model-predictive path integral control), batched over a
//! configuration's models: every iteration perturbs each trial's plan with Gaussian noise on its knots, rolls all
//! trials' samples out in one batched call, and moves each plan to its samples' average weighted by
//! exp(−(cost − min cost)/λ). Sample 0 is the plan itself, so a plan that is already the best keeps its weight.
//! Samples are clamped into the input bounds before they are rolled out, so every plan, a convex combination of
//! them, stays inside.
//!
//! Randomness: each trial draws its noise from its own stream on the host, so trial k of a batch draws exactly
//! what it draws alone.

use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::planning::{planner_step, PlanShape, Planning, TrialPlans};
use crate::control::reference::Reference;
use crate::control::rollout::RolloutModel;
use crate::plant::Bounds;
use crate::spec::{knots_of, mppi_problems, ControlSpec, WarmStart};

/// Batched MPPI: E trials (the model's members), each with its own plan and stream.
pub struct Mppi {
    planning: Planning,
    samples: usize,
    iterations: usize,
    temperature: f64,
    warm_start: WarmStart,
    /// Noise standard deviation per input.
    std: Vec<f64>,
    plans: TrialPlans,
    /// Per trial, the lowest cost of the last iteration of the last step.
    best_cost: Vec<f64>,
}

impl Mppi {
    /// MPPI with the settings of `control.mppi` and the cost of `control.nempc` for `model`'s members, one trial
    /// each (see `Nempc::new` for the other arguments).
    pub fn new(
        model: Box<dyn RolloutModel>,
        control: &ControlSpec,
        bounds: &Bounds,
        states: &[usize],
        seeds: &[u64],
    ) -> Result<Self, ControlError> {
        let m = &control.mppi;
        // The spec's own rules, whoever builds the controller.
        if let Some((field, reason)) = mppi_problems(m, model.input_dim()).into_iter().next() {
            return Err(ControlError::Planner { controller: "MPPI", field, reason });
        }
        let knots = knots_of(m.knots, m.horizon);
        let planning = Planning::new(model, control, bounds, states, seeds, PlanShape { horizon: m.horizon, knots })?;
        let std = planning.noise_std(&m.noise);
        Ok(Self {
            samples: m.samples,
            iterations: m.iterations,
            temperature: m.temperature,
            warm_start: m.warm_start,
            std,
            plans: TrialPlans::new(seeds),
            best_cost: vec![f64::INFINITY; planning.trials],
            planning,
        })
    }

    /// Per trial, the lowest sample cost of the last iteration of the last step (infinite when none was finite).
    pub fn best_cost(&self) -> &[f64] {
        &self.best_cost
    }

    /// The model's state one control period after `measured` under `u` (see `Nempc::predict`).
    pub fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        self.planning.predict(measured, u)
    }

    /// Per trial, the plan over the horizon (trials × horizon × nu); entry 0 is the command the last step
    /// applied. Empty before the first step.
    pub fn plan(&self) -> Vec<f64> {
        self.plans.means.iter().flat_map(|m| self.planning.interpolate(m)).collect()
    }

    /// One iteration's samples for every trial (trials × samples × K × nu): the plan, then the plan plus noise,
    /// clamped into the bounds.
    fn draw(&mut self) -> Vec<f64> {
        let (k, nu) = (self.planning.knots, self.planning.nu);
        let width = k * nu;
        let mut out = vec![0.0; self.planning.trials * self.samples * width];
        for ((mean, rng), trial) in
            self.plans.means.iter().zip(&mut self.plans.rngs).zip(out.chunks_exact_mut(self.samples * width))
        {
            let (first, noisy) = trial.split_at_mut(width);
            first.copy_from_slice(mean);
            rng.fill_normal(noisy);
            for sample in noisy.chunks_exact_mut(width) {
                for (row, centre) in sample.chunks_exact_mut(nu).zip(mean.chunks_exact(nu)) {
                    for ((v, m), s) in row.iter_mut().zip(centre).zip(&self.std) {
                        *v = m + s * *v;
                    }
                }
                self.planning.clamp(sample);
            }
        }
        out
    }

    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, String> {
        self.plans.start(step, self.warm_start, &self.planning);
        let inputs = self.planning.step_inputs(measured, last_u, reference, t);
        let width = self.planning.knots * self.planning.nu;
        for _ in 0..self.iterations {
            let samples = self.draw();
            let costs = self.planning.evaluate(&inputs, &samples, self.samples)?;
            for (trial, mean) in self.plans.means.iter_mut().enumerate() {
                let costs = &costs[trial * self.samples..(trial + 1) * self.samples];
                let chunk = &samples[trial * self.samples * width..(trial + 1) * self.samples * width];
                self.best_cost[trial] = weighted_mean(costs, chunk, self.temperature, mean);
            }
        }
        let nu = self.planning.nu;
        Ok(self.plans.means.iter().flat_map(|m| self.planning.interpolate(m)[..nu].to_vec()).collect())
    }
}

/// Moves `mean` to the average of `samples` (rows of `mean.len()` values) weighted by exp(−(cost − min)/λ),
/// non-finite costs weighing nothing; returns the lowest finite cost (infinite, `mean` unchanged, when none).
fn weighted_mean(costs: &[f64], samples: &[f64], temperature: f64, mean: &mut [f64]) -> f64 {
    let min = costs.iter().copied().filter(|c| c.is_finite()).fold(f64::INFINITY, f64::min);
    if !min.is_finite() {
        return min;
    }
    let weights: Vec<f64> =
        costs.iter().map(|&c| if c.is_finite() { (-(c - min) / temperature).exp() } else { 0.0 }).collect();
    let total: f64 = weights.iter().sum();
    mean.fill(0.0);
    for (w, sample) in weights.iter().zip(samples.chunks_exact(mean.len())) {
        if *w > 0.0 {
            for (m, v) in mean.iter_mut().zip(sample) {
                *m += w / total * v;
            }
        }
    }
    min
}

impl Controller for Mppi {
    fn name(&self) -> String {
        format!("mppi-{}", self.planning.model().name())
    }

    fn trials(&self) -> usize {
        self.planning.trials
    }

    fn act(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, ControlError> {
        let checked = self.planning.check_step(measured, last_u, reference);
        let one_thread = self.planning.ops_on_one_thread(self.samples);
        planner_step(self.name(), step, checked, one_thread, || self.solve(step, t, measured, last_u, reference))
    }

    /// Trial 0's plan after its first command.
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        self.plans.means.first().map_or_else(Vec::new, |m| self.planning.after_first(m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::planning::testkit::{det_and_inverse, smallest_eigenvalue, Regulation};
    use crate::spec::{MppiSpec, NoiseValues, PlanNoise};

    fn spec(p: &Regulation, samples: usize, temperature: f64, sigma: f64, iterations: usize) -> ControlSpec {
        let mut c = p.control();
        c.mppi = MppiSpec {
            samples,
            horizon: p.horizon,
            knots: None,
            iterations,
            temperature,
            noise: PlanNoise::Absolute(NoiseValues { values: vec![sigma] }),
            ..Default::default()
        };
        c
    }

    /// For a quadratic cost J = J* + (U − U*)ᵀ H (U − U*) and samples V ~ N(U, σ²I), the weights
    /// exp(−J(V)/λ) make the samples' weighted law Gaussian with mean C (U/σ² + 2H U*/λ), C = (I/σ² + 2H/λ)⁻¹:
    /// an iteration moves the plan's error by (I + 2σ²H/λ)⁻¹, at most by ρ = 1/(1 + 2σ²h_min/λ), and its fixed
    /// point is U*. With N samples the weighted mean estimates that mean with variance about C₀₀/ESS, where the
    /// effective sample size is N / (E[w²]/E[w]²) = N det(I + 4σ²H/λ)^½ / det(I + 2σ²H/λ); iterated, the error's
    /// stationary spread is that over (1 − ρ²). The bound: 4 of those spreads plus what ρ leaves of the start.
    fn tolerance(h: &[Vec<f64>], samples: usize, temperature: f64, sigma: f64, iterations: usize, start: f64) -> f64 {
        let n = h.len();
        let s2 = sigma * sigma;
        let scaled = |k: f64, diag: f64| -> Vec<Vec<f64>> {
            (0..n).map(|i| (0..n).map(|j| k * h[i][j] + if i == j { diag } else { 0.0 }).collect()).collect()
        };
        let (d2, _) = det_and_inverse(&scaled(2.0 * s2 / temperature, 1.0));
        let (d4, _) = det_and_inverse(&scaled(4.0 * s2 / temperature, 1.0));
        let ess = samples as f64 * d4.sqrt() / d2;
        let (_, c) = det_and_inverse(&scaled(2.0 / temperature, 1.0 / s2));
        let rho = 1.0 / (1.0 + 2.0 * s2 * smallest_eigenvalue(h) / temperature);
        let spread = (c[0][0] / ess / (1.0 - rho * rho)).sqrt();
        4.0 * spread + rho.powi(iterations as i32) * start
    }

    #[test]
    fn the_first_action_approaches_the_riccati_optimum_as_samples_grow_and_the_temperature_falls() {
        let p = Regulation::standard();
        let best = p.riccati_first_command();
        let h = p.half_hessian();
        let iterations = 30;
        let mut errors = Vec::new();
        for (samples, temperature, sigma) in [(64, 0.03, 0.5), (512, 0.01, 0.3), (4096, 0.003, 0.2)] {
            let c = spec(&p, samples, temperature, sigma, iterations);
            let mut mppi = Mppi::new(p.model(1), &c, &p.bounds(), &[0, 1], &[11]).unwrap();
            let u = mppi.act(0, 0.0, &p.x0, &[p.u_prev], &p.reference(&c)).unwrap();
            let error = (u[0] - best).abs();
            // The plan starts from the middle of the bounds, 0.
            let tol = tolerance(&h, samples, temperature, sigma, iterations, best.abs());
            assert!(error <= tol, "{samples} samples, λ {temperature}: {} vs {best}: error {error} > {tol}", u[0]);
            errors.push(error);
        }
        assert!(errors[2] < errors[0], "no approach: {errors:?}");
    }

    #[test]
    fn the_weighted_mean_weighs_by_the_exponentiated_cost_gap_and_skips_non_finite_costs() {
        let samples = [0.0, 1.0, 2.0, 10.0];
        let costs = [1.0, 2.0, f64::NAN, f64::INFINITY];
        let mut mean = [5.0];
        let min = weighted_mean(&costs, &samples, 0.5, &mut mean);
        assert_eq!(min, 1.0);
        let w = (-2.0f64).exp();
        assert!((mean[0] - w / (1.0 + w)).abs() < 1e-15, "{mean:?}");
        // No finite cost: the plan stays.
        let mut mean = [5.0];
        assert!(weighted_mean(&[f64::NAN; 4], &samples, 0.5, &mut mean).is_infinite());
        assert_eq!(mean, [5.0]);
    }
}
