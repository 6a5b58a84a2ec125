//! NEMPC (Hyatt & Killpack 2020, as released with MoLDy): a genetic algorithm over knot-point command trajectories
//! whose cost (paper eq. 3–4) comes from rolling a model over the horizon — every trial's whole population in one
//! batched rollout on the model's device. Where the release is loose this one is strict: tournaments draw from the
//! whole population, the best candidate always survives, NaN costs rank last, the reference moves along the
//! horizon, and the first command change is measured from the command actually applied.
//!
//! Randomness: each trial draws from its own `Rng` stream on the host and the draws go up as one tensor per control
//! step (a few thousand numbers per trial and generation). libtorch's generator is global to the device, so with
//! it a trial's draws would depend on which other trials share its batch; with per-trial host streams trial k of a
//! batch draws exactly what it draws alone, on any device.

use tch::{Kind, Tensor};

use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::planning::{planner_step, shift, PlanShape, Planning};
use crate::control::reference::Reference;
use crate::control::rollout::RolloutModel;
use crate::plant::Bounds;
use crate::spec::{ControlSpec, NempcSpec, Selection};
use crate::util::rng::Rng;

/// What the last control step found, per trial.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct StepStats {
    /// Cost of the trajectory whose first command was applied (infinite when every candidate's cost was NaN).
    pub best_cost: Vec<f64>,
    /// Candidates whose cost was NaN or infinite (a model blowing up), summed over the step's generations; they
    /// rank last.
    pub nan_costs: Vec<usize>,
}

/// The validated sizes of the genetic algorithm.
#[derive(Debug, Clone, Copy)]
struct Sizes {
    trials: usize,
    population: usize,
    parents: usize,
    strangers: usize,
    children: usize,
    horizon: usize,
    knots: usize,
    generations: usize,
    /// Tournament size; `None` for elitism.
    tournament: Option<usize>,
    nx: usize,
    nu: usize,
    /// States of interest.
    n: usize,
}

impl Sizes {
    /// The sizes `spec` asks for, checked.
    fn of(spec: &NempcSpec, trials: usize, nx: usize, nu: usize, n: usize) -> Result<Self, ControlError> {
        let population = spec.population;
        if population < 2 {
            return Err(invalid("control.nempc.population", format!("must be at least 2, got {population}")));
        }
        if spec.parents == 0 {
            return Err(invalid("control.nempc.parents", "must be at least 1, got 0".into()));
        }
        if spec.parents + spec.strangers >= population {
            return Err(invalid(
                "control.nempc.parents",
                format!(
                    "parents + strangers must be below the population ({} + {} ≥ {population}), or no children are bred",
                    spec.parents, spec.strangers
                ),
            ));
        }
        if spec.horizon == 0 {
            return Err(invalid("control.nempc.horizon", "must be at least 1, got 0".into()));
        }
        if spec.knots == 0 || spec.knots > spec.horizon {
            return Err(invalid(
                "control.nempc.knots",
                format!("must be between 1 and the horizon ({}), got {}", spec.horizon, spec.knots),
            ));
        }
        if spec.generations == 0 {
            return Err(invalid("control.nempc.generations", "must be at least 1, got 0".into()));
        }
        let tournament = match &spec.selection {
            Selection::Elitism(_) => None,
            Selection::Tournament(t) if t.size == 0 || t.size > population => {
                return Err(invalid(
                    "control.nempc.selection.size",
                    format!("must be between 1 and the population ({population}), got {}", t.size),
                ))
            }
            Selection::Tournament(t) => Some(t.size),
        };
        Ok(Self {
            trials,
            population,
            parents: spec.parents,
            strangers: spec.strangers,
            children: population - spec.parents - spec.strangers,
            horizon: spec.horizon,
            knots: spec.knots,
            generations: spec.generations,
            tournament,
            nx,
            nu,
            n,
        })
    }

    /// Host draws per trial and generation: tournament winners, strangers, children's gene sources, mutations.
    fn draws(&self) -> usize {
        let genes = self.knots * self.nu;
        let winners = if self.tournament.is_some() { self.parents - 1 } else { 0 };
        winners + self.strangers * genes + 2 * self.children * genes
    }
}

/// Batched NEMPC: E trials (the model's members), each with its own state, RNG stream and population.
pub struct Nempc {
    planning: Planning,
    sizes: Sizes,
    shift_warm_start: bool,
    mutation_probability: f64,
    seeds: Vec<u64>,
    rngs: Vec<Rng>,
    /// Mutation standard deviation per input.
    mutation_std: Vec<f64>,
    /// `[K, K]`: knot values one control step later along the interpolated trajectory.
    shift: Tensor,
    /// `[E, P, K, nu]` between control steps; member 0 is the trajectory applied last.
    population: Option<Tensor>,
    last: StepStats,
    nan_total: Vec<usize>,
}

/// NEMPC's own settings, checked (the cost, bounds, states and seeds are `Planning`'s): the first problem found,
/// in the order of the settings.
fn checked(spec: &NempcSpec, planning: &Planning) -> Result<(Sizes, Vec<f64>), ControlError> {
    let sizes = Sizes::of(spec, planning.trials, planning.nx, planning.nu, planning.n)?;
    let p = spec.mutation_probability;
    if !(0.0..=1.0).contains(&p) {
        return Err(invalid("control.nempc.mutation_probability", format!("must be in [0, 1], got {p}")));
    }
    let mutation_std: Vec<f64> =
        planning.u_min.iter().zip(&planning.u_max).map(|(&lo, &hi)| spec.mutation_noise.std_for(lo, hi)).collect();
    if let Some(bad) = mutation_std.iter().find(|s| !(s.is_finite() && **s >= 0.0)) {
        return Err(invalid("control.nempc.mutation_noise.value", format!("must be zero or positive, got {bad}")));
    }
    Ok((sizes, mutation_std))
}

fn invalid(field: &str, reason: String) -> ControlError {
    ControlError::Nempc { field: field.to_string(), reason }
}

impl Nempc {
    /// NEMPC with the settings of `control.nempc` at `control.rate` for `model`'s members, one trial each. `bounds`
    /// are the plant's (commands stay inside its input bounds), `states` the indices of the states of interest,
    /// `seeds[k]` trial k's RNG seed (so trial k alone with `seeds[k]` does what it does in the batch).
    pub fn new(
        model: Box<dyn RolloutModel>,
        control: &ControlSpec,
        bounds: &Bounds,
        states: &[usize],
        seeds: &[u64],
    ) -> Result<Self, ControlError> {
        let spec = &control.nempc;
        // The shape's own rules come first, so that a bad horizon is named before the cost is built over it.
        Sizes::of(spec, model.members(), model.state_dim(), model.input_dim(), states.len())?;
        let shape = PlanShape { horizon: spec.horizon, knots: spec.knots };
        let planning = Planning::new(model, control, bounds, states, seeds, shape)?;
        let (sizes, mutation_std) = checked(spec, &planning)?;
        let (h, k) = (spec.horizon, spec.knots);
        let shift = planning.upload(&shift(h, k), &[k as i64, k as i64]);
        Ok(Self {
            sizes,
            shift_warm_start: spec.shift_warm_start,
            mutation_probability: spec.mutation_probability,
            seeds: seeds.to_vec(),
            rngs: seeds.iter().map(|&s| Rng::new(s)).collect(),
            mutation_std,
            shift,
            population: None,
            last: StepStats::default(),
            nan_total: vec![0; sizes.trials],
            planning,
        })
    }

    /// What the last call of `act` found.
    pub fn last_step(&self) -> &StepStats {
        &self.last
    }

    /// Per trial, NaN or infinite candidate costs since the run started (step 0).
    pub fn nan_costs_total(&self) -> &[usize] {
        &self.nan_total
    }

    /// The model's state one control period after `measured` (trials × nx) under `u` (trials × nu): where the
    /// state will be when a command solved now lands (live control plans from it).
    pub fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        self.planning.predict(measured, u)
    }

    /// The plan of the last step: per trial, the commands of the best trajectory at every horizon step (trials ×
    /// horizon × nu); entry 0 is the command that step applied. Empty before the first step.
    pub fn plan(&self) -> Vec<f64> {
        let Some(population) = &self.population else {
            return Vec::new();
        };
        let best = tch::no_grad(|| self.planning.interpolation.matmul(&population.select(1, 0)));
        Planning::download(&best).unwrap_or_default()
    }

    /// Starts a run: every trial's stream from its seed and a population drawn uniformly inside the bounds.
    fn reset(&mut self) {
        let s = self.sizes;
        self.rngs = self.seeds.iter().map(|&seed| Rng::new(seed)).collect();
        let mut values = Vec::with_capacity(s.trials * s.population * s.knots * s.nu);
        for rng in &mut self.rngs {
            for _ in 0..s.population * s.knots {
                for (lo, hi) in self.planning.u_min.iter().zip(&self.planning.u_max) {
                    values.push(rng.range(*lo, *hi));
                }
            }
        }
        let shape = [s.trials as i64, s.population as i64, s.knots as i64, s.nu as i64];
        self.population = Some(self.planning.upload(&values, &shape));
        self.nan_total = vec![0; s.trials];
    }

    /// One generation's draws for one trial, appended in the order `breed` reads them.
    fn draw(&self, rng: &mut Rng, out: &mut Vec<f64>) {
        let s = self.sizes;
        if let Some(size) = s.tournament {
            // Ranks, not members: the winner of a tournament among uniformly drawn members is the best-ranked one,
            // and members drawn uniformly have uniformly drawn ranks. Parent 0 is the best member (rank 0).
            for _ in 1..s.parents {
                let winner = (0..size).map(|_| rng.below(s.population as u64)).min().unwrap_or(0);
                out.push(winner as f64);
            }
        }
        for _ in 0..s.strangers * s.knots {
            for (lo, hi) in self.planning.u_min.iter().zip(&self.planning.u_max) {
                out.push(rng.range(*lo, *hi));
            }
        }
        // Crossover: each gene (knot × input) of a child comes from one of its two parents.
        let genes = s.knots * s.nu;
        for _ in 0..s.children {
            let a = rng.below(s.parents as u64) as f64;
            let b = rng.below(s.parents as u64) as f64;
            let mut bits = 0;
            for g in 0..genes {
                if g % 64 == 0 {
                    bits = rng.next_u64();
                }
                out.push(if (bits >> (g % 64)) & 1 == 1 { a } else { b });
            }
        }
        for _ in 0..s.children * s.knots {
            for &std in &self.mutation_std {
                let mutate = rng.uniform() < self.mutation_probability;
                out.push(if mutate { std * rng.normal() } else { 0.0 });
            }
        }
    }

    /// The next population from `population` and its `costs`, with the generation's `draws [E, D]`; returns it
    /// with the best cost `[E]` and the count of non-finite costs `[E]`. Member 0 of the result is the best.
    fn breed(&self, population: &Tensor, costs: &Tensor, draws: &Tensor) -> (Tensor, Tensor, Tensor) {
        let s = self.sizes;
        let (e, k, nu) = (s.trials as i64, s.knots as i64, s.nu as i64);
        let (parents, strangers, children) = (s.parents as i64, s.strangers as i64, s.children as i64);
        let bad = costs.isfinite().logical_not();
        let nan = bad.sum_dim_intlist(1, false, Kind::Int64);
        let (sorted, order) = costs.masked_fill(&bad, f64::INFINITY).sort_stable(true, 1, false);
        let best = sorted.select(1, 0);

        let mut at = 0;
        let mut take = |len: i64| {
            let section = draws.narrow(1, at, len);
            at += len;
            section
        };
        let chosen = match s.tournament {
            None => order.narrow(1, 0, parents),
            Some(_) => {
                let winners = take(parents - 1).to_kind(Kind::Int64);
                let ranks = Tensor::cat(&[Tensor::zeros([e, 1], (Kind::Int64, self.planning.device)), winners], 1);
                order.gather(1, &ranks, false)
            }
        };
        let chosen = chosen.view([e, parents, 1, 1]).expand([e, parents, k, nu], false);
        let parent_pop = population.gather(1, &chosen, false);
        let stranger_pop = take(strangers * k * nu).reshape([e, strangers, k, nu]);
        let sources = take(children * k * nu).to_kind(Kind::Int64).reshape([e, children, k, nu]);
        let mutation = take(children * k * nu).reshape([e, children, k, nu]);
        let child_pop = (parent_pop.gather(1, &sources, false) + mutation)
            .clamp_tensor(Some(&self.planning.lo), Some(&self.planning.hi));
        (Tensor::cat(&[parent_pop, stranger_pop, child_pop], 1), best, nan)
    }

    #[cfg(test)]
    fn population(&self) -> Tensor {
        self.population.as_ref().expect("a step has run").shallow_clone()
    }
}

impl Controller for Nempc {
    fn name(&self) -> String {
        format!("nempc-{}", self.planning.model().name())
    }

    fn trials(&self) -> usize {
        self.sizes.trials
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
        let one_thread = self.planning.ops_on_one_thread(self.sizes.population);
        planner_step(self.name(), step, checked, one_thread, || self.solve(step, t, measured, last_u, reference))
    }

    /// Trial 0's best trajectory after its first command.
    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        let s = self.sizes;
        self.plan().chunks_exact(s.nu).take(s.horizon).skip(1).map(<[f64]>::to_vec).collect()
    }
}

impl Nempc {
    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        last_u: &[f64],
        reference: &Reference,
    ) -> Result<Vec<f64>, String> {
        let s = self.sizes;
        if step == 0 || self.population.is_none() {
            self.reset();
        } else if self.shift_warm_start && s.knots > 1 {
            let shifted = self.shift.matmul(self.population.as_ref().expect("population exists"));
            self.population = Some(shifted);
        }
        // One upload per step: per trial its state, last command and the generations' draws; then the reference
        // (the states a horizon predicts follow the commands from t, t + dt, …, so they are compared from t + dt).
        let (row, d) = (s.nx + s.nu + s.generations * s.draws(), s.draws());
        let mut host = Vec::with_capacity(s.trials * row + s.horizon * s.n);
        let mut rngs = std::mem::take(&mut self.rngs);
        for (k, rng) in rngs.iter_mut().enumerate() {
            host.extend_from_slice(&measured[k * s.nx..(k + 1) * s.nx]);
            host.extend_from_slice(&last_u[k * s.nu..(k + 1) * s.nu]);
            for _ in 0..s.generations {
                self.draw(rng, &mut host);
            }
        }
        self.rngs = rngs;
        debug_assert_eq!(host.len(), s.trials * row);
        host.extend(self.planning.reference_ahead(reference, t));
        let all = self.planning.upload(&host, &[host.len() as i64]);
        let per_trial = all.narrow(0, 0, (s.trials * row) as i64).view([s.trials as i64, row as i64]);
        let reference = all.narrow(0, (s.trials * row) as i64, (s.horizon * s.n) as i64).view([s.horizon as i64, -1]);
        let x0 = per_trial.narrow(1, 0, s.nx as i64);
        let u_prev = per_trial.narrow(1, s.nx as i64, s.nu as i64);

        let mut population = self.population.take().expect("population exists");
        let (device, kind) = (self.planning.device, self.planning.kind);
        let mut nan = Tensor::zeros([s.trials as i64], (Kind::Int64, device));
        let mut best = Tensor::zeros([s.trials as i64], (kind, device));
        for g in 0..s.generations {
            let draws = per_trial.narrow(1, (s.nx + s.nu + g * d) as i64, d as i64);
            let costs = self.planning.costs(&population, &x0, &u_prev, &reference);
            let (next, b, count) = self.breed(&population, &costs, &draws);
            population = next;
            best = b;
            nan += count;
        }
        // Member 0 is the best of the last evaluation; its first interpolated command is applied.
        let command = self.planning.interpolation.narrow(0, 0, 1).matmul(&population.select(1, 0)).squeeze_dim(1);
        let out = Tensor::cat(&[command, best.unsqueeze(1), nan.to_kind(kind).unsqueeze(1)], 1);
        let out = Planning::download(&out)?;
        self.population = Some(population);

        let width = s.nu + 2;
        let mut commands = Vec::with_capacity(s.trials * s.nu);
        self.last = StepStats { best_cost: Vec::with_capacity(s.trials), nan_costs: Vec::with_capacity(s.trials) };
        for (k, row) in out.chunks_exact(width).enumerate() {
            commands.extend_from_slice(&row[..s.nu]);
            self.last.best_cost.push(row[s.nu]);
            let count = row[s.nu + 1] as usize;
            self.last.nan_costs.push(count);
            self.nan_total[k] += count;
        }
        Ok(commands)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::control::analytical::AnalyticalModel;
    use crate::control::learned_rollout::tests::random_model;
    use crate::control::learned_rollout::{LearnedRollout, RolloutKernel};
    use crate::control::planning::interpolation;
    use crate::control::trial::{run_trials, ClosedLoopResult};
    use crate::plant::{Pendulum, Plant};
    use crate::spec::RolloutPrecision;
    use crate::spec::{
        Activation, ElitismSelection, NempcSpec, ReferenceSpec, StepsReference, Target, TournamentSelection,
    };
    use tch::Device;

    fn pendulum_spec(nempc: NempcSpec, duration: f64) -> ControlSpec {
        ControlSpec {
            rate: 50.0,
            duration,
            substeps: 2,
            reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![0.3]], hold: 100.0 }),
            nempc,
            ..Default::default()
        }
    }

    fn small(selection: Selection) -> NempcSpec {
        NempcSpec {
            population: 120,
            parents: 40,
            strangers: 20,
            horizon: 25,
            knots: 1,
            selection,
            mutation_noise: crate::spec::MutationNoise::Fraction(crate::spec::NoiseValue { value: 0.02 }),
            ..Default::default()
        }
    }

    fn tournament() -> Selection {
        Selection::Tournament(TournamentSelection { size: 5 })
    }

    fn elitism() -> Selection {
        Selection::Elitism(ElitismSelection {})
    }

    fn analytical(plant: &Arc<dyn Plant>, spec: &ControlSpec, trials: usize) -> Box<dyn RolloutModel> {
        Box::new(AnalyticalModel::new(plant.clone(), spec.period(), spec.substeps, trials))
    }

    fn reference(plant: &dyn Plant, spec: &ControlSpec) -> Reference {
        Reference::new(&spec.reference, &crate::plant::Robot::of(plant), &[1], std::path::Path::new(".")).unwrap()
    }

    /// Always the same command, for the uncontrolled comparison.
    struct Hold(f64);

    impl Controller for Hold {
        fn name(&self) -> String {
            "hold".into()
        }
        fn trials(&self) -> usize {
            1
        }
        fn act(&mut self, _: usize, _: f64, _: &[f64], _: &[f64], _: &Reference) -> Result<Vec<f64>, ControlError> {
            Ok(vec![self.0])
        }
    }

    fn final_error(res: &ClosedLoopResult, target: f64) -> f64 {
        let theta: Vec<f64> = res.trajectory.state.chunks_exact(2).map(|x| x[1]).collect();
        theta[theta.len() - 10..].iter().map(|t| (t - target).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn analytical_nempc_holds_the_pendulum_at_a_set_point() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let x0 = plant.default_state(); // 0.1 rad from upright, at rest: falls without control
        let uncontrolled = {
            let spec = pendulum_spec(small(tournament()), 3.0);
            let r = reference(plant.as_ref(), &spec);
            run_trials(plant.as_ref(), &mut Hold(0.0), &spec, &r, &[1], &x0, 0).unwrap().remove(0)
        };
        // Tournament with a constant command; elitism with three knots and the shifted warm start; R > 0.
        let variants = [
            small(tournament()),
            NempcSpec { knots: 3, shift_warm_start: true, ..small(elitism()) },
            NempcSpec { r: vec![0.5], generations: 2, ..small(tournament()) },
        ];
        for nempc in variants {
            let spec = pendulum_spec(nempc.clone(), 3.0);
            let r = reference(plant.as_ref(), &spec);
            let mut c = Nempc::new(analytical(&plant, &spec, 1), &spec, plant.bounds(), &[1], &[7]).unwrap();
            let res = run_trials(plant.as_ref(), &mut c, &spec, &r, &[1], &x0, 0).unwrap().remove(0);
            let err = final_error(&res, 0.3);
            assert!(err < 0.005, "{nempc:?}: final error {err}");
            assert!(
                res.iae.total < 0.05 * uncontrolled.iae.total,
                "{nempc:?}: IAE {} vs {} uncontrolled",
                res.iae.total,
                uncontrolled.iae.total
            );
            assert_eq!(c.nan_costs_total(), [0]);
        }
        assert!(final_error(&uncontrolled, 0.3) > 1.0);
    }

    #[test]
    fn the_best_cost_never_rises_at_a_fixed_state() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        for (selection, generations) in [(elitism(), 1), (tournament(), 1), (tournament(), 3)] {
            let spec = pendulum_spec(NempcSpec { knots: 3, generations, ..small(selection.clone()) }, 1.0);
            let r = reference(plant.as_ref(), &spec);
            let mut c = Nempc::new(analytical(&plant, &spec, 1), &spec, plant.bounds(), &[1], &[3]).unwrap();
            let (x, u) = ([0.4, -0.2], [0.0]);
            let mut costs = Vec::new();
            for step in 0..12 {
                c.act(step, 0.0, &x, &u, &r).unwrap();
                costs.push(c.last_step().best_cost[0]);
            }
            for w in costs.windows(2) {
                assert!(w[1] <= w[0], "{selection:?} × {generations}: best cost rose: {costs:?}");
            }
            // And the search does improve on the first draw, so the check above has teeth.
            assert!(costs[11] < costs[0] * 0.999, "{selection:?}: no progress: {costs:?}");
        }
    }

    #[test]
    fn knot_interpolation_is_piecewise_linear_between_evenly_spaced_knots() {
        let (h, k) = (7, 3);
        let knots = [0.5, -1.0, 2.0];
        let w = interpolation(h, k);
        // Independently: knots at steps 0, 3 and 6; linear in between.
        let expect = [0.5, 0.0, -0.5, -1.0, 0.0, 1.0, 2.0];
        for (i, e) in expect.iter().enumerate() {
            let got: f64 = (0..k).map(|j| w[i * k + j] * knots[j]).sum();
            assert!((got - e).abs() < 1e-12, "step {i}: {got} vs {e}");
        }
        // One knot is a constant command; as many knots as steps is the identity.
        assert_eq!(interpolation(4, 1), vec![1.0; 4]);
        let id = interpolation(3, 3);
        assert_eq!(id, vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
        // Knots at 0, 2.5, 5: step 1 is 0.4 of the way from knot 0 to knot 1.
        let w = interpolation(6, 3);
        assert!((w[3] - 0.6).abs() < 1e-12 && (w[4] - 0.4).abs() < 1e-12 && w[5] == 0.0);

        // Shifting a ramp through the knots moves it one step earlier, held at the end.
        let sh = shift(h, k);
        let shifted: Vec<f64> = (0..k).map(|a| (0..k).map(|b| sh[a * k + b] * knots[b]).sum()).collect();
        for (got, e) in shifted.iter().zip([0.0, 0.0, 2.0]) {
            assert!((got - e).abs() < 1e-12, "{shifted:?}");
        }
        assert_eq!(shift(5, 1), vec![1.0]);
    }

    #[test]
    fn bad_settings_name_their_field() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let build = |nempc: NempcSpec, bounds: &Bounds| {
            let spec = pendulum_spec(nempc, 1.0);
            Nempc::new(analytical(&plant, &spec, 1), &spec, bounds, &[1], &[0]).err().expect("invalid").to_string()
        };
        let b = plant.bounds().clone();
        let cases = [
            (NempcSpec { parents: 80, strangers: 40, ..small(elitism()) }, "control.nempc.parents"),
            (NempcSpec { parents: 0, ..small(elitism()) }, "control.nempc.parents"),
            (NempcSpec { population: 1, ..small(elitism()) }, "control.nempc.population"),
            (small(Selection::Tournament(TournamentSelection { size: 121 })), "control.nempc.selection.size"),
            (NempcSpec { knots: 26, ..small(elitism()) }, "control.nempc.knots"),
            (NempcSpec { horizon: 0, ..small(elitism()) }, "control.nempc.horizon"),
            (NempcSpec { generations: 0, ..small(elitism()) }, "control.nempc.generations"),
            (NempcSpec { mutation_probability: 1.2, ..small(elitism()) }, "control.nempc.mutation_probability"),
            (NempcSpec { q: vec![1.0, 2.0], ..small(elitism()) }, "control.nempc.q"),
            (NempcSpec { r: vec![-1.0], ..small(elitism()) }, "control.nempc.r"),
            (NempcSpec { terminal_weight: f64::NAN, ..small(elitism()) }, "control.nempc.terminal_weight"),
        ];
        for (nempc, field) in cases {
            let e = build(nempc, &b);
            assert!(e.contains(&format!("`{field}`")), "expected {field} in: {e}");
        }
        let swapped = Bounds { u_min: vec![2.0], u_max: vec![-2.0], ..b.clone() };
        assert!(build(small(elitism()), &swapped).contains("input 0"));
        // A tournament as large as the population is allowed.
        let spec = pendulum_spec(small(Selection::Tournament(TournamentSelection { size: 120 })), 1.0);
        assert!(Nempc::new(analytical(&plant, &spec, 1), &spec, &b, &[1], &[0]).is_ok());
        // One seed per trial.
        let spec = pendulum_spec(small(elitism()), 1.0);
        assert!(matches!(Nempc::new(analytical(&plant, &spec, 2), &spec, &b, &[1], &[0]), Err(ControlError::Setup(_))));
    }

    /// x⁺ = x + u on one state and one input; with `nan_above`, a command above it makes the prediction NaN.
    struct Integrator {
        nan_above: Option<f64>,
    }

    impl RolloutModel for Integrator {
        fn name(&self) -> String {
            "integrator".into()
        }
        fn members(&self) -> usize {
            1
        }
        fn state_dim(&self) -> usize {
            1
        }
        fn input_dim(&self) -> usize {
            1
        }
        fn device(&self) -> Device {
            Device::Cpu
        }
        fn kind(&self) -> Kind {
            Kind::Double
        }
        fn step(&self, x: &Tensor, u: &Tensor) -> Tensor {
            match self.nan_above {
                Some(limit) => (x + u).masked_fill(&u.gt(limit), f64::NAN),
                None => x + u,
            }
        }
    }

    fn one_state_bounds() -> Bounds {
        Bounds { x_min: vec![-10.0], x_max: vec![10.0], u_min: vec![-1.0], u_max: vec![1.0] }
    }

    #[test]
    fn the_plan_starts_with_the_applied_command_and_the_prediction_is_one_model_step() {
        let plant = Pendulum::default(); // only for the reference's construction
        let spec = ControlSpec {
            rate: 10.0,
            reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![2.0]], hold: 1.0 }),
            nempc: NempcSpec { population: 40, parents: 10, strangers: 10, horizon: 5, knots: 3, ..small(elitism()) },
            ..Default::default()
        };
        let r =
            Reference::new(&spec.reference, &crate::plant::Robot::of(&plant), &[1], std::path::Path::new(".")).unwrap();
        let mut c =
            Nempc::new(Box::new(Integrator { nan_above: None }), &spec, &one_state_bounds(), &[0], &[3]).unwrap();
        assert!(c.plan().is_empty(), "no plan before the first step");
        let u = c.act(0, 0.0, &[0.0], &[0.0], &r).unwrap();
        let plan = c.plan();
        assert_eq!(plan.len(), 5, "one command per horizon step");
        assert!((plan[0] - u[0]).abs() < 1e-12, "{plan:?} vs {u:?}");
        assert!(plan.iter().all(|v| (-1.0..=1.0).contains(v)), "inside the input bounds: {plan:?}");
        // x⁺ = x + u: the prediction is the model's step, not the plant's.
        assert_eq!(c.predict(&[0.25], &[0.5]).unwrap(), [0.75]);
        assert!(c.predict(&[0.25, 1.0], &[0.5]).is_err());
    }

    #[test]
    fn nan_costs_rank_last_and_are_counted() {
        let plant = Pendulum::default(); // only for the reference's construction
        let spec = ControlSpec {
            rate: 10.0,
            reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![100.0]], hold: 1.0 }),
            nempc: NempcSpec { population: 60, parents: 20, strangers: 20, horizon: 4, ..small(elitism()) },
            ..Default::default()
        };
        let r =
            Reference::new(&spec.reference, &crate::plant::Robot::of(&plant), &[1], std::path::Path::new(".")).unwrap();
        let mut c =
            Nempc::new(Box::new(Integrator { nan_above: Some(0.5) }), &spec, &one_state_bounds(), &[0], &[5]).unwrap();
        let mut total = 0;
        for step in 0..5 {
            // Count the doomed candidates before the step evaluates them (the first population is drawn in act).
            let doomed = (step > 0).then(|| c.population().gt(0.5).sum(Kind::Int64).int64_value(&[]) as usize);
            let u = c.act(step, 0.0, &[0.0], &[0.0], &r).unwrap();
            let stats = c.last_step().clone();
            if let Some(d) = doomed {
                assert_eq!(stats.nan_costs, [d], "step {step}");
            }
            total += stats.nan_costs[0];
            // The reference is far above: the largest command wins, but never a NaN one.
            assert!(u[0] <= 0.5 && stats.best_cost[0].is_finite(), "step {step}: {u:?} {stats:?}");
        }
        assert!(total > 20, "the test needs NaN candidates; got {total}");
        assert_eq!(c.nan_costs_total(), [total]);
        // With everything above 0.5 NaN, the search settles just below it.
        let u = c.act(5, 0.0, &[0.0], &[0.0], &r).unwrap();
        assert!(u[0] > 0.4, "{u:?}");
    }

    #[test]
    fn the_cost_is_paper_eq_3_with_a_terminal_weight() {
        let nempc = NempcSpec {
            population: 3,
            parents: 1,
            strangers: 1,
            horizon: 3,
            knots: 2,
            q: vec![2.0],
            r: vec![0.5],
            terminal_weight: 3.0,
            ..small(elitism())
        };
        let spec = ControlSpec { rate: 10.0, nempc, ..Default::default() };
        let c = Nempc::new(Box::new(Integrator { nan_above: None }), &spec, &one_state_bounds(), &[0], &[0]).unwrap();
        // Knots (start, end) per candidate over 3 steps: commands start, mid, end.
        let knots = [[0.2, 0.6], [-1.0, 1.0], [0.0, 0.0]];
        let pop = Tensor::from_slice(&knots.concat()).view([1, 3, 2, 1]);
        let (x0, u_prev) = (0.1f64, 0.3f64);
        let reference = [1.0f64, 0.5, -0.5];
        let got = c.planning.costs(
            &pop,
            &Tensor::from_slice(&[x0]).view([1, 1]),
            &Tensor::from_slice(&[u_prev]).view([1, 1]),
            &Tensor::from_slice(&reference).view([3, 1]),
        );
        for (m, kn) in knots.iter().enumerate() {
            let u = [kn[0], 0.5 * (kn[0] + kn[1]), kn[1]];
            let (mut x, mut prev, mut expect) = (x0, u_prev, 0.0);
            for i in 0..3 {
                x += u[i];
                let w = if i == 2 { 3.0 } else { 1.0 };
                expect += w * 2.0 * (x - reference[i]).powi(2) + 0.5 * (u[i] - prev).powi(2);
                prev = u[i];
            }
            let cost = got.double_value(&[0, m as i64]);
            assert!((cost - expect).abs() < 1e-12, "candidate {m}: {cost} vs {expect}");
        }
    }

    #[test]
    fn a_batched_trial_equals_the_same_trial_alone() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let spec = pendulum_spec(NempcSpec { knots: 2, ..small(tournament()) }, 0.4);
        let r = reference(plant.as_ref(), &spec);
        let (nets, seeds) = ([21u64, 22, 23], [4u64, 5, 6]);
        let x0 = [0.0, 0.1, 0.3, -0.2, -0.5, 0.05];
        // The fused kernel (f32 and, where the CPU has it, fp16) and libtorch.
        let paths = [
            (RolloutKernel::Auto, RolloutPrecision::F32),
            (RolloutKernel::Auto, RolloutPrecision::F16),
            (RolloutKernel::Libtorch, RolloutPrecision::F32),
        ];
        for (kernel, precision) in paths {
            let model = |members: &[u64]| -> Box<dyn RolloutModel> {
                let m = random_model(2, 1, 32, Activation::Relu, Target::DeltaX, members);
                Box::new(LearnedRollout::with(m, kernel, precision))
            };
            let mut batch = Nempc::new(model(&nets), &spec, plant.bounds(), &[1], &seeds).unwrap();
            let together = run_trials(plant.as_ref(), &mut batch, &spec, &r, &[1], &x0, 0).unwrap();
            for k in 0..3 {
                let mut lone =
                    Nempc::new(model(&nets[k..k + 1]), &spec, plant.bounds(), &[1], &seeds[k..k + 1]).unwrap();
                let alone = run_trials(plant.as_ref(), &mut lone, &spec, &r, &[1], &x0[2 * k..2 * k + 2], 0).unwrap();
                let (a, b) = (&together[k].trajectory.command, &alone[0].trajectory.command);
                assert_eq!(a.len(), 20);
                for (i, (p, q)) in a.iter().zip(b).enumerate() {
                    assert!((p - q).abs() < 1e-5, "{kernel:?} {precision:?} trial {k} step {i}: {p} vs {q}");
                }
            }
            // Different trials really differ (different models, seeds and states).
            assert_ne!(together[0].trajectory.command, together[1].trajectory.command);
        }
    }

    #[test]
    fn the_same_seed_repeats_and_another_seed_differs() {
        let plant: Arc<dyn Plant> = Arc::new(Pendulum::default());
        let spec = pendulum_spec(small(tournament()), 0.2);
        let r = reference(plant.as_ref(), &spec);
        let run = |seed: u64| {
            let mut c = Nempc::new(analytical(&plant, &spec, 1), &spec, plant.bounds(), &[1], &[seed]).unwrap();
            let first = run_trials(plant.as_ref(), &mut c, &spec, &r, &[1], &[0.0, 0.1], 0).unwrap();
            // A second run on the same controller starts over at step 0.
            let again = run_trials(plant.as_ref(), &mut c, &spec, &r, &[1], &[0.0, 0.1], 0).unwrap();
            assert_eq!(first[0].trajectory.command, again[0].trajectory.command);
            first.into_iter().next().unwrap().trajectory.command
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }
}
