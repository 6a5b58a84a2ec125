//! The emulator: the spec's simulator run in real time behind a robot-side link, with the effects real hardware
//! has. Commands wait out the actuation delay, then drive a first-order actuator that saturates at its own limits;
//! the plant integrates at `physics_rate`; states leave at `state_rate` with sensor noise, after the measurement
//! delay, and some are dropped. The parameters may be off the nominal ones, as a real robot's are.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use moldy_links::{unix_now, LinkError, RobotLink};

use super::error::LiveError;
use crate::plant::{Instances, Plant};
use crate::spec::EmulatorSpec;
use crate::util::rng::Rng;

/// What an emulator run did.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorReport {
    pub seconds: f64,
    pub physics_steps: u64,
    pub states_sent: u64,
    pub states_dropped: u64,
    pub commands: u64,
    /// Commands that did not fit the declared inputs (ignored, as a robot's driver would).
    pub bad_commands: u64,
    pub final_state: Vec<f64>,
}

/// The named random streams of one emulator run (forked from its seed).
mod streams {
    pub const NOISE: u64 = 1;
    pub const DROPS: u64 = 2;
}

/// The emulated robot between two physics steps: its true state, the actuator, what waits out the delays, and its
/// random streams.
struct Emulated {
    nu: usize,
    /// The actuator's limits, per input.
    lo: Vec<f64>,
    hi: Vec<f64>,
    /// The physics step, s, and the share of the way to its target the actuator moves in one.
    dt: f64,
    lag: f64,
    /// Physics steps per state sent.
    publish_every: u64,
    actuation: Duration,
    measurement: Duration,
    /// The robot's plant.
    plant: Box<dyn Instances>,
    actuator: Vec<f64>,
    /// The command the actuator moves towards: the latest whose actuation delay has passed.
    target: Vec<f64>,
    /// Commands waiting out the actuation delay, and states the measurement delay, with when each is due.
    commands: VecDeque<(Instant, Vec<f64>)>,
    states: VecDeque<(Instant, f64, Vec<f64>)>,
    noise: Rng,
    drops: Rng,
    report: EmulatorReport,
}

impl Emulated {
    /// `plant` at `x0` with the actuator at `u0` (within its limits), as `spec` emulates it; `seed` seeds the noise
    /// and the drops.
    fn new(plant: &dyn Plant, spec: &EmulatorSpec, x0: &[f64], u0: &[f64], seed: u64) -> Self {
        let b = plant.bounds();
        let (lo, hi): (Vec<f64>, Vec<f64>) = if spec.saturation.is_empty() {
            (b.u_min.clone(), b.u_max.clone())
        } else {
            spec.saturation.iter().map(|[l, h]| (*l, *h)).unzip()
        };
        let physics_rate = spec.physics_rate(plant.timestep());
        let dt = 1.0 / physics_rate;
        let seeds = Rng::new(seed);
        let actuator: Vec<f64> = u0.iter().enumerate().map(|(j, &u)| u.clamp(lo[j], hi[j])).collect();
        Self {
            nu: plant.input_dim(),
            dt,
            lag: if spec.actuator_lag > 0.0 { 1.0 - (-dt / spec.actuator_lag).exp() } else { 1.0 },
            publish_every: (physics_rate / spec.state_rate).round().max(1.0) as u64,
            actuation: Duration::from_secs_f64(spec.actuation_delay),
            measurement: Duration::from_secs_f64(spec.measurement_delay),
            plant: plant.instances(x0),
            target: actuator.clone(),
            actuator,
            lo,
            hi,
            commands: VecDeque::new(),
            states: VecDeque::new(),
            noise: seeds.fork(streams::NOISE),
            drops: seeds.fork(streams::DROPS),
            report: EmulatorReport {
                seconds: 0.0,
                physics_steps: 0,
                states_sent: 0,
                states_dropped: 0,
                commands: 0,
                bad_commands: 0,
                final_state: Vec::new(),
            },
        }
    }

    /// Takes the newest command from `link` at `now` into the actuation delay (one that does not fit the inputs
    /// is counted and ignored), and makes the latest command whose delay has passed the actuator's target.
    fn receive(&mut self, link: &mut dyn RobotLink, now: Instant) -> Result<(), LiveError> {
        match link.latest_command() {
            Ok(Some(c)) if c.values.len() == self.nu && c.values.iter().all(|v| v.is_finite()) => {
                self.report.commands += 1;
                self.commands.push_back((c.received + self.actuation, c.values));
            }
            Ok(Some(_)) | Err(LinkError::Malformed { .. }) => self.report.bad_commands += 1,
            Ok(None) => {}
            Err(e) => return Err(LiveError::Link(e)),
        }
        while self.commands.front().is_some_and(|(at, _)| *at <= now) {
            self.target = self.commands.pop_front().expect("front exists").1;
        }
        Ok(())
    }

    /// One physics step: the actuator moves towards its target within its limits, the plant integrates under it.
    fn step(&mut self) {
        for j in 0..self.nu {
            self.actuator[j] =
                (self.actuator[j] + self.lag * (self.target[j] - self.actuator[j])).clamp(self.lo[j], self.hi[j]);
        }
        self.plant.step(None, &self.actuator, self.dt, 1);
        self.report.physics_steps += 1;
    }

    /// The state as the sensors give it at `now`, into the measurement delay, unless the drop draw loses it.
    fn measure(&mut self, spec: &EmulatorSpec, now: Instant) {
        if spec.drop_probability > 0.0 && self.drops.uniform() < spec.drop_probability {
            self.report.states_dropped += 1;
        } else {
            let measured: Vec<f64> =
                self.plant.states().iter().map(|&v| v + spec.sensor_noise * self.noise.normal()).collect();
            self.states.push_back((now + self.measurement, unix_now(), measured));
        }
    }

    /// Sends the states whose measurement delay has passed at `now`.
    fn send_due(&mut self, link: &mut dyn RobotLink, now: Instant) -> Result<(), LiveError> {
        while self.states.front().is_some_and(|(at, _, _)| *at <= now) {
            let (_, stamp, values) = self.states.pop_front().expect("front exists");
            link.send_state(stamp, &values).map_err(LiveError::Link)?;
            self.report.states_sent += 1;
        }
        Ok(())
    }
}

/// Runs `plant` behind `link` until `spec.duration` has passed (0: until `stop()` says so), from `x0` with the
/// actuator at `u0`. `seed` seeds the noise and the drops.
pub fn run_emulator(
    plant: &dyn Plant,
    spec: &EmulatorSpec,
    link: &mut dyn RobotLink,
    x0: &[f64],
    u0: &[f64],
    seed: u64,
    stop: &dyn Fn() -> bool,
) -> Result<EmulatorReport, LiveError> {
    let mut robot = Emulated::new(plant, spec, x0, u0, seed);
    let start = Instant::now();
    for step in 0u64.. {
        let due = start + Duration::from_secs_f64(step as f64 * robot.dt);
        let now = Instant::now();
        if due > now {
            // A plain sleep: the emulator must not spin on a core the controller needs.
            std::thread::sleep(due - now);
        }
        let now = Instant::now();
        robot.receive(link, now)?;
        robot.step();
        if step % robot.publish_every == 0 {
            robot.measure(spec, now);
        }
        robot.send_due(link, now)?;
        let elapsed = start.elapsed().as_secs_f64();
        if (spec.duration > 0.0 && elapsed >= spec.duration) || stop() {
            robot.report.seconds = elapsed;
            break;
        }
    }
    robot.report.final_state = robot.plant.states().to_vec();
    Ok(robot.report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Bounds, Instances, Ode, OdeInstances, Signal};
    use moldy_links::CommandMsg;
    use std::sync::{Arc, Mutex};

    static X: [Signal; 1] = [Signal { name: "x", unit: "1" }];
    static U: [Signal; 1] = [Signal { name: "u", unit: "1" }];

    /// ẋ = u: the state is the integral of what the actuator delivered.
    #[derive(Clone)]
    struct Integrator(Bounds);

    impl Plant for Integrator {
        fn name(&self) -> &'static str {
            "integrator"
        }
        fn states(&self) -> &'static [Signal] {
            &X
        }
        fn inputs(&self) -> &'static [Signal] {
            &U
        }
        fn bounds(&self) -> &Bounds {
            &self.0
        }
        fn default_state(&self) -> Vec<f64> {
            vec![0.0]
        }
        fn instances(&self, x0: &[f64]) -> Box<dyn Instances> {
            OdeInstances::boxed(self.clone(), x0)
        }
    }

    impl Ode for Integrator {
        fn derivative(&self, _: &[f64], u: &[f64], dx: &mut [f64]) {
            dx.copy_from_slice(u);
        }
    }

    /// A state as sent: when, its stamp, its values.
    type Sent = Vec<(Instant, f64, Vec<f64>)>;

    /// A robot link in memory: one command waiting from the start, every state sent kept with its time.
    struct Recorder {
        command: Option<CommandMsg>,
        sent: Arc<Mutex<Sent>>,
    }

    impl RobotLink for Recorder {
        fn describe(&self) -> String {
            "memory".into()
        }
        fn latest_command(&mut self) -> Result<Option<CommandMsg>, LinkError> {
            Ok(self.command.take())
        }
        fn send_state(&mut self, stamp: f64, values: &[f64]) -> Result<(), LinkError> {
            self.sent.lock().unwrap().push((Instant::now(), stamp, values.to_vec()));
            Ok(())
        }
    }

    fn integrator() -> Integrator {
        Integrator(Bounds { x_min: vec![-10.0], x_max: vec![10.0], u_min: vec![-1.0], u_max: vec![1.0] })
    }

    fn run(spec: &EmulatorSpec, command: f64) -> (EmulatorReport, Sent, Instant) {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let msg = CommandMsg { stamp: 0.0, received: Instant::now(), values: vec![command] };
        let mut link = Recorder { command: Some(msg), sent: sent.clone() };
        let start = Instant::now();
        let report = run_emulator(&integrator(), spec, &mut link, &[0.0], &[0.0], 7, &|| false).unwrap();
        let sent = sent.lock().unwrap().clone();
        (report, sent, start)
    }

    #[test]
    fn the_actuator_saturates_and_the_plant_integrates_in_real_time() {
        let spec = EmulatorSpec { physics_rate: Some(500.0), state_rate: 50.0, duration: 0.4, ..Default::default() };
        // A command of 5 saturates at the input bound 1: ẋ = 1 for 0.4 s.
        let (report, sent, start) = run(&spec, 5.0);
        assert!(report.seconds >= 0.4 && report.seconds < 0.8, "real time: {}", report.seconds);
        assert!((report.final_state[0] - 0.4).abs() < 0.02, "{report:?}");
        assert_eq!(report.commands, 1);
        // 50 states a second over 0.4 s, none dropped.
        assert!((19..=22).contains(&sent.len()), "{}", sent.len());
        let last = sent.last().unwrap();
        assert!((last.0 - start).as_secs_f64() > 0.35);
    }

    #[test]
    fn delays_shift_the_response_and_lag_slows_it() {
        let base = EmulatorSpec { physics_rate: Some(1000.0), state_rate: 100.0, duration: 0.3, ..Default::default() };
        // 0.1 s of actuation delay: the state moves 0.1 s later, so it ends 0.1 lower.
        let (delayed, _, _) = run(&EmulatorSpec { actuation_delay: 0.1, ..base.clone() }, 1.0);
        assert!((delayed.final_state[0] - 0.2).abs() < 0.02, "{delayed:?}");
        // A lag τ = 0.1 s: x(T) = T − τ (1 − e^{−T/τ}).
        let (lagged, _, _) = run(&EmulatorSpec { actuator_lag: 0.1, ..base.clone() }, 1.0);
        let expected = 0.3 - 0.1 * (1.0 - (-3.0f64).exp());
        assert!((lagged.final_state[0] - expected).abs() < 0.02, "{lagged:?} vs {expected}");
        // A measurement delay of 0.05 s: the first state leaves 0.05 s after the start.
        let (_, sent, start) = run(&EmulatorSpec { measurement_delay: 0.05, ..base }, 1.0);
        let first = (sent[0].0 - start).as_secs_f64();
        assert!((0.045..0.1).contains(&first), "{first}");
    }

    #[test]
    fn noise_and_drops_follow_their_seeded_streams() {
        let spec = EmulatorSpec {
            physics_rate: Some(1000.0),
            state_rate: 200.0,
            duration: 0.5,
            sensor_noise: 0.1,
            drop_probability: 0.3,
            ..Default::default()
        };
        let (report, sent, _) = run(&spec, 0.0);
        let total = report.states_sent + report.states_dropped;
        let share = report.states_dropped as f64 / total as f64;
        assert!((0.15..0.45).contains(&share), "{report:?}");
        // With no command the state stays 0: what is sent is the noise alone.
        let values: Vec<f64> = sent.iter().map(|s| s.2[0]).collect();
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        let std = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64).sqrt();
        assert!(mean.abs() < 0.05 && (0.06..0.14).contains(&std), "mean {mean}, std {std}");
    }
}
