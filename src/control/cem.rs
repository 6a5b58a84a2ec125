//! CEM and iCEM (Pinneri et al. 2020), batched over a configuration's models: each iteration draws a population
//! around a Gaussian over the plan's knots, rolls all trials' candidates out in one batched call, and refits the
//! Gaussian to the lowest-cost elites with momentum α. With β > 0 the draws are colored noise along the horizon
//! (power ∝ 1/f^β: smoother plans), `keep_elites` of one iteration's elites join the next iteration, shifted into
//! the next step's first, and the last iteration also scores the mean: that is iCEM. The command applied is the
//! first of the best candidate the step scored. Candidates are clamped into the input bounds.
//!
//! Randomness: each trial draws from its own stream on the host, so trial k of a batch draws what it draws alone.

use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::planning::{planner_step, PlanShape, Planning, TrialPlans};
use crate::control::reference::Reference;
use crate::control::rollout::RolloutModel;
use crate::plant::Bounds;
use crate::spec::{cem_problems, knots_of, ControlSpec, WarmStart};
use crate::util::rng::Rng;
use tch::Tensor;

/// Batched CEM: E trials (the model's members), each with its own Gaussian, elites and stream.
pub struct Cem {
    planning: Planning,
    population: usize,
    elites: usize,
    iterations: usize,
    momentum: f64,
    keep_elites: usize,
    warm_start: WarmStart,
    /// The Gaussian's standard deviation per input at the start of every step.
    std: Vec<f64>,
    noise: Noise,
    plans: TrialPlans,
    /// Per trial, the elites kept from the last iteration (each `[K, nu]`).
    kept: Vec<Vec<Vec<f64>>>,
    /// Per trial, the best candidate of the last step and its cost.
    best: Vec<(Vec<f64>, f64)>,
}

impl Cem {
    /// CEM with the settings of `control.cem` and the cost of `control.nempc` for `model`'s members, one trial
    /// each (see `Nempc::new` for the other arguments).
    pub fn new(
        model: Box<dyn RolloutModel>,
        control: &ControlSpec,
        bounds: &Bounds,
        states: &[usize],
        seeds: &[u64],
    ) -> Result<Self, ControlError> {
        let c = &control.cem;
        // The spec's own rules, whoever builds the controller.
        if let Some((field, reason)) = cem_problems(c, model.input_dim()).into_iter().next() {
            return Err(ControlError::Planner { controller: "CEM", field, reason });
        }
        let knots = knots_of(c.knots, c.horizon);
        let planning = Planning::new(model, control, bounds, states, seeds, PlanShape { horizon: c.horizon, knots })?;
        let std = planning.noise_std(&c.noise);
        let trials = planning.trials;
        Ok(Self {
            population: c.population,
            elites: c.elites,
            iterations: c.iterations,
            momentum: c.momentum,
            keep_elites: c.keep_elites,
            warm_start: c.warm_start,
            std,
            noise: Noise::new(knots, c.noise_exponent),
            plans: TrialPlans::new(seeds),
            kept: vec![Vec::new(); trials],
            best: vec![(Vec::new(), f64::INFINITY); trials],
            planning,
        })
    }

    /// Per trial, the cost of the candidate whose first command the last step applied.
    pub fn best_cost(&self) -> Vec<f64> {
        self.best.iter().map(|b| b.1).collect()
    }

    /// The model's state one control period after `measured` under `u` (see `Nempc::predict`).
    pub fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        self.planning.predict(measured, u)
    }

    /// Per trial, the best candidate of the last step over the horizon (trials × horizon × nu); entry 0 is the
    /// command it applied. Empty before the first step.
    pub fn plan(&self) -> Vec<f64> {
        if self.best.iter().any(|b| b.0.is_empty()) {
            return Vec::new();
        }
        self.best.iter().flat_map(|b| self.planning.interpolate(&b.0)).collect()
    }

    /// Starts a step: the means as `TrialPlans::start` leaves them, the kept elites shifted (or dropped).
    fn start(&mut self, step: usize) {
        let fresh = step == 0 || self.plans.means.is_empty();
        self.plans.start(step, self.warm_start, &self.planning);
        for kept in &mut self.kept {
            if fresh || self.warm_start == WarmStart::None {
                kept.clear();
            } else {
                for elite in kept.iter_mut() {
                    *elite = self.planning.shifted(elite);
                }
            }
        }
        for best in &mut self.best {
            *best = (Vec::new(), f64::INFINITY);
        }
    }

    /// One iteration's population for every trial (trials × population × K × nu): the kept elites, the mean on
    /// the last iteration, then draws of the Gaussian `(mean, std)`, each clamped into the bounds.
    fn draw(&mut self, stds: &[Vec<f64>], last: bool) -> Result<Vec<f64>, String> {
        let (k, nu) = (self.planning.knots, self.planning.nu);
        let width = k * nu;
        let mut out = Vec::with_capacity(self.planning.trials * self.population * width);
        let trials = self.plans.means.iter().zip(stds).zip(&self.kept).zip(&mut self.plans.rngs);
        for (((mean, std), kept), rng) in trials {
            let start = out.len();
            for elite in kept.iter().take(self.population) {
                out.extend_from_slice(elite);
            }
            if last && out.len() - start < self.population * width {
                out.extend_from_slice(mean);
            }
            let drawn = self.population - (out.len() - start) / width;
            // One sequence over the knots per drawn candidate and input, in that order.
            let noise = self.noise.draw_many(rng, drawn * nu)?;
            for sequences in noise.chunks_exact(width) {
                let at = out.len();
                out.extend_from_slice(mean);
                for (j, sequence) in sequences.chunks_exact(k).enumerate() {
                    for (knot, z) in sequence.iter().enumerate() {
                        out[at + knot * nu + j] += std[knot * nu + j] * z;
                    }
                }
            }
            self.planning.clamp(&mut out[start..]);
        }
        Ok(out)
    }

    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, String> {
        self.start(step);
        let inputs = self.planning.step_inputs(measured, last_u, reference, t);
        let (k, nu) = (self.planning.knots, self.planning.nu);
        let width = k * nu;
        let mut stds: Vec<Vec<f64>> = vec![self.std.repeat(k); self.planning.trials];
        for it in 0..self.iterations {
            let population = self.draw(&stds, it + 1 == self.iterations)?;
            let costs = self.planning.evaluate(&inputs, &population, self.population)?;
            for trial in 0..self.planning.trials {
                let costs = &costs[trial * self.population..(trial + 1) * self.population];
                let members = &population[trial * self.population * width..(trial + 1) * self.population * width];
                let mut order: Vec<usize> = (0..self.population).collect();
                // Non-finite costs (a model blowing up) rank last.
                let rank = |c: f64| if c.is_finite() { c } else { f64::INFINITY };
                order.sort_by(|&a, &b| rank(costs[a]).total_cmp(&rank(costs[b])));
                let member = |i: usize| &members[i * width..(i + 1) * width];
                if rank(costs[order[0]]) < self.best[trial].1 || self.best[trial].0.is_empty() {
                    self.best[trial] = (member(order[0]).to_vec(), rank(costs[order[0]]));
                }
                let elites: Vec<&[f64]> = order[..self.elites].iter().map(|&i| member(i)).collect();
                refit(&elites, self.momentum, &mut self.plans.means[trial], &mut stds[trial]);
                self.kept[trial] = elites[..self.keep_elites].iter().map(|e| e.to_vec()).collect();
            }
        }
        Ok(self.best.iter().flat_map(|b| self.planning.interpolate(&b.0)[..nu].to_vec()).collect())
    }
}

/// Refits `(mean, std)` to `elites`: α × the old value + (1 − α) × the elites' mean and (population) deviation.
fn refit(elites: &[&[f64]], momentum: f64, mean: &mut [f64], std: &mut [f64]) {
    let n = elites.len() as f64;
    for (i, (m, s)) in mean.iter_mut().zip(std.iter_mut()).enumerate() {
        let avg = elites.iter().map(|e| e[i]).sum::<f64>() / n;
        let var = elites.iter().map(|e| (e[i] - avg).powi(2)).sum::<f64>() / n;
        *m = momentum * *m + (1.0 - momentum) * avg;
        *s = momentum * *s + (1.0 - momentum) * var.sqrt();
    }
}

/// Unit-variance noise sequences over the K knots: white (β = 0), or colored with power ∝ 1/f^β.
struct Noise {
    knots: usize,
    /// `[M, K]`: each of the M independent normal coefficients' weight at every knot (f64, on the CPU), `None`
    /// for white noise.
    basis: Option<Tensor>,
    coefficients: usize,
}

impl Noise {
    /// A sequence is Σ_j s_j (a_j cos(2π j t/K) + b_j sin(2π j t/K)) over the frequencies j = 0 … ⌊K/2⌋, with
    /// a_j, b_j standard normal (no sine term at j = 0, nor at j = K/2 for even K, where it vanishes at every
    /// knot), s_j = max(j, 1)^(−β/2), and those two cosine-only terms at half weight so the periodogram falls as
    /// f^−β throughout. Its variance at every knot is the sum of each frequency's weight squared (a paired term's
    /// cos² + sin² is 1; a cosine-only term is ±1 at every knot), so dividing by that sum's root gives unit
    /// variance.
    fn new(knots: usize, beta: f64) -> Self {
        if beta == 0.0 || knots < 2 {
            return Self { knots, basis: None, coefficients: 0 };
        }
        let mut columns: Vec<(f64, usize, bool)> = Vec::new(); // (scale, frequency, sine)
        let mut variance = 0.0;
        for j in 0..=knots / 2 {
            let scale = (j.max(1) as f64).powf(-beta / 2.0);
            if j == 0 || 2 * j == knots {
                let half = scale / std::f64::consts::SQRT_2;
                columns.push((half, j, false));
                variance += half * half;
            } else {
                columns.push((scale, j, false));
                columns.push((scale, j, true));
                variance += scale * scale;
            }
        }
        let m = columns.len();
        let norm = variance.sqrt();
        let mut basis = vec![0.0; m * knots];
        for (c, &(scale, j, sine)) in columns.iter().enumerate() {
            for t in 0..knots {
                let phase = std::f64::consts::TAU * (j * t) as f64 / knots as f64;
                basis[c * knots + t] = scale * if sine { phase.sin() } else { phase.cos() } / norm;
            }
        }
        Self { knots, basis: Some(Tensor::from_slice(&basis).view([m as i64, knots as i64])), coefficients: m }
    }

    /// `count` sequences, one after another (count × K values): the colored ones as one product of the
    /// coefficients with the basis.
    fn draw_many(&self, rng: &mut Rng, count: usize) -> Result<Vec<f64>, String> {
        match &self.basis {
            None => {
                let mut out = vec![0.0; count * self.knots];
                rng.fill_normal(&mut out);
                Ok(out)
            }
            Some(basis) => {
                let mut z = vec![0.0; count * self.coefficients];
                rng.fill_normal(&mut z);
                Planning::download(&Tensor::from_slice(&z).view([count as i64, self.coefficients as i64]).matmul(basis))
            }
        }
    }
}

impl Controller for Cem {
    fn name(&self) -> String {
        format!("cem-{}", self.planning.model().name())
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
        let one_thread = self.planning.ops_on_one_thread(self.population);
        planner_step(self.name(), step, checked, one_thread, || self.solve(step, t, measured, last_u, reference))
    }

    /// Trial 0's best candidate after its first command.
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        match self.best.first() {
            Some((knots, _)) if !knots.is_empty() => self.planning.after_first(knots),
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::planning::testkit::{smallest_eigenvalue, Regulation};
    use crate::spec::{CemSpec, NoiseValues, PlanNoise};

    fn spec(p: &Regulation, beta: f64, keep_elites: usize) -> ControlSpec {
        let mut c = p.control();
        c.cem = CemSpec {
            population: 400,
            elites: 40,
            iterations: 40,
            momentum: 0.1,
            noise_exponent: beta,
            keep_elites,
            noise: PlanNoise::Absolute(NoiseValues { values: vec![3.0] }),
            horizon: p.horizon,
            knots: None,
            ..Default::default()
        };
        c
    }

    #[test]
    fn cem_and_icem_reach_the_closed_form_optimum_of_a_convex_cost() {
        let p = Regulation::standard();
        let best = p.riccati_first_command();
        // The optimum's cost, from the host simulation of the whole optimal plan (least squares: U* = −H⁻¹g/2).
        let h = p.half_hessian();
        let n = p.horizon;
        let g: Vec<f64> = (0..n)
            .map(|i| {
                let (mut up, mut down) = (vec![0.0; n], vec![0.0; n]);
                up[i] = 1e-4;
                down[i] = -1e-4;
                (p.cost(&up) - p.cost(&down)) / 2e-4
            })
            .collect();
        let (_, inv) = crate::control::planning::testkit::det_and_inverse(&h);
        let optimum: Vec<f64> = (0..n).map(|i| -0.5 * (0..n).map(|j| inv[i][j] * g[j]).sum::<f64>()).collect();
        let j_star = p.cost(&optimum);
        let h_min = smallest_eigenvalue(&h);
        for (beta, keep) in [(0.0, 0), (2.0, 10)] {
            let c = spec(&p, beta, keep);
            let mut cem = Cem::new(p.model(1), &c, &p.bounds(), &[0, 1], &[5]).unwrap();
            let u = cem.act(0, 0.0, &p.x0, &[p.u_prev], &p.reference(&c)).unwrap();
            let gap = cem.best_cost()[0] - j_star;
            // Nothing beats the optimum (up to rounding), and for a quadratic the cost gap bounds the distance:
            // (U − U*)ᵀ H (U − U*) = gap ≥ h_min |U − U*|².
            assert!(gap > -1e-8 * j_star, "β {beta}: cost {} below the optimum {j_star}", cem.best_cost()[0]);
            assert!(gap < 1e-4 * j_star, "β {beta}: not converged: gap {gap} of {j_star}");
            // Plus the rounding of U* from central differences (about 1e-8 in the gradient, over h_min).
            let bound = (gap.max(0.0) / h_min).sqrt() + 1e-6;
            assert!((u[0] - best).abs() <= bound, "β {beta}: {} vs {best}, bound {bound}", u[0]);
            // The applied command is the best candidate's, which the plan holds.
            assert_eq!(cem.plan()[0], u[0]);
        }
    }

    #[test]
    fn colored_noise_has_unit_variance_and_falls_with_frequency() {
        let knots = 16;
        let draws = 20_000;
        for beta in [0.0, 1.0, 2.0] {
            let noise = Noise::new(knots, beta);
            let all = noise.draw_many(&mut Rng::new(9), draws).unwrap();
            let (mut var, mut low, mut high) = (vec![0.0f64; knots], 0.0, 0.0);
            for seq in all.chunks_exact(knots) {
                for (v, x) in var.iter_mut().zip(seq) {
                    *v += x * x / draws as f64;
                }
                // Power at the lowest and the highest non-zero frequency of the sequence's DFT.
                let power = |j: usize| {
                    let (c, s) = seq.iter().enumerate().fold((0.0, 0.0), |(c, s), (t, x)| {
                        let a = std::f64::consts::TAU * (j * t) as f64 / knots as f64;
                        (c + x * a.cos(), s + x * a.sin())
                    });
                    c * c + s * s
                };
                low += power(1);
                high += power(knots / 2 - 1);
            }
            // The sample variance of 20 000 unit normals is within 5 % of 1 (its spread is about 1 %).
            assert!(var.iter().all(|v| (v - 1.0).abs() < 0.05), "β {beta}: {var:?}");
            // The spectrum falls as f^−β: frequencies 1 and 7 of 16 differ by 7^β.
            let ratio = low / high;
            let expect = 7f64.powf(beta);
            assert!((ratio / expect - 1.0).abs() < 0.1, "β {beta}: power ratio {ratio}, expected {expect}");
        }
    }
}
