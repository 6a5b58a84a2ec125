//! What every sampling planner shares (NEMPC, MPPI, CEM): command trajectories as knots over a horizon, linearly
//! interpolated; their cost (paper eq. 3–4: Q on the states of interest against the moving reference, a terminal
//! weight, R on command changes) from one batched rollout of every trial's candidates on the model's device; the
//! model's one-step prediction; and the checks of the cost and bounds, so that all planners are judged and scored
//! alike.

use tch::{Device, Kind, Tensor};

use crate::control::error::ControlError;
use crate::control::learned_rollout::with_libtorch_on_one_thread;
use crate::control::reference::Reference;
use crate::control::rollout::RolloutModel;
use crate::plant::Bounds;
use crate::spec::{ControlSpec, PlanNoise, WarmStart};
use crate::util::rng::Rng;

/// A planner's horizon in control steps and the knots its commands are planned at.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PlanShape {
    pub horizon: usize,
    pub knots: usize,
}

/// What `Planning::evaluate` scores candidates from.
pub(crate) struct StepInputs {
    x0: Tensor,
    last_u: Tensor,
    reference: Tensor,
}

/// The model, the cost and the bounds of a planner for `trials` trials (the model's members).
pub(crate) struct Planning {
    model: Box<dyn RolloutModel>,
    pub trials: usize,
    pub horizon: usize,
    pub knots: usize,
    pub nx: usize,
    pub nu: usize,
    /// States of interest.
    pub n: usize,
    pub period: f64,
    pub u_min: Vec<f64>,
    pub u_max: Vec<f64>,
    pub device: Device,
    pub kind: Kind,
    /// `[H, K]`: row i holds the knot weights of horizon step i.
    pub interpolation: Tensor,
    interpolation_host: Vec<f64>,
    /// `[K, K]` row-major: knot values one control step later along the interpolated trajectory.
    shift_host: Vec<f64>,
    /// `[H, n]`: Q's diagonal per horizon step, the last step multiplied by the terminal weight.
    q: Tensor,
    /// `[nu]`: R's diagonal, `None` when all zero (the command-change cost is then skipped).
    r: Option<Tensor>,
    interest: Tensor,
    pub lo: Tensor,
    pub hi: Tensor,
}

fn invalid(field: &str, reason: String) -> ControlError {
    ControlError::Nempc { field: field.to_string(), reason }
}

impl Planning {
    /// The planning of `model` with the cost of `control.nempc` (every planner's), the plant's `bounds`, the
    /// states of interest `states` and `seeds.len()` trials; `shape` is checked by the planner itself.
    pub fn new(
        model: Box<dyn RolloutModel>,
        control: &ControlSpec,
        bounds: &Bounds,
        states: &[usize],
        seeds: &[u64],
        shape: PlanShape,
    ) -> Result<Self, ControlError> {
        let cost = &control.nempc;
        let (nx, nu, trials) = (model.state_dim(), model.input_dim(), model.members());
        let n = states.len();
        if !(cost.terminal_weight.is_finite() && cost.terminal_weight >= 0.0) {
            return Err(invalid(
                "control.nempc.terminal_weight",
                format!("must be zero or positive, got {}", cost.terminal_weight),
            ));
        }
        let period = control.period();
        if !(period.is_finite() && period > 0.0) {
            return Err(invalid("control.rate", format!("must be a positive number, got {}", control.rate)));
        }
        if n == 0 || states.iter().any(|&i| i >= nx) {
            return Err(ControlError::Setup(format!(
                "states of interest {states:?} do not index the model's {nx} states"
            )));
        }
        let q = cost.q_weights(n);
        let r = cost.r_weights(nu);
        for (field, w, len) in [("control.nempc.q", &q, n), ("control.nempc.r", &r, nu)] {
            if w.len() != len {
                return Err(invalid(field, format!("needs {len} weights, got {}", w.len())));
            }
            if let Some(bad) = w.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
                return Err(invalid(field, format!("weights must be zero or positive, got {bad}")));
            }
        }
        if bounds.u_min.len() != nu || bounds.u_max.len() != nu || bounds.x_min.len() != nx {
            return Err(ControlError::Setup(format!(
                "the plant has {} states and {} inputs, the {} model {nx} and {nu}",
                bounds.x_min.len(),
                bounds.u_min.len(),
                model.name()
            )));
        }
        for (j, (lo, hi)) in bounds.u_min.iter().zip(&bounds.u_max).enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return Err(invalid(
                    "plant input bounds",
                    format!("input {j} needs finite bounds with min < max, got [{lo}, {hi}]"),
                ));
            }
        }
        if seeds.len() != trials {
            return Err(ControlError::Setup(format!(
                "{} planner seeds for the {trials} members of the {} model (one per trial)",
                seeds.len(),
                model.name()
            )));
        }
        let PlanShape { horizon: h, knots: k } = shape;
        let (device, kind) = (model.device(), model.kind());
        let tensor = |v: &[f64], shape: &[i64]| Tensor::from_slice(v).view(shape).to_kind(kind).to_device(device);
        let interpolation_host = interpolation(h, k);
        let mut qh = q.repeat(h);
        for w in &mut qh[(h - 1) * n..] {
            *w *= cost.terminal_weight;
        }
        let r = r.iter().any(|&w| w > 0.0).then(|| tensor(&r, &[nu as i64]));
        let index: Vec<i64> = states.iter().map(|&i| i as i64).collect();
        Ok(Self {
            trials,
            horizon: h,
            knots: k,
            nx,
            nu,
            n,
            period,
            u_min: bounds.u_min.clone(),
            u_max: bounds.u_max.clone(),
            device,
            kind,
            interpolation: tensor(&interpolation_host, &[h as i64, k as i64]),
            interpolation_host,
            shift_host: shift(h, k),
            q: tensor(&qh, &[h as i64, n as i64]),
            r,
            interest: Tensor::from_slice(&index).to_device(device),
            lo: tensor(&bounds.u_min, &[nu as i64]),
            hi: tensor(&bounds.u_max, &[nu as i64]),
            model,
        })
    }

    pub fn model(&self) -> &dyn RolloutModel {
        self.model.as_ref()
    }

    /// Host values → a tensor of the model's kind on its device, in one copy.
    pub fn upload(&self, values: &[f64], shape: &[i64]) -> Tensor {
        let t = if self.kind == Kind::Double {
            Tensor::from_slice(values)
        } else {
            Tensor::from_slice(&values.iter().map(|&v| v as f32).collect::<Vec<f32>>()).to_kind(self.kind)
        };
        t.view(shape).to_device(self.device)
    }

    /// A tensor's values on the host in f64.
    pub fn download(t: &Tensor) -> Result<Vec<f64>, String> {
        Vec::<f64>::try_from(&t.to_kind(Kind::Double).to_device(Device::Cpu).contiguous().view([-1]))
            .map_err(|e| e.to_string())
    }

    /// Costs `[E, P]` of the knot trajectories `knots [E, P, K, nu]` from the measured states `x0 [E, nx]`, the
    /// last commands `last_u [E, nu]` and the reference over the horizon `[H, n]` (paper eq. 3–4).
    pub fn costs(&self, knots: &Tensor, x0: &Tensor, last_u: &Tensor, reference: &Tensor) -> Tensor {
        let (e, p, h, nu) = (self.trials as i64, knots.size()[1], self.horizon as i64, self.nu as i64);
        // One knot is a constant command, a knot per step the commands themselves.
        let u = match self.knots {
            1 => knots.expand([e, p, h, nu], false),
            k if k == self.horizon => knots.shallow_clone(),
            _ => self.interpolation.matmul(knots),
        };
        let x0 = x0.unsqueeze(1).expand([e, p, self.nx as i64], false);
        let states = self.model.rollout(&x0, &u).to_kind(self.kind);
        let err = states.index_select(3, &self.interest) - reference.view([1, 1, h, self.n as i64]);
        let mut cost = (err.square() * &self.q).sum_dim_intlist([2i64, 3].as_slice(), false, self.kind);
        if let Some(r) = &self.r {
            let first = last_u.unsqueeze(1).unsqueeze(1).expand([e, p, 1, nu], false);
            let previous = Tensor::cat(&[first, u.narrow(2, 0, h - 1)], 2);
            cost += ((&u - previous).square() * r).sum_dim_intlist([2i64, 3].as_slice(), false, self.kind);
        }
        cost
    }

    /// One step's measured states, last commands and reference ahead from `t`, on the model's device, for
    /// `evaluate`.
    pub fn step_inputs(&self, measured: &[f64], last_u: &[f64], reference: &Reference, t: f64) -> StepInputs {
        let (e, nx, nu) = (self.trials as i64, self.nx as i64, self.nu as i64);
        StepInputs {
            x0: self.upload(measured, &[e, nx]),
            last_u: self.upload(last_u, &[e, nu]),
            reference: self.upload(&self.reference_ahead(reference, t), &[self.horizon as i64, self.n as i64]),
        }
    }

    /// The costs (trials × `per_trial`, row-major, f64) of host candidates `knots` (trials × `per_trial` × K × nu).
    pub fn evaluate(&self, inputs: &StepInputs, knots: &[f64], per_trial: usize) -> Result<Vec<f64>, String> {
        let shape = [self.trials as i64, per_trial as i64, self.knots as i64, self.nu as i64];
        let candidates = self.upload(knots, &shape);
        Self::download(&self.costs(&candidates, &inputs.x0, &inputs.last_u, &inputs.reference))
    }

    /// The reference over the horizon from `t`, row-major `[H, n]`: the states a horizon predicts follow the
    /// commands from t, t + dt, …, so they are compared from t + dt.
    pub fn reference_ahead(&self, reference: &Reference, t: f64) -> Vec<f64> {
        reference.horizon(t + self.period, self.period, self.horizon)
    }

    /// The input sizes of a step: `measured` (trials × nx), `last_u` (trials × nu) and the reference's states.
    pub fn check_step(&self, measured: &[f64], last_u: &[f64], reference: &Reference) -> Result<(), String> {
        if measured.len() != self.trials * self.nx || last_u.len() != self.trials * self.nu {
            return Err(format!(
                "got {} state and {} command values, expected {} and {} (trials × states, trials × inputs)",
                measured.len(),
                last_u.len(),
                self.trials * self.nx,
                self.trials * self.nu
            ));
        }
        if reference.states() != self.n {
            return Err(format!(
                "the reference gives {} values, the cost weighs {} states",
                reference.states(),
                self.n
            ));
        }
        Ok(())
    }

    /// Whether a step over `candidates` candidates per trial should hold libtorch's small ops to one thread: when
    /// the rollout runs its own threads and the step is small (see `with_libtorch_on_one_thread`).
    pub fn ops_on_one_thread(&self, candidates: usize) -> bool {
        // Below this many predicted values per step, the planner's libtorch ops gain less from a second thread
        // than OpenMP's spinning workers take from a fused rollout's threads.
        const PARALLEL_OPS_VALUES: usize = 1 << 21;
        self.model.runs_own_threads() && self.trials * candidates * self.horizon * self.nx < PARALLEL_OPS_VALUES
    }

    /// The model's state one control period after `measured` (trials × nx) under `u` (trials × nu): where the
    /// state will be when a command solved now lands (live control plans from it).
    pub fn predict(&self, measured: &[f64], u: &[f64]) -> Result<Vec<f64>, ControlError> {
        if measured.len() != self.trials * self.nx || u.len() != self.trials * self.nu {
            return Err(ControlError::Setup(format!(
                "predict from {} state and {} command values, expected {} and {}",
                measured.len(),
                u.len(),
                self.trials * self.nx,
                self.trials * self.nu
            )));
        }
        let (e, nx, nu) = (self.trials as i64, self.nx as i64, self.nu as i64);
        let next = tch::no_grad(|| {
            let x = self.upload(measured, &[e, 1, nx]);
            let u = self.upload(u, &[e, 1, nu]);
            self.model.step(&x, &u)
        });
        Self::download(&next).map_err(|e| ControlError::Setup(format!("read the predicted state: {e}")))
    }

    /// One trial's knots `[K, nu]` interpolated over the horizon `[H, nu]`.
    pub fn interpolate(&self, knots: &[f64]) -> Vec<f64> {
        mix(&self.interpolation_host, knots, self.horizon, self.knots, self.nu)
    }

    /// One trial's plan after its first command, a command per horizon step (what live control falls back on).
    pub fn after_first(&self, knots: &[f64]) -> Vec<Vec<f64>> {
        self.interpolate(knots).chunks_exact(self.nu).skip(1).map(<[f64]>::to_vec).collect()
    }

    /// One trial's knots `[K, nu]` one control step later along their trajectory (the last command held).
    pub fn shifted(&self, knots: &[f64]) -> Vec<f64> {
        mix(&self.shift_host, knots, self.knots, self.knots, self.nu)
    }

    /// The middle of the input bounds at every knot `[K, nu]`.
    pub fn middle(&self) -> Vec<f64> {
        let mid: Vec<f64> = self.u_min.iter().zip(&self.u_max).map(|(lo, hi)| 0.5 * (lo + hi)).collect();
        mid.repeat(self.knots)
    }

    /// The standard deviation of `noise` for each input's bounds (the spec's check has made one for each, positive).
    pub fn noise_std(&self, noise: &PlanNoise) -> Vec<f64> {
        (0..self.nu).filter_map(|j| noise.std_for(j, self.u_min[j], self.u_max[j])).collect()
    }

    /// `values [K, nu]` clamped into the input bounds.
    pub fn clamp(&self, values: &mut [f64]) {
        for row in values.chunks_exact_mut(self.nu) {
            for (v, (lo, hi)) in row.iter_mut().zip(self.u_min.iter().zip(&self.u_max)) {
                *v = v.clamp(*lo, *hi);
            }
        }
    }
}

/// What a sampling planner (MPPI, CEM) carries per trial from step to step: its random stream, seeded once per
/// run, and its plan's knots `[K, nu]`.
pub(crate) struct TrialPlans {
    seeds: Vec<u64>,
    pub rngs: Vec<Rng>,
    /// The distribution's centre per trial (MPPI's plan, CEM's mean); empty before the first step.
    pub means: Vec<Vec<f64>>,
}

impl TrialPlans {
    pub fn new(seeds: &[u64]) -> Self {
        Self { seeds: seeds.to_vec(), rngs: seeds.iter().map(|&s| Rng::new(s)).collect(), means: Vec::new() }
    }

    /// Before step `step`: a new run (step 0) reseeds every stream and starts from the middle of the bounds; a
    /// later step shifts each mean one step forward, or starts it from the middle again.
    pub fn start(&mut self, step: usize, warm: WarmStart, planning: &Planning) {
        if step == 0 || self.means.is_empty() {
            self.rngs = self.seeds.iter().map(|&s| Rng::new(s)).collect();
            self.means = vec![planning.middle(); self.seeds.len()];
        } else {
            for mean in &mut self.means {
                *mean = match warm {
                    WarmStart::Shift => planning.shifted(mean),
                    WarmStart::None => planning.middle(),
                };
            }
        }
    }
}

/// One control step of the planner `name`: the inputs `checked`, then `solve` under `solving`; a failure
/// names the planner and the step.
pub(crate) fn planner_step(
    name: String,
    step: usize,
    checked: Result<(), String>,
    one_thread: bool,
    solve: impl FnOnce() -> Result<Vec<f64>, String>,
) -> Result<Vec<f64>, ControlError> {
    let fail = |reason| ControlError::Controller { controller: name.clone(), step, reason };
    checked.map_err(fail)?;
    solving(one_thread, solve).map_err(fail)
}

/// Runs one control step's solve `f` without autograd, with libtorch's ops on one thread when `one_thread`
/// (`Planning::ops_on_one_thread`).
fn solving<R>(one_thread: bool, f: impl FnOnce() -> R) -> R {
    if one_thread {
        with_libtorch_on_one_thread(|| tch::no_grad(f))
    } else {
        tch::no_grad(f)
    }
}

/// `weights [rows, K]` × `knots [K, nu]`, row-major.
fn mix(weights: &[f64], knots: &[f64], rows: usize, k: usize, nu: usize) -> Vec<f64> {
    let mut out = vec![0.0; rows * nu];
    for (i, row) in out.chunks_exact_mut(nu).enumerate() {
        for (j, w) in weights[i * k..(i + 1) * k].iter().enumerate() {
            if *w != 0.0 {
                for (o, v) in row.iter_mut().zip(&knots[j * nu..(j + 1) * nu]) {
                    *o += w * v;
                }
            }
        }
    }
    out
}

/// Weights of the K knots at horizon position `i` (in steps, fractional allowed): knot k sits at step
/// k (H − 1)/(K − 1), and between two knots the command is (1 − r) U[k] + r U[k + 1].
fn knot_weights(i: f64, horizon: usize, knots: usize) -> Vec<f64> {
    let mut w = vec![0.0; knots];
    if knots == 1 {
        w[0] = 1.0;
        return w;
    }
    let position = (i * (knots - 1) as f64 / (horizon - 1) as f64).clamp(0.0, (knots - 1) as f64);
    let k = (position.floor() as usize).min(knots - 2);
    let r = position - k as f64;
    w[k] = 1.0 - r;
    w[k + 1] = r;
    w
}

/// `[H, K]` row-major: the knot weights of every horizon step.
pub(crate) fn interpolation(horizon: usize, knots: usize) -> Vec<f64> {
    (0..horizon).flat_map(|i| knot_weights(i as f64, horizon, knots)).collect()
}

/// `[K, K]` row-major: knot k of the shifted trajectory is the old trajectory one step after knot k (held at the
/// horizon's end).
pub(crate) fn shift(horizon: usize, knots: usize) -> Vec<f64> {
    if knots == 1 {
        return vec![1.0];
    }
    let spacing = (horizon - 1) as f64 / (knots - 1) as f64;
    (0..knots)
        .flat_map(|k| knot_weights((k as f64 * spacing + 1.0).min((horizon - 1) as f64), horizon, knots))
        .collect()
}

/// What the planners' tests share: a linear double integrator as the model, its finite-horizon optimum by the
/// backward Riccati recursion, and the cost's Hessian in the commands (from the lifted system, computed apart from
/// the planners' own cost).
#[cfg(test)]
pub(crate) mod testkit {
    use tch::{Device, Kind, Tensor};

    use crate::control::reference::Reference;
    use crate::control::rollout::RolloutModel;
    use crate::plant::Bounds;
    use crate::spec::{ControlSpec, NempcSpec, ReferenceSpec, StepsReference};

    /// Position and velocity under a commanded acceleration, exact at period `dt`: x⁺ = A x + B u.
    pub struct DoubleIntegrator {
        pub dt: f64,
        pub members: usize,
    }

    impl DoubleIntegrator {
        pub fn a(&self) -> [[f64; 2]; 2] {
            [[1.0, self.dt], [0.0, 1.0]]
        }
        pub fn b(&self) -> [f64; 2] {
            [0.5 * self.dt * self.dt, self.dt]
        }
    }

    impl RolloutModel for DoubleIntegrator {
        fn name(&self) -> String {
            "double-integrator".into()
        }
        fn members(&self) -> usize {
            self.members
        }
        fn state_dim(&self) -> usize {
            2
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
            let (p, v) = (x.narrow(2, 0, 1), x.narrow(2, 1, 1));
            let [b0, b1] = self.b();
            Tensor::cat(&[&p + &v * self.dt + u * b0, &v + u * b1], 2)
        }
    }

    /// The regulation problem of the tests: Q = diag(q) on both states, R = r on command changes, at rate 1/dt.
    pub struct Regulation {
        pub dt: f64,
        pub horizon: usize,
        pub q: [f64; 2],
        pub r: f64,
        pub x0: [f64; 2],
        pub u_prev: f64,
    }

    impl Regulation {
        pub fn standard() -> Self {
            Self { dt: 0.2, horizon: 4, q: [10.0, 1.0], r: 0.1, x0: [1.0, 0.0], u_prev: 0.0 }
        }

        pub fn model(&self, members: usize) -> Box<dyn RolloutModel> {
            Box::new(DoubleIntegrator { dt: self.dt, members })
        }

        pub fn control(&self) -> ControlSpec {
            ControlSpec {
                rate: 1.0 / self.dt,
                reference: ReferenceSpec::Steps(StepsReference { points: vec![vec![0.0, 0.0]], hold: 100.0 }),
                nempc: NempcSpec { q: self.q.to_vec(), r: vec![self.r], terminal_weight: 1.0, ..Default::default() },
                ..Default::default()
            }
        }

        pub fn bounds(&self) -> Bounds {
            Bounds { x_min: vec![-100.0; 2], x_max: vec![100.0; 2], u_min: vec![-20.0], u_max: vec![20.0] }
        }

        /// A zero reference for both states (the pendulum only lends its two state names).
        pub fn reference(&self, control: &ControlSpec) -> Reference {
            let robot = crate::plant::Robot::of(&crate::plant::Pendulum::default());
            Reference::new(&control.reference, &robot, &[0, 1], std::path::Path::new(".")).unwrap()
        }

        /// The optimal first command by the backward Riccati recursion on the state z = (x, u_prev) with input
        /// Δu: the cost Σ z_{i+1}ᵀ Q̃ z_{i+1} + r Δu_i² over the horizon.
        pub fn riccati_first_command(&self) -> f64 {
            let m = DoubleIntegrator { dt: self.dt, members: 1 };
            let (a, b) = (m.a(), m.b());
            let az = [[a[0][0], a[0][1], b[0]], [a[1][0], a[1][1], b[1]], [0.0, 0.0, 1.0]];
            let bz = [b[0], b[1], 1.0];
            let qz = [self.q[0], self.q[1], 0.0];
            let mut p = [[0.0; 3]; 3];
            let mut gain = [0.0; 3];
            for _ in 0..self.horizon {
                let mut s = p;
                for (i, w) in qz.iter().enumerate() {
                    s[i][i] += w;
                }
                let sb: Vec<f64> = (0..3).map(|i| (0..3).map(|j| s[i][j] * bz[j]).sum()).collect();
                let bsb: f64 = (0..3).map(|i| bz[i] * sb[i]).sum();
                // K = (r + BᵀSB)⁻¹ BᵀSA; P = AᵀSA − AᵀSB K.
                let bsa: Vec<f64> = (0..3).map(|j| (0..3).map(|i| sb[i] * az[i][j]).sum()).collect();
                gain = [0, 1, 2].map(|j| bsa[j] / (self.r + bsb));
                let mut next = [[0.0; 3]; 3];
                for (i, row) in next.iter_mut().enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        let asa: f64 = (0..3).map(|k| (0..3).map(|l| az[k][i] * s[k][l] * az[l][j]).sum::<f64>()).sum();
                        *v = asa - bsa[i] * gain[j];
                    }
                }
                p = next;
            }
            let z0 = [self.x0[0], self.x0[1], self.u_prev];
            self.u_prev - (0..3).map(|i| gain[i] * z0[i]).sum::<f64>()
        }

        /// The cost of per-step commands `u`, simulated on the host.
        pub fn cost(&self, u: &[f64]) -> f64 {
            let m = DoubleIntegrator { dt: self.dt, members: 1 };
            let (a, b) = (m.a(), m.b());
            let (mut x, mut prev, mut j) = (self.x0, self.u_prev, 0.0);
            for &ui in u {
                x = [a[0][0] * x[0] + a[0][1] * x[1] + b[0] * ui, a[1][1] * x[1] + b[1] * ui];
                j += self.q[0] * x[0] * x[0] + self.q[1] * x[1] * x[1] + self.r * (ui - prev).powi(2);
                prev = ui;
            }
            j
        }

        /// The Hessian's half H (J(U) = J* + (U − U*)ᵀ H (U − U*)) by central differences of `cost`, exact for a
        /// quadratic up to rounding.
        pub fn half_hessian(&self) -> Vec<Vec<f64>> {
            let n = self.horizon;
            let h = 1e-3;
            let mut out = vec![vec![0.0; n]; n];
            for i in 0..n {
                for j in 0..n {
                    let at = |di: f64, dj: f64| {
                        let mut u = vec![0.0; n];
                        u[i] += di;
                        u[j] += dj;
                        self.cost(&u)
                    };
                    out[i][j] = (at(h, h) - at(h, -h) - at(-h, h) + at(-h, -h)) / (8.0 * h * h);
                }
            }
            out
        }
    }

    /// The determinant and inverse of a small dense matrix by Gauss–Jordan elimination with partial pivoting.
    pub fn det_and_inverse(m: &[Vec<f64>]) -> (f64, Vec<Vec<f64>>) {
        let n = m.len();
        let mut a: Vec<Vec<f64>> = m.to_vec();
        let mut inv: Vec<Vec<f64>> = (0..n).map(|i| (0..n).map(|j| f64::from(u8::from(i == j))).collect()).collect();
        let mut det = 1.0;
        for c in 0..n {
            let pivot = (c..n).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs())).unwrap();
            if pivot != c {
                a.swap(pivot, c);
                inv.swap(pivot, c);
                det = -det;
            }
            let d = a[c][c];
            det *= d;
            for j in 0..n {
                a[c][j] /= d;
                inv[c][j] /= d;
            }
            for r in 0..n {
                if r != c {
                    let f = a[r][c];
                    for j in 0..n {
                        a[r][j] -= f * a[c][j];
                        inv[r][j] -= f * inv[c][j];
                    }
                }
            }
        }
        (det, inv)
    }

    /// The smallest eigenvalue of a symmetric positive-definite matrix: the largest of its inverse, by power
    /// iteration.
    pub fn smallest_eigenvalue(m: &[Vec<f64>]) -> f64 {
        let (_, inv) = det_and_inverse(m);
        let n = m.len();
        let mut v = vec![1.0; n];
        let mut lambda = 0.0;
        for _ in 0..500 {
            let w: Vec<f64> = (0..n).map(|i| (0..n).map(|j| inv[i][j] * v[j]).sum()).collect();
            lambda = w.iter().map(|x| x * x).sum::<f64>().sqrt();
            v = w.iter().map(|x| x / lambda).collect();
        }
        1.0 / lambda
    }
}

#[cfg(test)]
mod tests {
    use super::testkit::*;
    use super::*;

    #[test]
    fn the_riccati_optimum_is_the_costs_minimum() {
        // The test kit's two independent routes agree: no perturbation of the Riccati command lowers the cost of
        // the least-squares optimum, whose first command it is.
        let p = Regulation::standard();
        let h = p.half_hessian();
        // Gradient of the cost at U = 0 by central differences, then U* = −H⁻¹ g / 2.
        let n = p.horizon;
        let g: Vec<f64> = (0..n)
            .map(|i| {
                let mut up = vec![0.0; n];
                let mut down = vec![0.0; n];
                up[i] = 1e-4;
                down[i] = -1e-4;
                (p.cost(&up) - p.cost(&down)) / 2e-4
            })
            .collect();
        let (_, inv) = det_and_inverse(&h);
        let u0: f64 = -0.5 * (0..n).map(|j| inv[0][j] * g[j]).sum::<f64>();
        let riccati = p.riccati_first_command();
        assert!((u0 - riccati).abs() < 1e-6, "least squares {u0} vs Riccati {riccati}");
        assert!(riccati < -1.0, "the test needs a real command: {riccati}");
    }

    #[test]
    fn host_interpolation_and_shift_match_the_weight_matrices() {
        // Two inputs over three knots and seven steps: knots at steps 0, 3 and 6.
        let knots = [0.5, 1.0, -1.0, 0.0, 2.0, -2.0];
        let w = interpolation(7, 3);
        let u = mix(&w, &knots, 7, 3, 2);
        let expect0 = [0.5, 0.0, -0.5, -1.0, 0.0, 1.0, 2.0];
        let expect1 = [1.0, 2.0 / 3.0, 1.0 / 3.0, 0.0, -2.0 / 3.0, -4.0 / 3.0, -2.0];
        for i in 0..7 {
            assert!((u[2 * i] - expect0[i]).abs() < 1e-12 && (u[2 * i + 1] - expect1[i]).abs() < 1e-12, "{u:?}");
        }
        // With a knot per step, the shift moves every command one step earlier and holds the last.
        let per_step = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(mix(&shift(4, 4), &per_step, 4, 4, 1), [2.0, 3.0, 4.0, 4.0]);
    }
}
