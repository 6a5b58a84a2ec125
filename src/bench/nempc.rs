//! The `nempc` rows: NEMPC at the paper's settings (P = 1000, 500 parents, 200 strangers, H = 50, K = 1,
//! tournament 5) on the grub with a 12 → 1024 → 8 ReLU model: ms per control step for the libtorch path (fp32 and
//! bf16) and the fused CPU kernel, trials in lock-step against as many lone trials, and what reduced precision costs
//! in accuracy; MPPI and CEM at the same candidates and horizon against NEMPC's step. Every row is measured in this
//! run; MoLDy's own Python NEMPC is not measured here.

use crate::control::{Controller, LearnedRollout, Nempc, Reference, RolloutKernel, RolloutModel};
use crate::model::LearnedModel;
use crate::plant::{Bounds, Grub, Plant, Rk4};
use crate::spec::{ControlSpec, ControllerChoice, RolloutPrecision};
use crate::util::rng::Rng;

use super::fixtures::bench_grub_model;
use super::table::Measurement;
use super::timing::{of_peak, time_groups};

/// Per-step median and min seconds.
type Times = (f64, f64);

/// The rows of `moldy bench nempc`.
pub(super) fn nempc(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
    let setup = Setup::new(quick);
    let times = setup.time_paths();
    let errors = setup.precision_errors();
    rows(&setup, &times, &errors, peak)
}

/// What every timed group shares: the plant, the controller's settings, the trained model and the arithmetic of a
/// control step.
struct Setup {
    plant: Grub,
    control: ControlSpec,
    states: Vec<usize>,
    reference: Reference,
    x: Vec<f64>,
    mid: Vec<f64>,
    steps: usize,
    trials: usize,
    base: LearnedModel,
    /// Floating-point operations of one control step of one trial.
    flop: f64,
    /// The share of that arithmetic the fused kernel does: with one knot a candidate's command is constant over the
    /// horizon, so its part of the first layer is computed once per step rather than once per horizon step.
    done: f64,
}

impl Setup {
    fn new(quick: bool) -> Self {
        let plant = Grub::default();
        let control = ControlSpec::default();
        let layout = crate::plant::Robot::of(&plant);
        let states = control.state_indices(&layout).expect("grub angles");
        let reference =
            Reference::new(&control.reference, &layout, &states, std::path::Path::new(".")).expect("default reference");
        let nx = plant.state_dim();
        let x = plant.default_state();
        let mid = plant.bounds().u_mid();
        let steps = if quick { 5 } else { 15 };
        let trials = if quick { 4 } else { 20 };
        let base = bench_grub_model(if quick { 1 } else { 3 });
        let n = &control.nempc;
        let macs = base.network.macs_per_sample() as f64;
        let flop = 2.0 * macs * (n.population * n.horizon * n.generations) as f64;
        let (hidden, outputs) = (base.network.sizes[1], nx);
        let done = if n.knots == 1 { ((nx + outputs) * hidden) as f64 / macs } else { 1.0 };
        Self { plant, control, states, reference, x, mid, steps, trials, base, flop, done }
    }

    fn bounds(&self) -> &Bounds {
        self.plant.bounds()
    }

    fn gflops(&self, secs: f64, trials: usize) -> f64 {
        self.flop * trials as f64 / secs / 1e9
    }

    /// `members` copies of the trained model (each trial its own copy of the weights, as with distinct models).
    fn copies(&self, members: usize) -> LearnedModel {
        LearnedModel::new(self.base.network.select(&vec![0; members]), vec![self.base.cards[0].clone(); members])
            .expect("copies build")
    }

    /// NEMPC over `model`, its trials seeded `seed`, `seed + 1`, ….
    fn controller(&self, model: LearnedRollout, seed: u64) -> Nempc {
        let seeds: Vec<u64> = (0..model.members() as u64).map(|k| seed + k).collect();
        Nempc::new(Box::new(model), &self.control, self.bounds(), &self.states, &seeds)
            .expect("paper settings are valid")
    }

    /// One trial's NEMPC on `kernel` at `precision`.
    fn lone(&self, kernel: RolloutKernel, precision: RolloutPrecision, seed: u64) -> Nempc {
        self.controller(LearnedRollout::with(self.copies(1), kernel, precision), seed)
    }

    /// `trials` lone trials, seeded 0, 1, ….
    fn lones(&self, kernel: RolloutKernel) -> Vec<Nempc> {
        (0..self.trials as u64).map(|k| self.lone(kernel, RolloutPrecision::F32, k)).collect()
    }

    /// `controller` (MPPI or CEM at the paper's candidates and horizon) on one trial of the fused path.
    fn planner(&self, controller: ControllerChoice) -> Box<dyn Controller> {
        let model = Box::new(LearnedRollout::new(self.copies(1)));
        crate::control::planner(controller, model, &self.control, self.bounds(), &self.states, &[0])
            .expect("paper settings are valid")
    }

    fn time<C: Controller>(&self, groups: &mut [Vec<C>]) -> Vec<Times> {
        time_groups(groups, self.steps, &self.x, &self.mid, &self.reference)
    }

    /// The eight timed groups, in four turns.
    fn time_paths(&self) -> PathTimes {
        let fused_path = LearnedRollout::new(self.copies(1)).path_name();
        let half_path = LearnedRollout::with(self.copies(1), RolloutKernel::Auto, RolloutPrecision::F16).path_name();
        // The libtorch and the fused paths in separate turns: OpenMP's workers spin for a while after libtorch's ops,
        // on the cores a fused step right after them would need.
        let libtorch = self.time(&mut [
            vec![self.lone(RolloutKernel::Libtorch, RolloutPrecision::F32, 0)],
            vec![self.lone(RolloutKernel::Libtorch, RolloutPrecision::Bf16, 0)],
        ]);
        let fused = self.time(&mut [
            vec![self.lone(RolloutKernel::Auto, RolloutPrecision::F32, 0)],
            vec![self.lone(RolloutKernel::Auto, RolloutPrecision::F16, 0)],
        ]);
        // The sampling planners beside NEMPC's fused step, in one turn.
        let planners = self.time::<Box<dyn Controller>>(&mut [
            vec![Box::new(self.lone(RolloutKernel::Auto, RolloutPrecision::F32, 0))],
            vec![self.planner(ControllerChoice::Mppi)],
            vec![self.planner(ControllerChoice::Cem)],
        ]);
        let lones = self.lones(RolloutKernel::Auto);
        let many = self.time(&mut [vec![self.controller(LearnedRollout::new(self.copies(self.trials)), 0)], lones]);
        // The same on the libtorch path (the one CUDA takes), where lock-step shares each op's fixed cost out.
        let lib_lones = self.lones(RolloutKernel::Libtorch);
        let lib_batched =
            LearnedRollout::with(self.copies(self.trials), RolloutKernel::Libtorch, RolloutPrecision::F32);
        let lib_many = self.time(&mut [vec![self.controller(lib_batched, 0)], lib_lones]);
        PathTimes {
            fused_path,
            half_path,
            lib: libtorch[0],
            bf: libtorch[1],
            fused: fused[0],
            half: fused[1],
            batch: many[0],
            alone: many[1],
            lib_batch: lib_many[0],
            lib_alone: lib_many[1],
            planners: [planners[0], planners[1], planners[2]],
        }
    }

    /// Reduced precision against fp32 over the horizon: `population` constant commands from the default state; the
    /// largest error as a fraction of each state's range, beside the fp32 model's own error against the plant.
    fn precision_errors(&self) -> PrecisionErrors {
        let (nx, nu) = (self.plant.state_dim(), self.plant.input_dim());
        let (p, h) = (self.control.nempc.population, self.control.nempc.horizon);
        let commands = self.plant.sample_inputs(&mut Rng::new(9), p);
        let f32s = |v: &[f64]| tch::Tensor::from_slice(&v.iter().map(|&x| x as f32).collect::<Vec<_>>());
        let x0 = f32s(&self.x).view([1, 1, nx as i64]).expand([1, p as i64, nx as i64], false);
        let u = f32s(&commands).view([1, p as i64, 1, nu as i64]).expand([1, p as i64, h as i64, nu as i64], false);
        let predict = |kernel, precision| {
            let m = LearnedRollout::with(self.copies(1), kernel, precision);
            let states = tch::no_grad(|| m.rollout(&x0, &u));
            Vec::<f32>::try_from(&states.contiguous().view([-1])).expect("f32 states")
        };
        let exact = predict(RolloutKernel::Libtorch, RolloutPrecision::F32);
        let b = self.bounds();
        let worst = |other: &[f32]| -> f64 {
            let mut e: f64 = 0.0;
            for (i, (a, c)) in exact.iter().zip(other).enumerate() {
                let j = i % nx;
                e = e.max((a - c).abs() as f64 / (b.x_max[j] - b.x_min[j]));
            }
            e
        };
        let bf = worst(&predict(RolloutKernel::Libtorch, RolloutPrecision::Bf16));
        let half = worst(&predict(RolloutKernel::Auto, RolloutPrecision::F16));
        PrecisionErrors { bf, half, model: self.model_error(&exact, &commands) }
    }

    /// The fp32 model's largest error against the plant over the horizon, as a fraction of each state's range, for
    /// its predictions `exact` under constant `commands`.
    fn model_error(&self, exact: &[f32], commands: &[f64]) -> f64 {
        let (nx, p, h) = (self.plant.state_dim(), self.control.nempc.population, self.control.nempc.horizon);
        let b = self.bounds();
        let mut truth = self.x.repeat(p);
        let mut rk = Rk4::new();
        let mut e: f64 = 0.0;
        for step in 0..h {
            rk.step(&self.plant, &mut truth, commands, self.control.period(), self.control.substeps);
            for (i, t) in truth.iter().enumerate() {
                let (row, j) = (i / nx, i % nx);
                e = e.max((exact[(row * h + step) * nx + j] as f64 - t).abs() / (b.x_max[j] - b.x_min[j]));
            }
        }
        e
    }
}

/// What each path took per control step.
struct PathTimes {
    fused_path: &'static str,
    half_path: &'static str,
    lib: Times,
    bf: Times,
    fused: Times,
    half: Times,
    batch: Times,
    alone: Times,
    lib_batch: Times,
    lib_alone: Times,
    /// NEMPC, MPPI and CEM on one trial of the fused path, in one turn.
    planners: [Times; 3],
}

/// The largest state errors against fp32 (bf16 on libtorch, fp16 on the kernel) and the fp32 model's own against
/// the plant, as fractions of each state's range.
struct PrecisionErrors {
    bf: f64,
    half: f64,
    model: f64,
}

/// The rows, with their notes.
fn rows(s: &Setup, t: &PathTimes, errors: &PrecisionErrors, peak: Option<f64>) -> Vec<Measurement> {
    let row = |name: String, (median_s, min_s): Times, note: String| Measurement {
        name,
        median_s,
        min_s,
        runs: s.steps,
        note,
    };
    let (trials, done) = (s.trials, s.done);
    let computed = |secs: f64, trials: usize| {
        format!(
            "{:.1} GFLOP/s nominal, {:.1} computed{}",
            s.gflops(secs, trials),
            done * s.gflops(secs, trials),
            of_peak(done * s.gflops(secs, trials), peak)
        )
    };
    let half_name = if t.half_path == "libtorch" { "libtorch fp16" } else { t.half_path };
    let nempc_step = t.planners[0].0;
    let planner_row = |k: ControllerChoice, times: Times| {
        let (candidates, horizon) = s.control.rollout_shape(k);
        let per_rollout = |c: ControllerChoice, secs: f64| secs / s.control.rollouts_per_step(c) as f64;
        row(
            format!("control: {k}, paper step ({})", t.fused_path),
            times,
            format!(
                "P = {candidates}, H = {horizon}, {} rollouts a step; {:.2}× NEMPC's step ({:.1} ms in this turn), \
                 {:.2}× its time per rollout",
                s.control.rollouts_per_step(k),
                times.0 / nempc_step,
                nempc_step * 1e3,
                per_rollout(k, times.0) / per_rollout(ControllerChoice::Nempc, nempc_step)
            ),
        )
    };
    let mut out = vec![
        row(
            "nempc: libtorch fp32, 1 trial".into(),
            t.lib,
            format!("{:.1} GFLOP/s (of {:.2} GFLOP per step)", s.gflops(t.lib.0, 1), s.flop / 1e9),
        ),
        row(
            "nempc: libtorch bf16, 1 trial".into(),
            t.bf,
            format!(
                "{:.1} GFLOP/s; {:.2}× the fp32 time; state error vs fp32 ≤ {:.1e} of the range over H = {} (the \
                 fp32 model's own vs the plant: {:.1e})",
                s.gflops(t.bf.0, 1),
                t.bf.0 / t.lib.0,
                errors.bf,
                s.control.nempc.horizon,
                errors.model
            ),
        ),
        row(
            format!("nempc: fused fp32, 1 trial ({})", t.fused_path),
            t.fused,
            format!(
                "{}{:.2}× libtorch's speed; {}",
                if t.fused_path == "avx2" { "target ≥ 4× libtorch; " } else { "" },
                t.lib.0 / t.fused.0,
                computed(t.fused.0, 1)
            ),
        ),
        row(
            format!("nempc: fp16, 1 trial ({half_name})"),
            t.half,
            format!(
                "{:.1} GFLOP/s; {:.2}× the libtorch fp32 time; state error vs fp32 ≤ {:.1e} of the range",
                s.gflops(t.half.0, 1),
                t.half.0 / t.lib.0,
                errors.half
            ),
        ),
        row(
            format!("nempc: {trials} trials in lock-step"),
            t.batch,
            format!(
                "{:.2}× the time of {trials} lone trials (target on a CPU ≤ 1×); {}",
                t.batch.0 / t.alone.0,
                computed(t.batch.0, trials)
            ),
        ),
        row(
            format!("  baseline: {trials} lone trials"),
            t.alone,
            format!("one after another; {}", computed(t.alone.0, trials)),
        ),
        row(
            format!("nempc: libtorch, {trials} in lock-step"),
            t.lib_batch,
            format!(
                "{:.2}× the time of {trials} lone libtorch trials (target on a CPU ≤ 1×); {:.1} GFLOP/s",
                t.lib_batch.0 / t.lib_alone.0,
                s.gflops(t.lib_batch.0, trials)
            ),
        ),
        row(
            format!("  baseline: {trials} lone, libtorch"),
            t.lib_alone,
            format!("one after another; {:.1} GFLOP/s", s.gflops(t.lib_alone.0, trials)),
        ),
    ];
    out.push(planner_row(ControllerChoice::Mppi, t.planners[1]));
    out.push(planner_row(ControllerChoice::Cem, t.planners[2]));
    out
}
