//! Control section of the spec: the closed-loop task (rate, reference, noise), the NEMPC settings, the PID baseline
//! and which models are controlled, with the checks that need the plant to judge them.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::planners::{check_planners, CemSpec, ControllerChoice, MppiSpec, NoiseValue, RolloutPrecision};
use super::problems::Problems;
use super::tagged::tagged_enum;
use crate::plant::Robot;

/// The closed-loop control trials: every selected model (and each baseline) tracks the same reference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ControlSpec {
    /// Control rate, Hz (the paper: 100 in simulation, 25 on hardware).
    pub rate: f64,
    /// Length of every trial, s.
    pub duration: f64,
    /// RK4 steps of the ground-truth plant per control period.
    pub substeps: usize,
    /// Names of the states of interest (those the reference gives and the IAE sums). Empty means the plant's angle
    /// states (unit rad): `[u, v]` on the grub, `[theta]` on the pendulum.
    pub states: Vec<String>,
    /// Desired trajectory of the states of interest, rad.
    pub reference: ReferenceSpec,
    /// Standard deviation of the Gaussian noise added to every measured state (the same for all states; 0 = none).
    pub measurement_noise: f64,
    /// Time constant of a first-order filter on the applied command, s (0 = none; the paper's hardware runs use one).
    pub command_filter: f64,
    /// The controller planning on the learned models and, as the analytical baseline, on the true plant: `nempc`,
    /// `mppi` or `cem`, each set in its own section below. A study with `factor: controller` runs each of its
    /// levels instead.
    pub controller: ControllerChoice,
    /// Settings of the NEMPC controller (the same for every model, so that models are compared fairly). Its cost
    /// (`q`, `r`, `terminal_weight`) is every controller's.
    pub nempc: NempcSpec,
    /// Settings of MPPI.
    pub mppi: MppiSpec,
    /// Settings of CEM and iCEM.
    pub cem: CemSpec,
    /// The differential PID baseline.
    pub pid: PidSpec,
    /// Baselines run next to the learned models.
    pub baselines: Vec<Baseline>,
    /// Which trained models are controlled.
    pub models: ModelSelection,
}

impl Default for ControlSpec {
    fn default() -> Self {
        Self {
            rate: 100.0,
            duration: 20.0,
            substeps: 2,
            states: Vec::new(),
            reference: ReferenceSpec::default(),
            measurement_noise: 0.0,
            command_filter: 0.0,
            controller: ControllerChoice::Nempc,
            nempc: NempcSpec::default(),
            mppi: MppiSpec::default(),
            cem: CemSpec::default(),
            pid: PidSpec::default(),
            baselines: vec![Baseline::Pid, Baseline::Analytical],
            models: ModelSelection::default(),
        }
    }
}

impl ControlSpec {
    /// Control period, s.
    pub fn period(&self) -> f64 {
        1.0 / self.rate
    }

    /// The rollout arithmetic of `controller`'s section.
    pub fn precision(&self, controller: ControllerChoice) -> RolloutPrecision {
        match controller {
            ControllerChoice::Nempc => self.nempc.precision,
            ControllerChoice::Mppi => self.mppi.precision,
            ControllerChoice::Cem => self.cem.precision,
        }
    }

    /// Candidates and horizon steps of one rollout of `controller` (what its memory and time scale with).
    pub fn rollout_shape(&self, controller: ControllerChoice) -> (usize, usize) {
        match controller {
            ControllerChoice::Nempc => (self.nempc.population, self.nempc.horizon),
            ControllerChoice::Mppi => (self.mppi.samples, self.mppi.horizon),
            ControllerChoice::Cem => (self.cem.population, self.cem.horizon),
        }
    }

    /// Rollouts of the candidates over the horizon in one control step of `controller`: NEMPC's generations, MPPI's
    /// and CEM's iterations.
    pub fn rollouts_per_step(&self, controller: ControllerChoice) -> usize {
        match controller {
            ControllerChoice::Nempc => self.nempc.generations,
            ControllerChoice::Mppi => self.mppi.iterations,
            ControllerChoice::Cem => self.cem.iterations,
        }
    }

    /// Control steps in one trial.
    pub fn steps(&self) -> usize {
        (self.duration * self.rate).round().max(0.0) as usize
    }

    /// Indices of the states of interest in the robot's state vector (the robot's own choice when the list is empty:
    /// its angles, which is what the paper's IAE measures); `Err` carries a name the robot lacks.
    pub fn state_indices(&self, layout: &Robot) -> Result<Vec<usize>, String> {
        if self.states.is_empty() {
            return Ok(layout.interest.clone());
        }
        self.states.iter().map(|name| layout.state(name).ok_or_else(|| name.clone())).collect()
    }
}

/// A reference trajectory, chosen by `kind`. Every list has one entry per state of interest.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ReferenceSpec {
    /// Set points held in turn, the last one until the end (the paper's step trajectory).
    Steps(StepsReference),
    /// offset + amplitude · sin(2π f t).
    Sine(SineReference),
    /// Linear from `from` to `to` over `duration`, then held at `to`.
    Ramp(RampReference),
    /// +amplitude for the first half of each period, −amplitude for the second.
    Square(SquareReference),
    /// Read from a CSV file, linearly interpolated between its rows and held beyond its ends.
    File(FileReference),
}

tagged_enum!(ReferenceSpec, "kind", {
    "steps" => Steps(StepsReference),
    "sine" => Sine(SineReference),
    "ramp" => Ramp(RampReference),
    "square" => Square(SquareReference),
    "file" => File(FileReference),
});

impl Default for ReferenceSpec {
    fn default() -> Self {
        ReferenceSpec::Steps(StepsReference::default())
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct StepsReference {
    /// Set points in order, each one value per state of interest, rad. Empty (the default): rest, a step of each
    /// state either way, rest — fractions of each state's half-range (on the grub about (0.5, −0.3), (−0.4, 0.6)).
    pub points: Vec<Vec<f64>>,
    /// How long each set point is held, s.
    pub hold: f64,
}

impl Default for StepsReference {
    fn default() -> Self {
        Self { points: Vec::new(), hold: 5.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SineReference {
    /// Amplitude per state of interest, rad.
    pub amplitude: Vec<f64>,
    /// Frequency, Hz (the same for all states).
    pub frequency: f64,
    /// Centre per state of interest, rad; empty means all zero.
    #[serde(default)]
    pub offset: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RampReference {
    /// Value at t = 0 per state of interest, rad.
    pub from: Vec<f64>,
    /// Value reached at `duration` and held afterwards, rad.
    pub to: Vec<f64>,
    /// Length of the ramp, s.
    pub duration: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SquareReference {
    /// Amplitude per state of interest, rad (the wave alternates between + and − this value).
    pub amplitude: Vec<f64>,
    /// Full period of the wave, s.
    pub period: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FileReference {
    /// CSV file relative to the spec file: a header row naming a `time` column (s, increasing) and one column per
    /// state of interest (named as the plant's state); other columns are ignored.
    pub path: String,
}

/// NEMPC settings; the controller itself lives in `control::nempc`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct NempcSpec {
    /// Candidate command trajectories per generation.
    pub population: usize,
    /// Candidates kept as parents of the next generation.
    pub parents: usize,
    /// Fresh random candidates added each generation.
    pub strangers: usize,
    /// Prediction horizon, control steps.
    pub horizon: usize,
    /// Knot points per input over the horizon, linearly interpolated (1 = one constant command).
    pub knots: usize,
    /// Generations evolved per control step.
    pub generations: usize,
    /// How parents are chosen.
    pub selection: Selection,
    /// Probability that a knot of a child is mutated.
    pub mutation_probability: f64,
    /// Standard deviation of a mutation.
    pub mutation_noise: MutationNoise,
    /// Diagonal weights on the state errors, one per state of interest; empty means 1 for each.
    pub q: Vec<f64>,
    /// Diagonal weights on command changes between steps, one per plant input; empty means 0 for each.
    pub r: Vec<f64>,
    /// Multiplies the state cost of the last horizon step.
    pub terminal_weight: f64,
    /// Before each step, move every kept candidate one control step forward along its interpolated trajectory
    /// (our improvement on MoLDy, which reuses the population as it was); no effect with one knot.
    pub shift_warm_start: bool,
    /// Arithmetic of a learned model's network in the rollout: `f32`, or `f16` / `bf16` for speed at a measured
    /// accuracy cost (`moldy bench nempc`). The analytical plant always runs in f64.
    pub precision: RolloutPrecision,
}

impl Default for NempcSpec {
    fn default() -> Self {
        Self {
            population: 1000,
            parents: 500,
            strangers: 200,
            horizon: 50,
            knots: 1,
            generations: 1,
            selection: Selection::default(),
            mutation_probability: 0.1,
            mutation_noise: MutationNoise::default(),
            q: Vec::new(),
            r: Vec::new(),
            terminal_weight: 1.0,
            shift_warm_start: false,
            precision: RolloutPrecision::F32,
        }
    }
}

impl NempcSpec {
    /// The state weights for `states` states of interest, the default filled in.
    pub fn q_weights(&self, states: usize) -> Vec<f64> {
        if self.q.is_empty() {
            vec![1.0; states]
        } else {
            self.q.clone()
        }
    }

    /// The command-change weights for `inputs` plant inputs, the default filled in.
    pub fn r_weights(&self, inputs: usize) -> Vec<f64> {
        if self.r.is_empty() {
            vec![0.0; inputs]
        } else {
            self.r.clone()
        }
    }
}

/// Parent selection, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Selection {
    /// The `parents` lowest-cost candidates.
    Elitism(ElitismSelection),
    /// Each parent is the best of `size` candidates drawn at random.
    Tournament(TournamentSelection),
}

tagged_enum!(Selection, "kind", {
    "elitism" => Elitism(ElitismSelection),
    "tournament" => Tournament(TournamentSelection),
});

impl Default for Selection {
    fn default() -> Self {
        Selection::Tournament(TournamentSelection::default())
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ElitismSelection {}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TournamentSelection {
    /// Candidates per tournament.
    pub size: usize,
}

impl Default for TournamentSelection {
    fn default() -> Self {
        Self { size: 5 }
    }
}

/// Size of a mutation, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum MutationNoise {
    /// A fraction of each input's range (MoLDy's 0.99 kPa on the grub is 0.0036 of 275 kPa).
    Fraction(NoiseValue),
    /// In input units, the same for every input.
    Absolute(NoiseValue),
}

tagged_enum!(MutationNoise, "kind", {
    "fraction" => Fraction(NoiseValue),
    "absolute" => Absolute(NoiseValue),
});

impl Default for MutationNoise {
    fn default() -> Self {
        MutationNoise::Fraction(NoiseValue { value: 0.0036 })
    }
}

impl MutationNoise {
    /// The standard deviation in input units for an input spanning `lo..hi`.
    pub fn std_for(&self, lo: f64, hi: f64) -> f64 {
        match self {
            MutationNoise::Fraction(n) => n.value * (hi - lo),
            MutationNoise::Absolute(n) => n.value,
        }
    }
}

/// The differential PID baseline (paper eq. 6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct PidSpec {
    /// Tune the gains to minimize the IAE on the control trajectory, starting from the gains below.
    pub tune: bool,
    /// Proportional gain, input units per rad (fixed, or the tuner's first guess).
    pub kp: f64,
    /// Integral gain, input units per rad·s.
    pub ki: f64,
    /// Derivative gain (on the measurement), input units per rad/s.
    pub kd: f64,
    /// Time constant of the first-order filter on the measured derivative, s (0 = the raw difference).
    pub derivative_filter: f64,
    /// The joints the PID drives, for a plant without built-in ones (a MuJoCo model): each state of interest with
    /// the input its differential command raises and, for an antagonistic pair, the one it lowers. Empty: the
    /// grub's and the pendulum's own.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub joints: Vec<PidJoint>,
}

/// One joint of the PID: u[plus] = mid + u_diff and, if given, u[minus] = mid − u_diff drive `state`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PidJoint {
    pub state: String,
    pub plus: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minus: Option<String>,
}

impl Default for PidSpec {
    fn default() -> Self {
        Self { tune: true, kp: 100.0, ki: 0.0, kd: 0.0, derivative_filter: 0.05, joints: Vec::new() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// The differential PID on the true plant.
    Pid,
    /// NEMPC on the analytical plant model (the best a model can do).
    Analytical,
}

/// Which trained models go into closed-loop trials, chosen by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, JsonSchema)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ModelSelection {
    /// Every trained model.
    All(AllModels),
    /// The `k` best of each study level by open-loop IAE (as the paper picked models for hardware trials).
    TopK(TopK),
}

tagged_enum!(ModelSelection, "kind", { "all" => All(AllModels), "top_k" => TopK(TopK) });

impl Default for ModelSelection {
    fn default() -> Self {
        ModelSelection::All(AllModels {})
    }
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct AllModels {}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct TopK {
    /// Models kept per study level.
    pub k: usize,
}

impl Default for TopK {
    fn default() -> Self {
        Self { k: 5 }
    }
}

impl Problems {
    fn weights(&mut self, field: &str, values: &[f64], expected: usize, what: &str) {
        if !values.is_empty() && values.len() != expected {
            self.fail(field, format!("needs one weight per {what} ({expected}) or none, got {}", values.len()));
        }
        if let Some(bad) = values.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            self.fail(field, format!("weights must be zero or positive, got {bad}"));
        }
    }
}

/// Bounds of the states of interest, for judging references.
struct Limits {
    names: Vec<String>,
    lo: Vec<f64>,
    hi: Vec<f64>,
    plant: String,
}

impl Problems {
    /// A list with one finite value per state of interest; false (after reporting) when it is not.
    fn per_state(&mut self, field: &str, values: &[f64], limits: &Limits) -> bool {
        if values.len() != limits.names.len() {
            self.fail(
                field,
                format!(
                    "needs one value per state of interest ({}: {}), got {}",
                    limits.names.len(),
                    limits.names.join(", "),
                    values.len()
                ),
            );
            return false;
        }
        if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
            self.fail(field, format!("values must be finite, got {bad}"));
            return false;
        }
        true
    }

    /// Every value of `centre ± spread` inside the plant's bounds of its state.
    fn inside(&mut self, field: &str, centre: &[f64], spread: &[f64], limits: &Limits) {
        for (i, name) in limits.names.iter().enumerate() {
            let (c, s) = (centre.get(i).copied().unwrap_or(0.0), spread.get(i).map_or(0.0, |s| s.abs()));
            let (lo, hi) = (c - s, c + s);
            if lo < limits.lo[i] || hi > limits.hi[i] {
                let span = if s > 0.0 { format!("[{lo}, {hi}]") } else { format!("{c}") };
                self.fail(
                    field,
                    format!(
                        "a reference outside the plant's bounds: `{name}` reaches {span}, the {} plant allows [{}, {}]",
                        limits.plant, limits.lo[i], limits.hi[i]
                    ),
                );
            }
        }
    }
}

/// Every problem of the control section for `plant`, as (field path, message); empty when the trials can run.
pub fn check_control(spec: &ControlSpec, plant: &Robot) -> Vec<(String, String)> {
    let mut p = Problems::default();
    p.positive("control.rate", spec.rate);
    p.positive("control.duration", spec.duration);
    if spec.rate > 0.0 && spec.duration > 0.0 && spec.steps() == 0 {
        p.fail("control.duration", format!("is shorter than one control period ({} s)", spec.period()));
    }
    p.at_least_one("control.substeps", spec.substeps);
    p.non_negative("control.measurement_noise", spec.measurement_noise);
    p.non_negative("control.command_filter", spec.command_filter);

    let signals = &plant.states;
    let states = match spec.state_indices(plant) {
        Ok(s) => Some(s),
        Err(name) => {
            let allowed = plant.state_list();
            p.fail(
                "control.states",
                format!("`{name}` is not a state of the {} plant (states: {allowed})", plant.name),
            );
            None
        }
    };
    if let Some(states) = &states {
        let mut seen = std::collections::HashSet::new();
        if let Some(&dup) = states.iter().find(|&&i| !seen.insert(i)) {
            p.fail("control.states", format!("`{}` is listed twice", signals[dup].name));
        }
        if states.is_empty() {
            p.fail("control.states", format!("the {} plant has no angle states; name the states", plant.name));
        } else {
            let b = &plant.bounds;
            let limits = Limits {
                names: states.iter().map(|&i| signals[i].name.clone()).collect(),
                lo: states.iter().map(|&i| b.x_min[i]).collect(),
                hi: states.iter().map(|&i| b.x_max[i]).collect(),
                plant: plant.name.clone(),
            };
            check_reference(&mut p, spec, &limits);
            p.weights("control.nempc.q", &spec.nempc.q, states.len(), "state of interest");
        }
    }
    check_nempc(&mut p, &spec.nempc, plant.input_dim());
    for (i, j) in spec.pid.joints.iter().enumerate() {
        if plant.state(&j.state).is_none() {
            let at = format!("control.pid.joints.{i}.state");
            p.fail(
                &at,
                format!("`{}` is not a state of the {} plant (states: {})", j.state, plant.name, plant.state_list()),
            );
        }
        for (key, name) in [("plus", Some(&j.plus)), ("minus", j.minus.as_ref())] {
            if let Some(name) = name.filter(|n| !plant.input_names().contains(n)) {
                p.fail(
                    &format!("control.pid.joints.{i}.{key}"),
                    format!(
                        "`{name}` is not an input of the {} plant (inputs: {})",
                        plant.name,
                        plant.input_names().join(", ")
                    ),
                );
            }
        }
    }
    check_planners(&mut p, &spec.mppi, &spec.cem, plant.input_dim());

    p.non_negative("control.pid.kp", spec.pid.kp);
    p.non_negative("control.pid.ki", spec.pid.ki);
    p.non_negative("control.pid.kd", spec.pid.kd);
    p.non_negative("control.pid.derivative_filter", spec.pid.derivative_filter);
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = spec.baselines.iter().find(|b| !seen.insert(**b)) {
        p.fail(
            "control.baselines",
            format!("`{}` is listed twice", serde_yaml::to_string(dup).unwrap_or_default().trim()),
        );
    }
    if let ModelSelection::TopK(t) = &spec.models {
        p.at_least_one("control.models.k", t.k);
    }
    p.0
}

fn check_reference(p: &mut Problems, spec: &ControlSpec, limits: &Limits) {
    match &spec.reference {
        ReferenceSpec::Steps(s) => {
            for (k, point) in s.points.iter().enumerate() {
                let field = format!("control.reference.points.{k}");
                if p.per_state(&field, point, limits) {
                    p.inside(&field, point, &[], limits);
                }
            }
            p.positive("control.reference.hold", s.hold);
        }
        ReferenceSpec::Sine(s) => {
            let amp = p.per_state("control.reference.amplitude", &s.amplitude, limits);
            let offset = if s.offset.is_empty() { vec![0.0; limits.names.len()] } else { s.offset.clone() };
            let off = p.per_state("control.reference.offset", &offset, limits);
            if amp && off {
                p.inside("control.reference.amplitude", &offset, &s.amplitude, limits);
            }
            p.positive("control.reference.frequency", s.frequency);
            if s.frequency > 0.5 * spec.rate {
                p.fail(
                    "control.reference.frequency",
                    format!(
                        "{} Hz is above the Nyquist frequency of the control rate ({} Hz)",
                        s.frequency,
                        0.5 * spec.rate
                    ),
                );
            }
        }
        ReferenceSpec::Ramp(r) => {
            for (field, values) in [("control.reference.from", &r.from), ("control.reference.to", &r.to)] {
                if p.per_state(field, values, limits) {
                    p.inside(field, values, &[], limits);
                }
            }
            p.positive("control.reference.duration", r.duration);
        }
        ReferenceSpec::Square(s) => {
            if p.per_state("control.reference.amplitude", &s.amplitude, limits) {
                p.inside("control.reference.amplitude", &[], &s.amplitude, limits);
            }
            p.positive("control.reference.period", s.period);
        }
        ReferenceSpec::File(f) => {
            // The file's values are checked against the bounds when it is read (they name the row and column).
            if f.path.trim().is_empty() {
                p.fail("control.reference.path", "must name a CSV file".to_string());
            }
        }
    }
}

fn check_nempc(p: &mut Problems, n: &NempcSpec, inputs: usize) {
    if n.population < 2 {
        p.fail("control.nempc.population", format!("must be at least 2, got {}", n.population));
    }
    p.at_least_one("control.nempc.parents", n.parents);
    // Saturating: two huge counts must not wrap around to a small sum that passes.
    if n.parents.saturating_add(n.strangers) >= n.population {
        p.fail(
            "control.nempc.parents",
            format!(
                "parents + strangers must be below the population ({} + {} ≥ {}), or no children are bred",
                n.parents, n.strangers, n.population
            ),
        );
    }
    p.at_least_one("control.nempc.horizon", n.horizon);
    p.at_least_one("control.nempc.knots", n.knots);
    if n.knots > n.horizon {
        p.fail("control.nempc.knots", format!("cannot exceed the horizon ({} > {})", n.knots, n.horizon));
    }
    p.at_least_one("control.nempc.generations", n.generations);
    if let Selection::Tournament(t) = &n.selection {
        p.at_least_one("control.nempc.selection.size", t.size);
        if t.size > n.population {
            p.fail(
                "control.nempc.selection.size",
                format!("cannot exceed the population ({} > {})", t.size, n.population),
            );
        }
    }
    p.probability("control.nempc.mutation_probability", n.mutation_probability);
    let noise = match &n.mutation_noise {
        MutationNoise::Fraction(v) | MutationNoise::Absolute(v) => v.value,
    };
    p.non_negative("control.nempc.mutation_noise.value", noise);
    p.weights("control.nempc.r", &n.r, inputs, "plant input");
    p.non_negative("control.nempc.terminal_weight", n.terminal_weight);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Grub, Pendulum};

    fn parse(yaml: &str) -> Result<ControlSpec, String> {
        // From a `Value`, as the spec loader reads: a str deserializer would prefix its own path to messages.
        let value: serde_yaml::Value = serde_yaml::from_str(yaml).map_err(|e| e.to_string())?;
        serde_path_to_error::deserialize(value).map_err(|e| {
            let outer = crate::spec::tagged::dotted(e.path());
            let (inner, message) = crate::spec::tagged::decode(&e.into_inner().to_string());
            format!("{}: {message}", crate::spec::tagged::join_path(&outer, &inner))
        })
    }

    fn fields(problems: &[(String, String)]) -> Vec<&str> {
        problems.iter().map(|(f, _)| f.as_str()).collect()
    }

    #[test]
    fn the_documented_example_parses_to_the_defaults() {
        let yaml = r#"
rate: 100.0
duration: 20.0
substeps: 2
states: []
reference: {kind: steps, points: [], hold: 5.0}
measurement_noise: 0.0
command_filter: 0.0
nempc:
  population: 1000
  parents: 500
  strangers: 200
  horizon: 50
  knots: 1
  generations: 1
  selection: {kind: tournament, size: 5}
  mutation_probability: 0.1
  mutation_noise: {kind: fraction, value: 0.0036}
  terminal_weight: 1.0
  shift_warm_start: false
  precision: f32
pid: {tune: true, kp: 100.0, ki: 0.0, kd: 0.0, derivative_filter: 0.05}
baselines: [pid, analytical]
models: {kind: all}
"#;
        assert_eq!(parse(yaml).unwrap(), ControlSpec::default());
        assert_eq!(parse("{}").unwrap(), ControlSpec::default());
        // Serializing and reading back is the identity, tags included.
        let spec = ControlSpec {
            reference: ReferenceSpec::Sine(SineReference { amplitude: vec![0.2], frequency: 0.5, offset: vec![] }),
            models: ModelSelection::TopK(TopK { k: 3 }),
            ..Default::default()
        };
        assert_eq!(parse(&serde_yaml::to_string(&spec).unwrap()).unwrap(), spec);
    }

    #[test]
    fn errors_inside_tagged_variants_keep_their_path() {
        let err = parse("reference: {kind: ramp, from: [0.0], to: [1.0], duration: 1.0, speed: 2}").unwrap_err();
        assert!(err.starts_with("reference") && err.contains("speed"), "{err}");
        let err = parse("nempc: {selection: {kind: tournament, size: -1}}").unwrap_err();
        assert!(err.starts_with("nempc.selection.size"), "{err}");
        let err = parse("models: {kind: best}").unwrap_err();
        assert!(err.contains("models.kind") && err.contains("`top_k`"), "{err}");
        assert!(parse("baselines: [pid, nempc]").is_err());
    }

    #[test]
    fn default_states_are_the_angles() {
        let spec = ControlSpec::default();
        assert_eq!(spec.state_indices(&Robot::of(&Grub::default())).unwrap(), vec![6, 7]);
        assert_eq!(spec.state_indices(&Robot::of(&Pendulum::default())).unwrap(), vec![1]);
        let named = ControlSpec { states: vec!["v".into(), "p2".into()], ..Default::default() };
        assert_eq!(named.state_indices(&Robot::of(&Grub::default())).unwrap(), vec![7, 2]);
        assert_eq!(named.state_indices(&Robot::of(&Pendulum::default())).unwrap_err(), "v");
        assert_eq!((spec.period(), spec.steps()), (0.01, 2000));
    }

    #[test]
    fn the_default_spec_is_clean_on_the_grub() {
        assert_eq!(check_control(&ControlSpec::default(), &Robot::of(&Grub::default())), vec![]);
        // The default set points adapt to the plant, so the pendulum is clean too.
        assert_eq!(check_control(&ControlSpec::default(), &Robot::of(&Pendulum::default())), vec![]);
        let pendulum = ControlSpec {
            reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![0.0], vec![0.4]], hold: 2.0 }),
            ..Default::default()
        };
        assert_eq!(check_control(&pendulum, &Robot::of(&Pendulum::default())), vec![]);
    }

    #[test]
    fn each_rule_names_its_field() {
        let grub = Robot::of(&Grub::default());
        let one =
            |spec: ControlSpec| fields(&check_control(&spec, &grub)).into_iter().map(String::from).collect::<Vec<_>>();
        let nempc = |n: NempcSpec| one(ControlSpec { nempc: n, ..Default::default() });
        assert_eq!(one(ControlSpec { rate: 0.0, ..Default::default() }), ["control.rate"]);
        assert_eq!(one(ControlSpec { duration: 0.001, ..Default::default() }), ["control.duration"]);
        assert_eq!(one(ControlSpec { substeps: 0, ..Default::default() }), ["control.substeps"]);
        assert_eq!(one(ControlSpec { measurement_noise: -0.1, ..Default::default() }), ["control.measurement_noise"]);
        let problems = check_control(&ControlSpec { states: vec!["w".into()], ..Default::default() }, &grub);
        assert_eq!(fields(&problems), ["control.states"]);
        assert!(problems[0].1.contains("p0, p1, p2, p3, u_dot, v_dot, u, v"), "{problems:?}");
        assert_eq!(one(ControlSpec { states: vec!["u".into(), "u".into()], ..Default::default() }), ["control.states"]);

        let steps = |points: Vec<Vec<f64>>| ReferenceSpec::Steps(StepsReference { points, hold: 1.0 });
        let problems =
            check_control(&ControlSpec { reference: steps(vec![vec![0.0, 2.0]]), ..Default::default() }, &grub);
        assert_eq!(fields(&problems), ["control.reference.points.0"]);
        assert!(problems[0].1.contains("a reference outside the plant's bounds") && problems[0].1.contains("`v`"));
        let sine = |amplitude: Vec<f64>, offset: Vec<f64>| {
            ReferenceSpec::Sine(SineReference { amplitude, frequency: 0.2, offset })
        };
        assert_eq!(
            one(ControlSpec { reference: sine(vec![0.5, 0.5], vec![]), ..Default::default() }),
            Vec::<String>::new()
        );
        // Offset plus amplitude passes the limit although each alone is inside.
        assert_eq!(
            one(ControlSpec { reference: sine(vec![0.5, 0.5], vec![1.2, 0.0]), ..Default::default() }),
            ["control.reference.amplitude"]
        );
        assert_eq!(
            one(ControlSpec { reference: sine(vec![0.5], vec![]), ..Default::default() }),
            ["control.reference.amplitude"]
        );
        let square = ReferenceSpec::Square(SquareReference { amplitude: vec![-1.6, 0.1], period: 0.0 });
        assert_eq!(
            one(ControlSpec { reference: square, ..Default::default() }),
            ["control.reference.amplitude", "control.reference.period"]
        );
        let ramp = ReferenceSpec::Ramp(RampReference { from: vec![0.0, 0.0], to: vec![0.3, -1.6], duration: 2.0 });
        assert_eq!(one(ControlSpec { reference: ramp, ..Default::default() }), ["control.reference.to"]);

        assert_eq!(
            nempc(NempcSpec {
                population: 1,
                parents: 0,
                strangers: 1,
                selection: Selection::Elitism(ElitismSelection {}),
                ..Default::default()
            }),
            ["control.nempc.population", "control.nempc.parents", "control.nempc.parents"]
        );
        assert_eq!(nempc(NempcSpec { parents: 800, ..Default::default() }), ["control.nempc.parents"]);
        let tournament = |size| Selection::Tournament(TournamentSelection { size });
        assert_eq!(
            nempc(NempcSpec { selection: tournament(0), ..Default::default() }),
            ["control.nempc.selection.size"]
        );
        assert_eq!(
            nempc(NempcSpec { selection: tournament(1001), ..Default::default() }),
            ["control.nempc.selection.size"]
        );
        assert_eq!(
            nempc(NempcSpec { selection: Selection::Elitism(ElitismSelection {}), ..Default::default() }),
            Vec::<String>::new()
        );
        assert_eq!(nempc(NempcSpec { knots: 51, ..Default::default() }), ["control.nempc.knots"]);
        assert_eq!(
            nempc(NempcSpec { horizon: 0, knots: 0, ..Default::default() }),
            ["control.nempc.horizon", "control.nempc.knots"]
        );
        assert_eq!(nempc(NempcSpec { generations: 0, ..Default::default() }), ["control.nempc.generations"]);
        assert_eq!(
            nempc(NempcSpec { mutation_probability: 1.5, ..Default::default() }),
            ["control.nempc.mutation_probability"]
        );
        let absolute = MutationNoise::Absolute(NoiseValue { value: -1.0 });
        assert_eq!(
            nempc(NempcSpec { mutation_noise: absolute, ..Default::default() }),
            ["control.nempc.mutation_noise.value"]
        );
        assert_eq!(nempc(NempcSpec { q: vec![1.0], ..Default::default() }), ["control.nempc.q"]);
        assert_eq!(nempc(NempcSpec { q: vec![1.0, -1.0], ..Default::default() }), ["control.nempc.q"]);
        assert_eq!(nempc(NempcSpec { r: vec![0.0; 3], ..Default::default() }), ["control.nempc.r"]);
        assert_eq!(nempc(NempcSpec { q: vec![2.0, 0.5], r: vec![0.1; 4], ..Default::default() }), Vec::<String>::new());

        let pid = PidSpec { derivative_filter: -0.01, ..Default::default() };
        assert_eq!(one(ControlSpec { pid, ..Default::default() }), ["control.pid.derivative_filter"]);
        assert_eq!(
            one(ControlSpec { models: ModelSelection::TopK(TopK { k: 0 }), ..Default::default() }),
            ["control.models.k"]
        );
        assert_eq!(
            one(ControlSpec { baselines: vec![Baseline::Pid, Baseline::Pid], ..Default::default() }),
            ["control.baselines"]
        );
    }

    #[test]
    fn weights_and_mutation_noise_resolve() {
        let n = NempcSpec::default();
        assert_eq!((n.q_weights(2), n.r_weights(4)), (vec![1.0, 1.0], vec![0.0; 4]));
        let n = NempcSpec { q: vec![3.0], r: vec![0.5], ..Default::default() };
        assert_eq!((n.q_weights(1), n.r_weights(1)), (vec![3.0], vec![0.5]));
        assert!((MutationNoise::default().std_for(0.0, 275.0) - 0.99).abs() < 1e-12);
        assert_eq!(MutationNoise::Absolute(NoiseValue { value: 2.0 }).std_for(-1.0, 1.0), 2.0);
    }
}
