//! Closed-loop trials: the ground-truth plant under a batched `Controller`, all trials of a batch advancing in
//! lock-step, with measurement noise, a command filter, clipping, failure detection, IAE and solve times.

use std::ops::ControlFlow;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::control::controller::Controller;
use crate::control::error::ControlError;
use crate::control::metrics::{iae, solve_stats, Iae, SolveStats};
use crate::control::reference::Reference;
use crate::plant::{Instances, Plant, Robot};
use crate::spec::ControlSpec;
use crate::util::rng::Rng;

/// A trial fails once a state leaves its bounds by more than this many times the bounds' range.
const FAIL_MARGIN: f64 = 10.0;

/// Whether a trial ran to the end.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum TrialStatus {
    Ok,
    /// The plant state went non-finite or far out of bounds (or the command did) during control step `step`; the
    /// trial stopped there and its metrics cover the steps before.
    Failed {
        step: usize,
        reason: String,
    },
}

/// Everything a trial did, for figures. Row i of `state` and `reference` is at `time[i]`; command row i is
/// applied from `time[i]` to `time[i + 1]`, so there is one command row fewer than state rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trajectory {
    pub time: Vec<f64>,
    /// True (noise-free) plant states, rows × nx.
    pub state: Vec<f64>,
    /// Desired values of the states of interest, rows × (states of interest).
    pub reference: Vec<f64>,
    /// Commands the plant received (after clipping and filtering), (rows − 1) × nu.
    pub command: Vec<f64>,
    /// Wall time of each step's solve, s: the controller call that produced this trial's command, which in a
    /// batched run served every trial of the batch at once (`ClosedLoopResult::lockstep`).
    pub solve_seconds: Vec<f64>,
}

/// One trial of a batched run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClosedLoopResult {
    pub controller: String,
    /// Index within the batch.
    pub trial: usize,
    /// Names of the states of interest, in the order of the IAE and the reference.
    pub states: Vec<String>,
    pub status: TrialStatus,
    /// Over the completed steps: the states after each command against the reference at the same time.
    pub iae: Iae,
    /// The solve time per step over this trial's steps (`Trajectory::solve_seconds`) against the control period.
    pub solve: SolveStats,
    /// Trials that each solve served: the batch's size (1 for a lone trial). A trial's share of the work is
    /// the solve time divided by it; the solve time itself is what the trial waited for its command.
    pub lockstep: usize,
    pub trajectory: Trajectory,
}

impl ClosedLoopResult {
    /// Total IAE, or infinity for a failed trial: what an optimizer over controllers should minimize.
    pub fn objective(&self) -> f64 {
        match self.status {
            TrialStatus::Ok => self.iae.total,
            TrialStatus::Failed { .. } => f64::INFINITY,
        }
    }
}

/// Indices of the states of interest of `spec` in the robot's state vector (empty `states` = the robot's choice).
pub fn states_of_interest(spec: &ControlSpec, robot: &Robot) -> Result<Vec<usize>, ControlError> {
    spec.state_indices(robot).map_err(|name| ControlError::UnknownState {
        name,
        plant: robot.name.clone(),
        allowed: robot.state_list(),
    })
}

/// Runs every trial of `controller` on `plant` from `x0` (nx values shared by all trials, or trials × nx) over
/// `spec.duration` at `spec.rate`. Trial k's measurement noise is drawn from `Rng::new(seed).fork(k)`.
pub fn run_trials(
    plant: &dyn Plant,
    controller: &mut dyn Controller,
    spec: &ControlSpec,
    reference: &Reference,
    states_of_interest: &[usize],
    x0: &[f64],
    seed: u64,
) -> Result<Vec<ClosedLoopResult>, ControlError> {
    let streams: Vec<u64> = (0..controller.trials() as u64).collect();
    ClosedLoop { plant, spec, reference, states: states_of_interest, x0 }.run(controller, seed, &streams)
}

/// The fixed parts of a closed-loop task; the PID tuner runs it many times.
pub(crate) struct ClosedLoop<'a> {
    pub plant: &'a dyn Plant,
    pub spec: &'a ControlSpec,
    pub reference: &'a Reference,
    pub states: &'a [usize],
    pub x0: &'a [f64],
}

/// Per-trial bookkeeping while a batch runs.
struct Record {
    traj: Trajectory,
    failed: Option<(usize, String)>,
}

/// A batch between two control steps: the plants' true states, the commands they run under, and each trial's
/// noise stream and record.
struct Batch {
    nx: usize,
    nu: usize,
    /// True states, trials × nx; a failed trial's row stays at its last good state.
    x: Vec<f64>,
    /// The commands applied during the last step (after clipping and filtering), trials × nu.
    last_u: Vec<f64>,
    /// The command filter's time constant, s (0: none), and its share of the way to the target over one period.
    tau: f64,
    blend: f64,
    /// With a filter: the commands at the start of the step, and the clipped commands it moves towards.
    start_u: Vec<f64>,
    target: Vec<f64>,
    noise: Vec<Rng>,
    records: Vec<Record>,
    /// The trials' plants, one copy per trial, stepped while the trial runs.
    plants: Box<dyn Instances>,
    /// This step's measured states, trials × nx.
    measured: Vec<f64>,
    /// The trials still running this step, their commands gathered for the plants, and their new states.
    active: Vec<usize>,
    xa: Vec<f64>,
    ua: Vec<f64>,
}

impl ClosedLoop<'_> {
    /// Runs the batch; trial k's noise comes from stream `streams[k]` of `seed` (the tuner gives all candidates
    /// the same stream, so that they are judged on the same noise).
    pub fn run(
        &self,
        controller: &mut dyn Controller,
        seed: u64,
        streams: &[u64],
    ) -> Result<Vec<ClosedLoopResult>, ControlError> {
        self.run_observed(controller, seed, streams, &mut |_, _| ControlFlow::Continue(()))
    }

    /// `run`, calling `observer(steps done, steps)` after every control step; `ControlFlow::Break` stops the batch
    /// there with `ControlError::Stopped` (a run being interrupted).
    pub fn run_observed(
        &self,
        controller: &mut dyn Controller,
        seed: u64,
        streams: &[u64],
        observer: &mut dyn FnMut(usize, usize) -> ControlFlow<()>,
    ) -> Result<Vec<ClosedLoopResult>, ControlError> {
        let x = self.initial_states(controller, streams)?;
        let (spec, nu, trials) = (self.spec, self.plant.input_dim(), controller.trials());
        let steps = spec.steps();
        let name = controller.name();
        let mut batch = self.start(x, trials, seed, streams);
        for step in 0..steps {
            let t = step as f64 / spec.rate;
            batch.measure(spec.measurement_noise);
            let start = Instant::now();
            let u = controller.act(step, t, &batch.measured, &batch.last_u, self.reference)?;
            let seconds = start.elapsed().as_secs_f64();
            if u.len() != trials * nu {
                return Err(ControlError::BatchShape { controller: name, step, got: u.len(), expected: trials * nu });
            }
            batch.take_commands(step, &u, self.plant);
            batch.integrate(spec);
            let t_next = (step + 1) as f64 / spec.rate;
            batch.record(step, t_next, &self.reference.at(t_next), seconds, self.plant);
            if observer(step + 1, steps).is_break() {
                return Err(ControlError::Stopped { step: step + 1, steps });
            }
        }
        Ok(self.results(batch.records, &name, trials))
    }

    /// The batch's initial states (trials × nx), once the task and `controller` are checked against each other:
    /// trials, steps, states of interest, the reference, the noise streams and `x0` must fit.
    fn initial_states(&self, controller: &dyn Controller, streams: &[u64]) -> Result<Vec<f64>, ControlError> {
        let (spec, nx, trials) = (self.spec, self.plant.state_dim(), controller.trials());
        let n = self.states.len();
        let setup = |m: String| Err(ControlError::Setup(m));
        if trials == 0 {
            return setup(format!("{} serves no trials", controller.name()));
        }
        if !(spec.rate.is_finite() && spec.rate > 0.0) || spec.steps() == 0 || spec.substeps == 0 {
            return setup(format!(
                "`control.rate` {} Hz over `control.duration` {} s with {} substeps gives no steps to run",
                spec.rate, spec.duration, spec.substeps
            ));
        }
        if n == 0 || self.states.iter().any(|&i| i >= nx) {
            return setup(format!("states of interest {:?} do not index the {}-state plant", self.states, nx));
        }
        if self.reference.states() != n {
            return setup(format!(
                "the reference gives {} values, there are {n} states of interest",
                self.reference.states()
            ));
        }
        if streams.len() != trials {
            return setup(format!("{} noise streams for {trials} trials", streams.len()));
        }
        match self.x0.len() {
            len if len == nx => Ok(self.x0.repeat(trials)),
            len if len == nx * trials => Ok(self.x0.to_vec()),
            len => setup(format!("x0 has {len} values, expected {nx} or {} (trials × states)", nx * trials)),
        }
    }

    /// The batch before its first step, from the states `x` as the plants hold them once put there (a simulator's
    /// sensors read back): every trial under the middle of the input bounds, with its noise from stream
    /// `streams[k]` of `seed`; a trial whose initial state is already bad has failed.
    fn start(&self, x: Vec<f64>, trials: usize, seed: u64, streams: &[u64]) -> Batch {
        let plant = self.plant;
        let (nx, nu, steps) = (plant.state_dim(), plant.input_dim(), self.spec.steps());
        let plants = plant.instances(&x);
        let x = plants.states().to_vec();
        let tau = self.spec.command_filter;
        let r0 = self.reference.at(0.0);
        let records = (0..trials)
            .map(|k| {
                let state = &x[k * nx..(k + 1) * nx];
                Record {
                    traj: Trajectory {
                        time: vec![0.0],
                        state: state.to_vec(),
                        reference: r0.clone(),
                        command: Vec::with_capacity(steps * nu),
                        solve_seconds: Vec::with_capacity(steps),
                    },
                    failed: bad_state(state, plant).map(|reason| (0, format!("initial state: {reason}"))),
                }
            })
            .collect();
        Batch {
            nx,
            nu,
            measured: vec![0.0; trials * nx],
            x,
            last_u: plant.bounds().u_mid().repeat(trials),
            tau,
            blend: if tau > 0.0 { 1.0 - (-self.spec.period() / tau).exp() } else { 1.0 },
            start_u: Vec::new(),
            target: vec![0.0; trials * nu],
            noise: streams.iter().map(|&s| Rng::new(seed).fork(s)).collect(),
            records,
            plants,
            active: Vec::with_capacity(trials),
            xa: Vec::new(),
            ua: Vec::new(),
        }
    }

    /// Each trial's result, named `name`: its IAE over the states after each command, its solve times, `trials`
    /// to a solve.
    fn results(&self, records: Vec<Record>, name: &str, trials: usize) -> Vec<ClosedLoopResult> {
        let (nx, n, period) = (self.plant.state_dim(), self.states.len(), self.spec.period());
        let signals = self.plant.states();
        let names: Vec<String> = self.states.iter().map(|&i| signals[i].name.to_string()).collect();
        records
            .into_iter()
            .enumerate()
            .map(|(k, rec)| {
                let traj = rec.traj;
                let after: Vec<f64> = traj
                    .state
                    .chunks_exact(nx)
                    .skip(1)
                    .flat_map(|row| self.states.iter().map(move |&i| row[i]))
                    .collect();
                let metrics = iae(&after, &traj.reference[n..], n, period);
                ClosedLoopResult {
                    controller: name.to_string(),
                    trial: k,
                    states: names.clone(),
                    status: match rec.failed {
                        None => TrialStatus::Ok,
                        Some((step, reason)) => TrialStatus::Failed { step, reason },
                    },
                    iae: metrics,
                    solve: solve_stats(&traj.solve_seconds, period),
                    lockstep: trials,
                    trajectory: traj,
                }
            })
            .collect()
    }
}

impl Batch {
    /// This step's measurements: the true states, and for each running trial `sigma` times a normal draw from its
    /// own stream added to each state.
    fn measure(&mut self, sigma: f64) {
        self.measured.copy_from_slice(&self.x);
        if sigma > 0.0 {
            let nx = self.nx;
            for (k, rng) in self.noise.iter_mut().enumerate().filter(|(k, _)| self.records[*k].failed.is_none()) {
                for m in &mut self.measured[k * nx..(k + 1) * nx] {
                    *m += sigma * rng.normal();
                }
            }
        }
    }

    /// Takes the controller's commands `u` of `step`: a running trial whose command is not a number fails; the
    /// others' commands are clipped to the input bounds, the filter moves towards them, and those trials are the
    /// step's active ones.
    fn take_commands(&mut self, step: usize, u: &[f64], plant: &dyn Plant) {
        let (nu, b) = (self.nu, plant.bounds());
        self.active.clear();
        if self.tau > 0.0 {
            self.start_u.clone_from(&self.last_u);
        }
        for (k, rec) in self.records.iter_mut().enumerate().filter(|(_, r)| r.failed.is_none()) {
            let cmd = &u[k * nu..(k + 1) * nu];
            if let Some(j) = cmd.iter().position(|v| !v.is_finite()) {
                rec.failed = Some((step, format!("the command `{}` is {}", plant.inputs()[j].name, cmd[j])));
                continue;
            }
            for (j, &c) in cmd.iter().enumerate() {
                let i = k * nu + j;
                self.target[i] = c.clamp(b.u_min[j], b.u_max[j]);
                self.last_u[i] += self.blend * (self.target[i] - self.last_u[i]);
            }
            self.active.push(k);
        }
    }

    /// Advances the active trials' plants over one period, their new states into `xa`; failed ones stay frozen at
    /// their last good state. The command filter τ u̇ = u_cmd − u is solved exactly over a period in which u_cmd is
    /// held: `blend` takes u from the period's start to its end; within the period the plant sees the filter's value
    /// at the middle of each substep (the end value held over the period would show it the lag half a period early).
    fn integrate(&mut self, spec: &ControlSpec) {
        let (nx, nu, period) = (self.nx, self.nu, spec.period());
        let all = self.active.len() == self.records.len();
        let rows = (!all).then_some(self.active.as_slice());
        if self.tau == 0.0 {
            if !all {
                self.ua.clear();
                for &k in &self.active {
                    self.ua.extend_from_slice(&self.last_u[k * nu..(k + 1) * nu]);
                }
            }
            self.plants.step(rows, if all { &self.last_u } else { &self.ua }, period, spec.substeps);
        } else {
            let h = period / spec.substeps as f64;
            for p in 0..spec.substeps {
                let f = 1.0 - (-(p as f64 + 0.5) * h / self.tau).exp();
                self.ua.clear();
                for &k in &self.active {
                    let (start, end) = (&self.start_u[k * nu..(k + 1) * nu], &self.target[k * nu..(k + 1) * nu]);
                    self.ua.extend(start.iter().zip(end).map(|(s, e)| s + f * (e - s)));
                }
                self.plants.step(rows, &self.ua, h, 1);
            }
        }
        let states = self.plants.states();
        self.xa.clear();
        for &k in &self.active {
            self.xa.extend_from_slice(&states[k * nx..(k + 1) * nx]);
        }
    }

    /// The step's outcome at `t_next`: an active trial whose new state is bad fails at `step`; the others move to
    /// it and record it, with the reference `r_next`, the command they ran under and the solve time.
    fn record(&mut self, step: usize, t_next: f64, r_next: &[f64], seconds: f64, plant: &dyn Plant) {
        let (nx, nu) = (self.nx, self.nu);
        for (row, &k) in self.active.iter().enumerate() {
            let next = &self.xa[row * nx..(row + 1) * nx];
            let rec = &mut self.records[k];
            if let Some(reason) = bad_state(next, plant) {
                rec.failed = Some((step, reason));
                continue;
            }
            self.x[k * nx..(k + 1) * nx].copy_from_slice(next);
            rec.traj.time.push(t_next);
            rec.traj.state.extend_from_slice(next);
            rec.traj.reference.extend_from_slice(r_next);
            rec.traj.command.extend_from_slice(&self.last_u[k * nu..(k + 1) * nu]);
            rec.traj.solve_seconds.push(seconds);
        }
    }
}

/// Why a state means the trial has failed, if it does: non-finite, or far outside the plant's bounds.
fn bad_state(x: &[f64], plant: &dyn Plant) -> Option<String> {
    let b = plant.bounds();
    for (i, &v) in x.iter().enumerate() {
        let name = plant.states()[i].name;
        if !v.is_finite() {
            return Some(format!("state `{name}` is {v}"));
        }
        let margin = FAIL_MARGIN * (b.x_max[i] - b.x_min[i]);
        if v < b.x_min[i] - margin || v > b.x_max[i] + margin {
            return Some(format!(
                "state `{name}` = {v} is more than {FAIL_MARGIN}× the range outside its bounds [{}, {}]",
                b.x_min[i], b.x_max[i]
            ));
        }
    }
    None
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::plant::{Bounds, Grub, Instances, Ode, OdeInstances, Signal};
    use crate::spec::{ReferenceSpec, StepsReference};
    use std::path::Path;

    static X: [Signal; 1] = [Signal { name: "x", unit: "rad" }];
    static U: [Signal; 1] = [Signal { name: "f", unit: "1" }];

    /// ẋ = a x + u with x in [−1, 1], u in [−1, 1]: a = 0 is an integrator (RK4 exact), a > 0 unstable.
    #[derive(Clone)]
    struct Linear {
        a: f64,
        bounds: Bounds,
    }

    impl Linear {
        fn new(a: f64) -> Self {
            Self { a, bounds: Bounds { x_min: vec![-1.0], x_max: vec![1.0], u_min: vec![-1.0], u_max: vec![1.0] } }
        }
    }

    impl Plant for Linear {
        fn name(&self) -> &'static str {
            "linear"
        }
        fn states(&self) -> &'static [Signal] {
            &X
        }
        fn inputs(&self) -> &'static [Signal] {
            &U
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

    impl Ode for Linear {
        fn derivative(&self, x: &[f64], u: &[f64], dx: &mut [f64]) {
            for ((d, x), u) in dx.iter_mut().zip(x).zip(u) {
                *d = self.a * x + u;
            }
        }
    }

    /// Fixed commands per trial; remembers what it was shown.
    struct Fixed {
        commands: Vec<f64>,
        trials: usize,
        seen: Vec<Vec<f64>>,
        seen_u: Vec<Vec<f64>>,
        pause: std::time::Duration,
    }

    impl Fixed {
        fn new(commands: Vec<f64>, trials: usize) -> Self {
            Self { commands, trials, seen: Vec::new(), seen_u: Vec::new(), pause: std::time::Duration::ZERO }
        }
    }

    impl Controller for Fixed {
        fn name(&self) -> String {
            "fixed".into()
        }
        fn trials(&self) -> usize {
            self.trials
        }
        fn act(
            &mut self,
            _: usize,
            _: f64,
            measured: &[f64],
            last_u: &[f64],
            _: &Reference,
        ) -> Result<Vec<f64>, ControlError> {
            std::thread::sleep(self.pause);
            self.seen.push(measured.to_vec());
            self.seen_u.push(last_u.to_vec());
            Ok(self.commands.clone())
        }
    }

    fn spec(rate: f64, duration: f64) -> ControlSpec {
        ControlSpec { rate, duration, substeps: 1, ..Default::default() }
    }

    pub(crate) fn steps(points: Vec<Vec<f64>>, hold: f64) -> ReferenceSpec {
        ReferenceSpec::Steps(StepsReference { points, hold })
    }

    fn reference(plant: &dyn Plant, spec: &ReferenceSpec, states: &[usize]) -> Reference {
        Reference::new(spec, &crate::plant::Robot::of(plant), states, Path::new(".")).unwrap()
    }

    #[test]
    fn integrator_follows_clipped_commands_and_iae_sums_the_following_states() {
        let plant = Linear::new(0.0);
        let s = spec(10.0, 1.0);
        let r = reference(&plant, &steps(vec![vec![0.1]], 1.0), &[0]);
        // Trial 1 asks for more than the bounds allow and gets 1.
        let mut c = Fixed::new(vec![0.5, 3.0], 2);
        let out = run_trials(&plant, &mut c, &s, &r, &[0], &[-0.2], 0).unwrap();
        assert_eq!(out.len(), 2);
        for (k, rate) in [(0, 0.5), (1, 1.0)] {
            let res = &out[k];
            assert_eq!(res.status, TrialStatus::Ok);
            assert_eq!(res.trajectory.time.len(), 11);
            assert_eq!(res.trajectory.command, vec![rate; 10]);
            let mut expect_iae = 0.0;
            for i in 0..=10 {
                let x = -0.2 + rate * i as f64 * 0.1;
                assert!((res.trajectory.state[i] - x).abs() < 1e-12, "trial {k} row {i}");
                if i > 0 {
                    expect_iae += (x - 0.1).abs();
                }
            }
            assert!((res.iae.total - expect_iae).abs() < 1e-12, "{} vs {expect_iae}", res.iae.total);
            assert!((res.iae.total_seconds - expect_iae * 0.1).abs() < 1e-12);
            assert_eq!(res.iae.steps, 10);
        }
        // The controller first saw x0 and the middle of the input range (0), then the commands it was given.
        assert_eq!(c.seen[0], vec![-0.2, -0.2]);
        assert_eq!(c.seen_u[0], vec![0.0, 0.0]);
        assert_eq!(c.seen_u[1], vec![0.5, 1.0]);
    }

    #[test]
    fn an_observer_sees_every_step_and_can_stop_the_batch_between_steps() {
        let plant = Linear::new(0.0);
        let s = spec(10.0, 1.0);
        let r = reference(&plant, &steps(vec![vec![0.1]], 1.0), &[0]);
        let task = ClosedLoop { plant: &plant, spec: &s, reference: &r, states: &[0], x0: &[0.0] };
        let mut seen = Vec::new();
        let mut c = Fixed::new(vec![0.5], 1);
        task.run_observed(&mut c, 0, &[0], &mut |done, steps| {
            seen.push((done, steps));
            ControlFlow::Continue(())
        })
        .unwrap();
        assert_eq!(seen, (1..=10).map(|k| (k, 10)).collect::<Vec<_>>());
        let mut c = Fixed::new(vec![0.5], 1);
        let err = task
            .run_observed(&mut c, 0, &[0], &mut |done, _| {
                if done == 4 {
                    ControlFlow::Break(())
                } else {
                    ControlFlow::Continue(())
                }
            })
            .unwrap_err();
        assert!(matches!(err, ControlError::Stopped { step: 4, steps: 10 }), "{err}");
        assert_eq!(c.seen.len(), 4, "no step after the stop");
    }

    #[test]
    fn command_filter_is_a_first_order_lag() {
        let plant = Linear::new(0.0);
        let tau = 0.3;
        let s = ControlSpec { command_filter: tau, ..spec(20.0, 2.0) };
        let r = reference(&plant, &steps(vec![vec![0.0]], 1.0), &[0]);
        let out = run_trials(&plant, &mut Fixed::new(vec![0.8], 1), &s, &r, &[0], &[0.0], 0).unwrap();
        // Step response of τ u̇ = c − u from u = 0 sampled at the end of each period.
        for (k, u) in out[0].trajectory.command.iter().enumerate() {
            let expect = 0.8 * (1.0 - (-((k + 1) as f64) * 0.05 / tau).exp());
            assert!((u - expect).abs() < 1e-12, "step {k}: {u} vs {expect}");
        }
        // The plant (ẋ = u) integrates the filtered command itself: x(t) = c (t − τ (1 − e^{−t/τ})), to the
        // midpoint rule's error over the substeps, not the period's (holding each period's end value would be
        // ahead by about c · dt / 2 · e^{−t/τ} · dt / τ per period, summed).
        let fine = ControlSpec { substeps: 50, ..s.clone() };
        let out = run_trials(&plant, &mut Fixed::new(vec![0.8], 1), &fine, &r, &[0], &[0.0], 0).unwrap();
        for (k, x) in out[0].trajectory.state.iter().enumerate().skip(1) {
            let t = k as f64 * 0.05;
            let expect = 0.8 * (t - tau * (1.0 - (-t / tau).exp()));
            assert!((x - expect).abs() < 1e-5, "step {k}: x = {x}, exact {expect}");
        }
    }

    #[test]
    fn measurement_noise_is_seeded_per_trial_and_leaves_the_truth_alone() {
        let plant = Linear::new(0.0);
        let sigma = 0.05;
        let s = ControlSpec { measurement_noise: sigma, ..spec(100.0, 20.0) };
        let r = reference(&plant, &steps(vec![vec![0.0]], 1.0), &[0]);
        let run = |seed| {
            let mut c = Fixed::new(vec![0.0, 0.0], 2);
            let out = run_trials(&plant, &mut c, &s, &r, &[0], &[0.3], seed).unwrap();
            (out, c.seen)
        };
        let (out, seen) = run(5);
        // The truth does not move (zero command), the measurement scatters around it with the configured spread.
        assert!(out.iter().all(|o| o.trajectory.state.iter().all(|&x| x == 0.3)));
        for k in 0..2 {
            let errs: Vec<f64> = seen.iter().map(|m| m[k] - 0.3).collect();
            let mean = errs.iter().sum::<f64>() / errs.len() as f64;
            let std = (errs.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / errs.len() as f64).sqrt();
            assert!(mean.abs() < 0.005 && (std / sigma - 1.0).abs() < 0.05, "trial {k}: mean {mean}, std {std}");
        }
        // Trial k's stream is fork(k) of the seed, so trial 0 sees fork(0)'s first draw first.
        assert_eq!(seen[0][0], 0.3 + sigma * Rng::new(5).fork(0).normal());
        assert_eq!(seen[0][1], 0.3 + sigma * Rng::new(5).fork(1).normal());
        assert_ne!(seen[3][0], seen[3][1]);
        assert_eq!(run(5).1, seen);
        assert_ne!(run(6).1, seen);
    }

    #[test]
    fn a_diverging_trial_fails_at_the_right_step_and_the_others_go_on() {
        // ẋ = x + u from 0.5 under u = 1: x(t) = 1.5 eᵗ − 1 passes 21 (1 + 10 × range 2) at t = ln(22 / 1.5) ≈ 2.686.
        let plant = Linear::new(1.0);
        let s = spec(10.0, 5.0);
        let r = reference(&plant, &steps(vec![vec![0.0]], 1.0), &[0]);
        let mut c = Fixed::new(vec![1.0, -0.5, f64::NAN], 3);
        let out = run_trials(&plant, &mut c, &s, &r, &[0], &[0.5, 0.5, 0.5], 0).unwrap();
        let t_fail = (22.0_f64 / 1.5).ln();
        let step = (t_fail * 10.0).ceil() as usize - 1; // the step whose end first lies past t_fail
        match &out[0].status {
            TrialStatus::Failed { step: s, reason } => {
                assert_eq!(*s, step, "{reason}");
                assert!(reason.contains("`x`"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(out[0].trajectory.time.len(), step + 1);
        assert_eq!(out[0].trajectory.command.len(), step);
        assert_eq!(out[0].objective(), f64::INFINITY);
        // u = −0.5 holds x at 0.5: a fixed point, so the trial completes.
        assert_eq!(out[1].status, TrialStatus::Ok);
        assert_eq!(out[1].trajectory.time.len(), 51);
        assert!(out[1].trajectory.state.iter().all(|&x| (x - 0.5).abs() < 1e-12));
        assert_eq!(out[1].objective(), out[1].iae.total);
        assert!(matches!(&out[2].status, TrialStatus::Failed { step: 0, reason } if reason.contains("NaN")));
        // A failed trial is frozen: the controller keeps seeing its last good state.
        let last_good = *out[0].trajectory.state.last().unwrap();
        assert_eq!(c.seen.last().unwrap()[0], last_good);
    }

    #[test]
    fn every_trial_of_a_batch_records_the_solve_it_waited_for() {
        let plant = Linear::new(0.0);
        let s = spec(50.0, 0.2); // 10 steps, 20 ms each
        let r = reference(&plant, &steps(vec![vec![0.0]], 1.0), &[0]);
        let mut c = Fixed::new(vec![0.0; 4], 4);
        c.pause = std::time::Duration::from_millis(3);
        let out = run_trials(&plant, &mut c, &s, &r, &[0], &[0.0], 0).unwrap();
        let o = &out[0];
        assert_eq!((o.solve.steps, o.lockstep), (10, 4));
        // Each step's solve paused 3 ms for all four trials: each trial waited that long, not a quarter of it.
        assert!(o.trajectory.solve_seconds.iter().all(|&t| t >= 0.003));
        assert!(o.solve.p50 >= 0.003 && o.solve.max >= o.solve.p99);
        // The on-time share is that of the recorded solve times, whatever this machine's load made them.
        let on_time = o.trajectory.solve_seconds.iter().filter(|&&t| t <= s.period()).count() as f64 / 10.0;
        assert_eq!(o.solve.within_period, on_time);
        assert!(out.iter().all(|t| t.solve == o.solve && t.lockstep == 4));
        let lone = run_trials(&plant, &mut Fixed::new(vec![0.0], 1), &s, &r, &[0], &[0.0], 0).unwrap();
        assert_eq!(lone[0].lockstep, 1);
    }

    #[test]
    fn bad_setups_are_errors_not_panics() {
        let plant = Grub::default();
        let s = ControlSpec::default();
        let r = reference(&plant, &s.reference, &[6, 7]);
        let x0 = plant.default_state();
        let mut c = Fixed::new(vec![0.0; 4], 1);
        assert!(matches!(run_trials(&plant, &mut c, &s, &r, &[6, 7], &x0[..3], 0), Err(ControlError::Setup(_))));
        assert!(matches!(run_trials(&plant, &mut c, &s, &r, &[6], &x0, 0), Err(ControlError::Setup(_))));
        let mut wrong = Fixed::new(vec![0.0; 3], 1);
        let e = run_trials(&plant, &mut wrong, &s, &r, &[6, 7], &x0, 0).unwrap_err();
        assert!(e.to_string().contains("returned 3 command values at step 0, expected 4"), "{e}");
        let e = states_of_interest(&ControlSpec { states: vec!["w".into()], ..s }, &Robot::of(&plant)).unwrap_err();
        assert!(e.to_string().contains("`w` is not a state of the grub plant"), "{e}");
    }
}
