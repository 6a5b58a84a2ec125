//! The sampling planners beside NEMPC: which controller drives the closed-loop trials (`control.controller`), and
//! the settings of MPPI (`control.mppi`) and of CEM / iCEM (`control.cem`), with their checks. Every planner plans
//! on NEMPC's cost (`control.nempc.q`, `r`, `terminal_weight`), so that a study compares them on one objective.
//! The types all the planners' sections share (a rollout's precision, a noise value) are here too, so that
//! `control` imports this file and never the other way round.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::problems::Problems;
use super::tagged::tagged_enum;

/// The controller that plans on the learned models (and, as the analytical baseline, on the true plant).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ControllerChoice {
    /// The genetic algorithm of the MoLDy paper (`control.nempc`).
    #[default]
    Nempc,
    /// Model-predictive path integral control (`control.mppi`).
    Mppi,
    /// The cross-entropy method, iCEM with colored noise and kept elites (`control.cem`).
    Cem,
}

impl ControllerChoice {
    pub const ALL: [ControllerChoice; 3] = [Self::Nempc, Self::Mppi, Self::Cem];

    /// The name a spec, a study level and `--controller` use.
    pub fn name(self) -> &'static str {
        match self {
            Self::Nempc => "nempc",
            Self::Mppi => "mppi",
            Self::Cem => "cem",
        }
    }

    /// Its name in prose and figures: `NEMPC`, `MPPI`, `CEM`.
    pub fn label(self) -> &'static str {
        match self {
            Self::Nempc => "NEMPC",
            Self::Mppi => "MPPI",
            Self::Cem => "CEM",
        }
    }

    /// The keys of its candidates per rollout and of its horizon.
    pub fn rollout_keys(self) -> (&'static str, &'static str) {
        match self {
            Self::Nempc => ("control.nempc.population", "control.nempc.horizon"),
            Self::Mppi => ("control.mppi.samples", "control.mppi.horizon"),
            Self::Cem => ("control.cem.population", "control.cem.horizon"),
        }
    }

    /// The controller called `name`; the error lists the names.
    pub fn named(name: &str) -> Result<Self, String> {
        Self::ALL
            .into_iter()
            .find(|c| c.name() == name)
            .ok_or_else(|| format!("`{name}` is not a controller (allowed: {})", Self::ALL.map(Self::name).join(", ")))
    }
}

impl std::fmt::Display for ControllerChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.pad(self.name())
    }
}

/// Element type of a learned model's rollout arithmetic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RolloutPrecision {
    #[default]
    F32,
    /// IEEE half precision: the fused AVX512-FP16 kernel where the CPU has it, libtorch fp16 otherwise.
    F16,
    /// bfloat16 on libtorch (AMX on CPUs that have it, tensor cores on GPUs).
    Bf16,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoiseValue {
    /// Standard deviation (a fraction of the range, or input units, as the kind says).
    pub value: f64,
}

/// Standard deviation of a sampling planner's noise, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PlanNoise {
    /// A fraction of each input's range.
    Fraction(NoiseValue),
    /// In input units, one value per plant input.
    Absolute(NoiseValues),
}

tagged_enum!(PlanNoise, "kind", {
    "fraction" => Fraction(NoiseValue),
    "absolute" => Absolute(NoiseValues),
});

impl PlanNoise {
    /// The standard deviation of input `j` spanning `lo..hi` (`None` when an absolute list has no entry for it).
    pub fn std_for(&self, j: usize, lo: f64, hi: f64) -> Option<f64> {
        match self {
            PlanNoise::Fraction(n) => Some(n.value * (hi - lo)),
            PlanNoise::Absolute(n) => n.values.get(j).copied(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NoiseValues {
    /// Standard deviation per plant input, in its unit.
    pub values: Vec<f64>,
}

/// What a planner keeps of its plan from one control step to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum WarmStart {
    /// The plan moved one control step forward, its last command held.
    #[default]
    Shift,
    /// Nothing: every step starts from the middle of the input bounds.
    None,
}

/// MPPI (Williams et al. 2017, information-theoretic MPC): each iteration perturbs the plan with Gaussian noise,
/// rolls every sample over the horizon and moves the plan to the samples' average weighted by
/// exp(−(cost − min cost)/λ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct MppiSpec {
    /// Noisy command trajectories rolled out per iteration (the first is the plan itself).
    pub samples: usize,
    /// Prediction horizon, control steps.
    pub horizon: usize,
    /// Knot points per input over the horizon, linearly interpolated as NEMPC's; absent: one per horizon step.
    pub knots: Option<usize>,
    /// Updates of the plan per control step.
    pub iterations: usize,
    /// λ, in cost units: lower follows the best samples more closely.
    pub temperature: f64,
    /// Standard deviation of the noise added to the plan's knots.
    pub noise: PlanNoise,
    pub warm_start: WarmStart,
    /// Arithmetic of a learned model's network in the rollout (as `control.nempc.precision`).
    pub precision: RolloutPrecision,
}

impl Default for MppiSpec {
    fn default() -> Self {
        Self {
            samples: 1000,
            horizon: 50,
            knots: None,
            iterations: 1,
            temperature: 0.1,
            noise: PlanNoise::Fraction(NoiseValue { value: 0.1 }),
            warm_start: WarmStart::Shift,
            precision: RolloutPrecision::F32,
        }
    }
}

/// CEM: each iteration draws a population around a Gaussian over the plan's knots and refits the Gaussian to the
/// lowest-cost elites. With `noise_exponent` > 0 the draws are colored noise (power ∝ 1/f^β along the horizon)
/// and with `keep_elites` the best of one iteration join the next: iCEM (Pinneri et al. 2020).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct CemSpec {
    /// Candidate command trajectories per iteration.
    pub population: usize,
    /// Lowest-cost candidates the Gaussian is refitted to.
    pub elites: usize,
    /// Refits per control step.
    pub iterations: usize,
    /// α: weight of the old mean and deviation in each refit (0 = the elites' alone).
    pub momentum: f64,
    /// β: 0 draws white noise, 2 iCEM's colored noise (smoother plans).
    pub noise_exponent: f64,
    /// Elites carried into the next iteration's population, and (shifted) into the next step's first.
    pub keep_elites: usize,
    /// Standard deviation of the Gaussian at the start of every control step.
    pub noise: PlanNoise,
    /// Prediction horizon, control steps.
    pub horizon: usize,
    /// Knot points per input over the horizon, as `control.mppi.knots`.
    pub knots: Option<usize>,
    pub warm_start: WarmStart,
    /// Arithmetic of a learned model's network in the rollout (as `control.nempc.precision`).
    pub precision: RolloutPrecision,
}

impl Default for CemSpec {
    fn default() -> Self {
        Self {
            population: 1000,
            elites: 100,
            iterations: 3,
            momentum: 0.1,
            noise_exponent: 2.0,
            keep_elites: 30,
            noise: PlanNoise::Fraction(NoiseValue { value: 0.25 }),
            horizon: 50,
            knots: None,
            warm_start: WarmStart::Shift,
            precision: RolloutPrecision::F32,
        }
    }
}

/// The knots a planner with `knots` over `horizon` steps plans.
pub fn knots_of(knots: Option<usize>, horizon: usize) -> usize {
    knots.unwrap_or(horizon)
}

/// Every problem of the sampling planners' sections for a plant with `inputs` inputs.
pub(super) fn check_planners(p: &mut Problems, mppi: &MppiSpec, cem: &CemSpec, inputs: usize) {
    p.0.extend(mppi_problems(mppi, inputs));
    p.0.extend(cem_problems(cem, inputs));
}

/// Every problem of `control.mppi` for a plant with `inputs` inputs, as (field path, message): the one set of
/// rules, whether the spec's check asks or an MPPI built in code.
pub fn mppi_problems(mppi: &MppiSpec, inputs: usize) -> Vec<(String, String)> {
    let mut p = Problems::default();
    p.at_least_one("control.mppi.samples", mppi.samples);
    p.horizon_and_knots("control.mppi", mppi.horizon, mppi.knots);
    p.at_least_one("control.mppi.iterations", mppi.iterations);
    p.positive("control.mppi.temperature", mppi.temperature);
    p.plan_noise("control.mppi.noise", &mppi.noise, inputs);
    p.0
}

/// Every problem of `control.cem` for a plant with `inputs` inputs, as `mppi_problems`.
pub fn cem_problems(cem: &CemSpec, inputs: usize) -> Vec<(String, String)> {
    let mut p = Problems::default();
    if cem.population < 2 {
        p.fail("control.cem.population", format!("must be at least 2, got {}", cem.population));
    }
    if cem.elites < 2 {
        p.fail("control.cem.elites", format!("must be at least 2 (a deviation needs two), got {}", cem.elites));
    }
    if cem.elites > cem.population {
        p.fail("control.cem.elites", format!("cannot exceed the population ({} > {})", cem.elites, cem.population));
    }
    if cem.keep_elites > cem.elites {
        p.fail("control.cem.keep_elites", format!("cannot exceed the elites ({} > {})", cem.keep_elites, cem.elites));
    }
    p.at_least_one("control.cem.iterations", cem.iterations);
    if !(cem.momentum.is_finite() && (0.0..1.0).contains(&cem.momentum)) {
        p.fail("control.cem.momentum", format!("must be in [0, 1), got {}", cem.momentum));
    }
    if !(cem.noise_exponent.is_finite() && (0.0..=4.0).contains(&cem.noise_exponent)) {
        p.fail("control.cem.noise_exponent", format!("must be between 0 and 4, got {}", cem.noise_exponent));
    }
    p.horizon_and_knots("control.cem", cem.horizon, cem.knots);
    p.plan_noise("control.cem.noise", &cem.noise, inputs);
    p.0
}

impl Problems {
    fn horizon_and_knots(&mut self, section: &str, horizon: usize, knots: Option<usize>) {
        self.at_least_one(&format!("{section}.horizon"), horizon);
        if let Some(k) = knots {
            self.at_least_one(&format!("{section}.knots"), k);
            if k > horizon {
                self.fail(&format!("{section}.knots"), format!("cannot exceed the horizon ({k} > {horizon})"));
            }
        }
    }

    fn plan_noise(&mut self, field: &str, noise: &PlanNoise, inputs: usize) {
        match noise {
            PlanNoise::Fraction(n) => self.positive(&format!("{field}.value"), n.value),
            PlanNoise::Absolute(n) => {
                let at = format!("{field}.values");
                if n.values.len() != inputs {
                    self.fail(&at, format!("needs one value per plant input ({inputs}), got {}", n.values.len()));
                }
                if let Some(bad) = n.values.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
                    self.fail(&at, format!("must be positive numbers, got {bad}"));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fields(mppi: MppiSpec, cem: CemSpec) -> Vec<String> {
        let mut p = Problems::default();
        check_planners(&mut p, &mppi, &cem, 2);
        p.0.into_iter().map(|(f, _)| f).collect()
    }

    #[test]
    fn the_defaults_are_clean_and_each_rule_names_its_field() {
        let (m, c) = (MppiSpec::default(), CemSpec::default());
        assert_eq!(fields(m.clone(), c.clone()), Vec::<String>::new());
        let mppi = |m: MppiSpec| fields(m, CemSpec::default());
        let cem = |c: CemSpec| fields(MppiSpec::default(), c);
        assert_eq!(mppi(MppiSpec { temperature: 0.0, ..m.clone() }), ["control.mppi.temperature"]);
        assert_eq!(mppi(MppiSpec { temperature: -1.0, ..m.clone() }), ["control.mppi.temperature"]);
        assert_eq!(mppi(MppiSpec { samples: 0, ..m.clone() }), ["control.mppi.samples"]);
        assert_eq!(mppi(MppiSpec { knots: Some(51), ..m.clone() }), ["control.mppi.knots"]);
        assert_eq!(
            mppi(MppiSpec { horizon: 0, knots: Some(0), ..m.clone() }),
            ["control.mppi.horizon", "control.mppi.knots"]
        );
        let negative = PlanNoise::Absolute(NoiseValues { values: vec![0.1, -0.2] });
        assert_eq!(mppi(MppiSpec { noise: negative, ..m.clone() }), ["control.mppi.noise.values"]);
        let short = PlanNoise::Absolute(NoiseValues { values: vec![0.1] });
        assert_eq!(mppi(MppiSpec { noise: short, ..m.clone() }), ["control.mppi.noise.values"]);
        let zero = PlanNoise::Fraction(NoiseValue { value: 0.0 });
        assert_eq!(mppi(MppiSpec { noise: zero, ..m.clone() }), ["control.mppi.noise.value"]);

        assert_eq!(cem(CemSpec { elites: 1001, ..c.clone() }), ["control.cem.elites"]);
        assert_eq!(cem(CemSpec { elites: 1, keep_elites: 0, ..c.clone() }), ["control.cem.elites"]);
        assert_eq!(cem(CemSpec { keep_elites: 101, ..c.clone() }), ["control.cem.keep_elites"]);
        assert_eq!(cem(CemSpec { momentum: 1.0, ..c.clone() }), ["control.cem.momentum"]);
        assert_eq!(cem(CemSpec { noise_exponent: f64::NAN, ..c.clone() }), ["control.cem.noise_exponent"]);
        assert_eq!(cem(CemSpec { iterations: 0, ..c.clone() }), ["control.cem.iterations"]);
        assert_eq!(
            cem(CemSpec { population: 1, elites: 1, keep_elites: 1, ..c }),
            ["control.cem.population", "control.cem.elites"]
        );
    }

    #[test]
    fn controllers_are_named() {
        assert_eq!(ControllerChoice::named("mppi"), Ok(ControllerChoice::Mppi));
        assert_eq!(ControllerChoice::named("cem").unwrap().to_string(), "cem");
        assert_eq!(
            ControllerChoice::named("mpc").unwrap_err(),
            "`mpc` is not a controller (allowed: nempc, mppi, cem)"
        );
        let noise = PlanNoise::Absolute(NoiseValues { values: vec![2.0] });
        assert_eq!((noise.std_for(0, 0.0, 10.0), noise.std_for(1, 0.0, 10.0)), (Some(2.0), None));
        assert_eq!(PlanNoise::Fraction(NoiseValue { value: 0.1 }).std_for(3, -1.0, 1.0), Some(0.2));
    }
}
