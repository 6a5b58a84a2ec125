//! The live control loop: a fixed-rate clock, the newest state each period, a solve on a worker thread with a
//! deadline, and the command filtered, limited and published, with the watchdog judging every state. Everything
//! each period did is kept in the returned [`LiveSession`], whatever stopped it.
//!
//! Timing. Period k starts at `t0 + k T`. Without delay compensation the state read at that tick is solved at once
//! and the command published as soon as the solve returns. With it (NEMPC on a learned model), the solve plans from
//! the model's prediction of the state one period ahead and its command is published at the next tick, when that
//! prediction is due: the command lands a fixed period after the measurement, and the solve has the whole period.
//! A solve that misses its deadline publishes the previous plan's next command instead, and the miss is counted;
//! the worker's late answer is dropped.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::{Duration, Instant};

use moldy_links::{sleep_until, unix_now, ControllerLink, LinkError, StateMsg};

use super::error::LiveError;
use crate::control::{ControlError, Reference};
use crate::plant::Robot;
use crate::spec::{ControlSpec, LiveSpec};

/// What the worker computes from one state.
pub struct Solution {
    pub command: Vec<f64>,
    /// The commands planned for the periods after this one (entry 0 is the one after `command`): what a missed
    /// deadline publishes.
    pub plan: Vec<Vec<f64>>,
}

/// A controller as the live loop drives it; built on the worker thread (libtorch tensors stay on it).
pub trait LiveController {
    fn name(&self) -> String;
    /// Plans from the model's prediction of the state one period ahead (the command lands then).
    fn compensates_delay(&self) -> bool;
    /// The command for control step `step` at reference time `t`, from the measured state and the command being
    /// applied now.
    fn solve(
        &mut self,
        step: usize,
        t: f64,
        measured: &[f64],
        applied: &[f64],
        reference: &Reference,
    ) -> Result<Solution, ControlError>;
}

/// Solves of the first state before the start, whose median is the loop's expected solve time.
const WARMUP_SOLVES: usize = 3;

/// Builds the controller on the worker thread.
pub type ControllerFactory = Box<dyn FnOnce() -> Result<Box<dyn LiveController>, ControlError> + Send>;

/// Why the loop stopped before its end: each sends the safe command first.
#[derive(Debug, Clone, PartialEq)]
pub enum StopReason {
    /// No fresh state for `periods` periods.
    Stale { seconds: f64, periods: usize },
    /// A state outside its declared bounds by more than the margin.
    OutOfBounds { state: String, value: f64, min: f64, max: f64 },
    /// A state message that does not fit the layout, or a link that went down.
    Link(String),
    /// The solver failed.
    Solver(String),
    /// Ctrl-C or SIGTERM.
    Interrupted,
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::Stale { seconds, periods } => {
                write!(f, "stale state: none fresh for {:.0} ms (the watchdog allows {periods} periods)", seconds * 1e3)
            }
            StopReason::OutOfBounds { state, value, min, max } => {
                write!(f, "state `{state}` = {value} is out of its bounds [{min}, {max}] (with the margin)")
            }
            StopReason::Link(m) => write!(f, "link: {m}"),
            StopReason::Solver(m) => write!(f, "solver: {m}"),
            StopReason::Interrupted => write!(f, "interrupted (Ctrl-C or SIGTERM)"),
        }
    }
}

/// One control period.
#[derive(Debug, Clone, PartialEq)]
pub struct Period {
    /// Seconds since control started: the tick.
    pub t: f64,
    /// The newest state at the tick, and the robot's stamp of it, s (its own clock).
    pub state: Vec<f64>,
    pub stamp: f64,
    /// Seconds from the state's arrival to the tick.
    pub age: f64,
    /// Desired values of the states of interest at `t`.
    pub reference: Vec<f64>,
    /// The command published in this period, and when, s after the tick.
    pub command: Vec<f64>,
    pub published_after: f64,
    /// Seconds from the arrival of the state the command was planned from to its publication.
    pub latency: f64,
    /// The solve of this period's state, s (NaN when none ran: the worker was still busy).
    pub solve: f64,
    /// Whether this period's solve met its deadline.
    pub on_time: bool,
}

/// A live trial as it ran.
#[derive(Debug, Clone)]
pub struct LiveSession {
    pub controller: String,
    pub link: String,
    pub period: f64,
    pub periods: Vec<Period>,
    /// Why it stopped early, at which period.
    pub stopped: Option<(usize, StopReason)>,
    /// Solves that missed their deadline.
    pub misses: usize,
    /// Unix time of the first control tick.
    pub started_unix: f64,
    /// The median solve time before the start, s.
    pub warmup_solve: f64,
}

/// The fixed parts of a live trial.
pub struct LiveTask<'a> {
    pub robot: &'a Robot,
    pub control: &'a ControlSpec,
    pub live: &'a LiveSpec,
    pub reference: &'a Reference,
    /// Periods of control (the holds come on top).
    pub steps: usize,
}

struct Request {
    step: usize,
    t: f64,
    measured: Vec<f64>,
    applied: Vec<f64>,
}

struct Reply {
    step: usize,
    seconds: f64,
    solution: Result<Solution, ControlError>,
}

/// The solver thread: builds the controller, then answers requests in order until the loop hangs up.
fn spawn_worker(
    factory: ControllerFactory,
    reference: Reference,
) -> Result<(Sender<Request>, Receiver<Reply>, String, bool), LiveError> {
    let (req_tx, req_rx) = mpsc::channel::<Request>();
    let (rep_tx, rep_rx) = mpsc::channel::<Reply>();
    let (ready_tx, ready_rx) = mpsc::channel::<Result<(String, bool), ControlError>>();
    std::thread::Builder::new()
        .name("moldy-live-solver".into())
        .spawn(move || {
            let mut controller = match factory() {
                Ok(c) => {
                    let _ = ready_tx.send(Ok((c.name(), c.compensates_delay())));
                    c
                }
                Err(e) => {
                    let _ = ready_tx.send(Err(e));
                    return;
                }
            };
            for r in req_rx {
                let start = Instant::now();
                let solution = controller.solve(r.step, r.t, &r.measured, &r.applied, &reference);
                let reply = Reply { step: r.step, seconds: start.elapsed().as_secs_f64(), solution };
                if rep_tx.send(reply).is_err() {
                    return;
                }
            }
        })
        .map_err(|e| LiveError::Worker(e.to_string()))?;
    let (name, compensates) = ready_rx
        .recv()
        .map_err(|_| LiveError::Worker("it ended while building the controller".into()))?
        .map_err(LiveError::Control)?;
    Ok((req_tx, rep_rx, name, compensates))
}

/// The watchdog's judgement of a state: outside the declared bounds by more than the margin, or not a number.
fn out_of_bounds(robot: &Robot, margin: f64, x: &[f64]) -> Option<StopReason> {
    let b = &robot.bounds;
    x.iter().enumerate().find_map(|(i, &v)| {
        let slack = margin * (b.x_max[i] - b.x_min[i]);
        (!(v >= b.x_min[i] - slack && v <= b.x_max[i] + slack)).then(|| StopReason::OutOfBounds {
            state: robot.states[i].name.clone(),
            value: v,
            min: b.x_min[i],
            max: b.x_max[i],
        })
    })
}

/// The command filter, rate limit and input bounds, applied to the controller's command `u` given the command
/// published last, `last`.
struct Shaper {
    blend: f64,
    max_step: Vec<f64>,
    u_min: Vec<f64>,
    u_max: Vec<f64>,
}

impl Shaper {
    fn new(robot: &Robot, control: &ControlSpec, live: &LiveSpec) -> Self {
        let period = control.period();
        let tau = control.command_filter;
        Self {
            blend: if tau > 0.0 { 1.0 - (-period / tau).exp() } else { 1.0 },
            max_step: live.rate_limit.iter().map(|r| r * period).collect(),
            u_min: robot.bounds.u_min.clone(),
            u_max: robot.bounds.u_max.clone(),
        }
    }

    fn shape(&self, u: &[f64], last: &[f64]) -> Vec<f64> {
        u.iter()
            .zip(last)
            .enumerate()
            .map(|(j, (&u, &last))| {
                // A non-finite command is never sent: the last one stays.
                let target = if u.is_finite() { u } else { last };
                let mut v = if self.blend < 1.0 { last + self.blend * (target - last) } else { target };
                if let Some(&step) = self.max_step.get(j) {
                    v = v.clamp(last - step, last + step);
                }
                v.clamp(self.u_min[j], self.u_max[j])
            })
            .collect()
    }
}

/// The watchdog's judgement of a state: why control must stop, if it must.
type Watchdog<'a> = dyn Fn(&StateMsg) -> Option<StopReason> + 'a;

/// `state` as read at `tick`: it arrived by the tick at the latest. A polled link (UDP) stamps a state when the loop
/// reads it, microseconds after the tick, though it came before; counted from the read, its age at the tick
/// `stale_periods` periods on is that many periods give or take the two reads' jitter, and whether the watchdog
/// stopped there or a period later was a coin toss.
fn read_at(mut state: StateMsg, tick: Instant) -> StateMsg {
    state.received = state.received.min(tick);
    state
}

/// Holds `command` for `seconds`, publishing it every period (the robot's own watchdog sees a live link), and
/// keeps the newest state that arrives meanwhile in `newest`. With a `watchdog` (the start's hold), the first
/// state it would stop control for ends the hold early and is returned.
fn hold(
    link: &mut dyn ControllerLink,
    command: &[f64],
    seconds: f64,
    period: f64,
    newest: &mut StateMsg,
    watchdog: Option<&Watchdog>,
) -> Option<StopReason> {
    let start = Instant::now();
    let ticks = (seconds / period).ceil() as usize;
    for k in 0..ticks.max(1) {
        let tick = start + Duration::from_secs_f64(k as f64 * period);
        sleep_until(tick);
        // The link may be what failed: holding goes on regardless, as far as the link lets it.
        let _ = link.send_command(unix_now(), command);
        match link.next_state(Duration::ZERO) {
            Ok(Some(s)) => *newest = read_at(s, tick),
            Ok(None) => {}
            Err(e) if watchdog.is_some() => return Some(StopReason::Link(e.to_string())),
            Err(_) => {}
        }
        if let Some(reason) = watchdog.and_then(|judge| judge(newest)) {
            return Some(reason);
        }
    }
    None
}

/// Waits for the first state, up to the connect timeout.
fn first_state(link: &mut dyn ControllerLink, timeout: f64) -> Result<StateMsg, LiveError> {
    let deadline = Instant::now() + Duration::from_secs_f64(timeout);
    loop {
        let now = Instant::now();
        if now >= deadline {
            return Err(LiveError::NoState { link: link.describe(), seconds: timeout });
        }
        match link.next_state((deadline - now).min(Duration::from_millis(50))) {
            Ok(Some(s)) => return Ok(s),
            Ok(None) => {}
            Err(e @ LinkError::Malformed { .. }) => return Err(LiveError::BadFirstState { reason: e.to_string() }),
            Err(e) => return Err(LiveError::Link(e)),
        }
    }
}

/// Runs one live trial: waits for the robot, holds the safe command for `hold_start`, controls for `task.steps`
/// periods (or until the watchdog, a link failure or a signal stops it: the safe command at once), then holds the
/// safe command for `hold_end`. `Err` only when nothing was commanded yet (no robot, an unusable first state, a
/// controller that cannot be built); otherwise the session, however it ended.
pub fn run_session(
    task: &LiveTask,
    link: &mut dyn ControllerLink,
    factory: ControllerFactory,
    interrupted: &dyn Fn() -> bool,
    warn: &dyn Fn(&str),
) -> Result<LiveSession, LiveError> {
    let (robot, control, live) = (task.robot, task.control, task.live);
    let period = control.period();
    let nx = robot.state_dim();
    let safe = live.safe_command(robot);
    let first = first_state(link, live.connect_timeout)?;
    if first.values.len() != nx {
        return Err(LiveError::BadFirstState {
            reason: format!("{} values, the robot declares {nx} states", first.values.len()),
        });
    }
    if let Some(reason) = out_of_bounds(robot, live.bounds_margin, &first.values) {
        return Err(LiveError::BadFirstState { reason: reason.to_string() });
    }
    let (requests, replies, name, compensates) = spawn_worker(factory, task.reference.clone())?;
    // Three solves of the first state before anything moves: the warm-up a cold solver needs, and the measured
    // solve time to warn on when the rate asks for more than the machine gives.
    let mut warmup = Vec::with_capacity(WARMUP_SOLVES);
    for _ in 0..WARMUP_SOLVES {
        let request = Request { step: 0, t: 0.0, measured: first.values.clone(), applied: safe.clone() };
        requests.send(request).map_err(|_| LiveError::Worker("it ended before the first solve".into()))?;
        let reply = replies.recv().map_err(|_| LiveError::Worker("it ended in the first solve".into()))?;
        reply.solution.map_err(LiveError::Control)?;
        warmup.push(reply.seconds);
    }
    warmup.sort_by(f64::total_cmp);
    let warmup_solve = warmup[WARMUP_SOLVES / 2];
    let budget = if compensates { period } else { 0.8 * period };
    if warmup_solve > budget {
        warn(&format!(
            "{name} solves in {:.1} ms, more than the {:.1} ms a period at {} Hz leaves it: expect deadline misses \
             (lower control.rate, the population or the horizon; `moldy bench nempc` measures the shapes)",
            warmup_solve * 1e3,
            budget * 1e3,
            control.rate
        ));
    }
    let mut newest = first;
    let stale_after = live.stale_periods as f64 * period;
    // The watchdog's rules hold from the start: a robot that misbehaves while the safe command is held is never
    // controlled. A state is stale from `stale_periods` periods after its arrival on: the first tick at or after
    // that sends the safe command.
    let judge = |s: &StateMsg| -> Option<StopReason> {
        let age = s.received.elapsed().as_secs_f64();
        if age >= stale_after {
            return Some(StopReason::Stale { seconds: age, periods: live.stale_periods });
        }
        out_of_bounds(robot, live.bounds_margin, &s.values)
    };
    let at_start = hold(link, &safe, live.hold_start, period, &mut newest, Some(&judge));

    let shaper = Shaper::new(robot, control, live);
    let mut session = LiveSession {
        controller: name,
        link: link.describe(),
        period,
        periods: Vec::with_capacity(task.steps + 1),
        stopped: None,
        misses: 0,
        started_unix: unix_now(),
        warmup_solve,
    };
    if let Some(reason) = at_start {
        session.stopped = Some((0, reason));
    }
    // The command being applied, the one published at the next tick (delay compensation), the fallback plan and
    // the period its first entry is for, and whether the worker is still on an old request.
    let mut applied = safe.clone();
    let mut pending: Option<(Vec<f64>, Instant)> = None;
    let (mut plan, mut plan_from): (Vec<Vec<f64>>, usize) = (Vec::new(), 0);
    let mut busy = false;
    let t0 = Instant::now();
    let tick = |k: usize| t0 + Duration::from_secs_f64(k as f64 * period);
    for k in 0..=task.steps {
        sleep_until(tick(k));
        let now = Instant::now();
        let mut row = Period {
            t: k as f64 * period,
            state: Vec::new(),
            stamp: f64::NAN,
            age: f64::NAN,
            reference: task.reference.at(k as f64 * period),
            command: applied.clone(),
            published_after: f64::NAN,
            latency: f64::NAN,
            solve: f64::NAN,
            on_time: false,
        };
        // The command solved in the last period lands now.
        if let Some((command, planned_from)) = pending.take() {
            if let Err(e) = link.send_command(unix_now(), &command) {
                session.stopped = Some((k, StopReason::Link(e.to_string())));
            }
            let sent = Instant::now();
            row.published_after = (sent - now).as_secs_f64();
            row.latency = (sent - planned_from).as_secs_f64();
            row.command = command.clone();
            applied = command;
        }
        let fresh = match link.next_state(Duration::ZERO) {
            Ok(s) => s,
            Err(e) => {
                session.stopped.get_or_insert((k, StopReason::Link(e.to_string())));
                None
            }
        };
        if let Some(s) = fresh {
            newest = read_at(s, tick(k));
        }
        row.state.clone_from(&newest.values);
        row.stamp = newest.stamp;
        row.age = now.saturating_duration_since(newest.received).as_secs_f64();
        if session.stopped.is_none() {
            let reason = if interrupted() { Some(StopReason::Interrupted) } else { judge(&newest) };
            if let Some(reason) = reason {
                session.stopped = Some((k, reason));
            }
        }
        if session.stopped.is_some() || k == task.steps {
            session.periods.push(row);
            break;
        }

        // Solve this period's state.
        let deadline = if compensates { tick(k + 1) - Duration::from_micros(500) } else { tick(k + 1) };
        if !busy {
            let request = Request { step: k, t: row.t, measured: newest.values.clone(), applied: applied.clone() };
            if requests.send(request).is_err() {
                session.stopped = Some((k, StopReason::Solver("the solver thread ended".into())));
                session.periods.push(row);
                break;
            }
            busy = true;
        }
        let mut answer = None;
        while busy {
            match replies.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
                Ok(reply) => {
                    busy = false;
                    // An answer to an older request came too late: dropped.
                    if reply.step == k {
                        answer = Some(reply);
                    }
                }
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => {
                    session.stopped = Some((k, StopReason::Solver("the solver thread ended".into())));
                    break;
                }
            }
        }
        let command = match answer {
            Some(reply) => {
                row.solve = reply.seconds;
                match reply.solution {
                    Ok(solution) => {
                        row.on_time = true;
                        plan = solution.plan;
                        plan_from = k + 1;
                        solution.command
                    }
                    Err(e) => {
                        session.stopped = Some((k, StopReason::Solver(e.to_string())));
                        applied.clone()
                    }
                }
            }
            None => {
                session.misses += 1;
                // The previous plan's command for this period, else the one being applied.
                k.checked_sub(plan_from).and_then(|i| plan.get(i)).cloned().unwrap_or_else(|| applied.clone())
            }
        };
        if session.stopped.is_some() {
            session.periods.push(row);
            break;
        }
        let command = shaper.shape(&command, &applied);
        if compensates {
            pending = Some((command, newest.received));
        } else {
            if let Err(e) = link.send_command(unix_now(), &command) {
                session.stopped = Some((k, StopReason::Link(e.to_string())));
            }
            let sent = Instant::now();
            row.published_after = (sent - now).as_secs_f64();
            row.latency = (sent - newest.received).as_secs_f64();
            row.command = command.clone();
            applied = command;
        }
        session.periods.push(row);
    }
    // Safe at once, then held.
    let _ = link.send_command(unix_now(), &safe);
    drop(requests);
    hold(link, &safe, live.hold_end, period, &mut newest, None);
    Ok(session)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{Bounds, SignalInfo};

    fn robot() -> Robot {
        let info = |n: &str| SignalInfo { name: n.into(), unit: "rad".into() };
        Robot {
            name: "test".into(),
            states: vec![info("a"), info("b")],
            inputs: vec![info("u")],
            bounds: Bounds { x_min: vec![-1.0, 0.0], x_max: vec![1.0, 10.0], u_min: vec![-2.0], u_max: vec![2.0] },
            wraps: vec![false, false],
            interest: vec![0],
        }
    }

    use moldy_links::udp::{UdpController, UdpRobot};
    use moldy_links::RobotLink;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

    /// command = −measured a; every fourth step (3, 7, …) first sleeps `sleep` (a slow solve misses its deadline).
    struct Echo {
        sleep: Duration,
        compensate: bool,
    }

    impl LiveController for Echo {
        fn name(&self) -> String {
            "echo".into()
        }
        fn compensates_delay(&self) -> bool {
            self.compensate
        }
        fn solve(
            &mut self,
            step: usize,
            _: f64,
            x: &[f64],
            _: &[f64],
            _: &Reference,
        ) -> Result<Solution, ControlError> {
            if step % 4 == 3 {
                std::thread::sleep(self.sleep);
            }
            Ok(Solution { command: vec![-x[0]], plan: vec![vec![0.5], vec![0.5]] })
        }
    }

    fn echo(sleep_ms: u64, compensate: bool) -> ControllerFactory {
        Box::new(move || {
            Ok(Box::new(Echo { sleep: Duration::from_millis(sleep_ms), compensate }) as Box<dyn LiveController>)
        })
    }

    /// A robot on loopback: sends `state(k)` every 10 ms for `count` states (None: stays silent that tick), and
    /// keeps every command it receives.
    struct StandIn {
        commands: Arc<Mutex<Vec<f64>>>,
        done: Arc<AtomicBool>,
        thread: Option<std::thread::JoinHandle<()>>,
    }

    impl StandIn {
        fn start(controller: std::net::SocketAddr, count: usize, state: fn(usize) -> Option<Vec<f64>>) -> Self {
            let mut robot = UdpRobot::bind("127.0.0.1:0".parse().unwrap(), controller, 1).unwrap();
            let commands = Arc::new(Mutex::new(Vec::new()));
            let done = Arc::new(AtomicBool::new(false));
            let (c, d) = (commands.clone(), done.clone());
            let thread = std::thread::spawn(move || {
                let start = Instant::now();
                // Bounded: `count` states, then up to 3 s more of listening.
                for k in 0..count + 300 {
                    sleep_until(start + Duration::from_millis(10 * k as u64));
                    if k < count {
                        if let Some(x) = state(k) {
                            robot.send_state(k as f64, &x).unwrap();
                        }
                    }
                    while let Ok(Some(cmd)) = robot.latest_command() {
                        c.lock().unwrap().push(cmd.values[0]);
                    }
                    if d.load(Ordering::SeqCst) {
                        break;
                    }
                }
            });
            Self { commands, done, thread: Some(thread) }
        }

        fn stop(mut self) -> Vec<f64> {
            std::thread::sleep(Duration::from_millis(50));
            self.done.store(true, Ordering::SeqCst);
            self.thread.take().unwrap().join().unwrap();
            let c = self.commands.lock().unwrap().clone();
            c
        }
    }

    fn spec(rate: f64) -> (ControlSpec, LiveSpec) {
        let control = ControlSpec { rate, ..Default::default() };
        let live = LiveSpec {
            connect_timeout: 1.0,
            hold_start: 0.2,
            hold_end: 0.05,
            safe_command: vec![1.5],
            ..Default::default()
        };
        (control, live)
    }

    fn reference() -> Reference {
        let r = robot();
        let spec =
            crate::spec::ReferenceSpec::Steps(crate::spec::StepsReference { points: vec![vec![0.0]], hold: 1.0 });
        Reference::new(&spec, &r, &[0], std::path::Path::new(".")).unwrap()
    }

    fn session(
        rate: f64,
        steps: usize,
        count: usize,
        state: fn(usize) -> Option<Vec<f64>>,
        factory: ControllerFactory,
        live_edit: fn(&mut LiveSpec),
    ) -> (LiveSession, Vec<f64>) {
        let r = robot();
        let (control, mut live) = spec(rate);
        live_edit(&mut live);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let robot_side = StandIn::start(link.local_addr(), count, state);
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps };
        let s = run_session(&task, &mut link, factory, &|| false, &|_| {}).unwrap();
        (s, robot_side.stop())
    }

    #[test]
    fn a_lost_link_sends_the_safe_command_and_stops() {
        // 30 states (0.3 s), then silence; control would run 2 s at 50 Hz.
        let (s, commands) = session(50.0, 100, 30, |_| Some(vec![0.2, 5.0]), echo(0, false), |_| {});
        let (k, reason) = s.stopped.clone().expect("the watchdog stops it");
        assert!(matches!(reason, StopReason::Stale { periods: 3, .. }), "{reason}");
        assert!(k < 40, "stopped within a few periods of the silence, at {k}");
        assert_eq!(commands.last(), Some(&1.5), "the safe command last: {commands:?}");
        // While states came, the command answered them (−0.2).
        assert!(commands.iter().any(|&c| (c + 0.2).abs() < 1e-12), "{commands:?}");
    }

    #[test]
    fn an_out_of_bounds_state_sends_the_safe_command_and_stops() {
        let (s, commands) =
            session(50.0, 100, 200, |k| Some(vec![if k < 20 { 0.0 } else { 3.0 }, 5.0]), echo(0, false), |_| {});
        match s.stopped.clone() {
            Some((_, StopReason::OutOfBounds { state, value, .. })) => assert_eq!((state.as_str(), value), ("a", 3.0)),
            other => panic!("{other:?}"),
        }
        assert_eq!(commands.last(), Some(&1.5), "{commands:?}");
        assert!(!commands.contains(&-3.0), "no command was planned from the bad state");
    }

    #[test]
    fn a_state_of_the_wrong_length_stops_with_the_link_naming_it() {
        let (s, commands) =
            session(50.0, 100, 200, |k| Some(if k < 20 { vec![0.1, 5.0] } else { vec![0.1] }), echo(0, false), |_| {});
        match s.stopped.clone() {
            Some((_, StopReason::Link(m))) => assert!(m.contains("carries 1 values, the spec declares 2"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(commands.last(), Some(&1.5));
    }

    #[test]
    fn a_robot_that_misbehaves_while_the_start_holds_is_never_controlled() {
        // In bounds at first, out of them 50 ms later, inside the 200 ms hold.
        let (s, commands) =
            session(50.0, 100, 200, |k| Some(vec![if k < 5 { 0.0 } else { 3.0 }, 5.0]), echo(0, false), |_| {});
        assert!(matches!(s.stopped, Some((0, StopReason::OutOfBounds { .. }))), "{:?}", s.stopped);
        assert!(!commands.is_empty() && commands.iter().all(|&c| c == 1.5), "only the safe command: {commands:?}");
    }

    #[test]
    fn a_first_state_out_of_bounds_is_refused_before_any_command() {
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let robot_side = StandIn::start(link.local_addr(), 50, |_| Some(vec![9.0, 5.0]));
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 10 };
        let err = run_session(&task, &mut link, echo(0, false), &|| false, &|_| {}).unwrap_err();
        assert!(matches!(err, LiveError::BadFirstState { .. }), "{err}");
        assert!(robot_side.stop().is_empty(), "nothing was commanded");
    }

    #[test]
    fn no_robot_is_an_error_within_the_connect_timeout() {
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 10 };
        let start = Instant::now();
        let err = run_session(&task, &mut link, echo(0, false), &|| false, &|_| {}).unwrap_err();
        assert!(matches!(err, LiveError::NoState { .. }), "{err}");
        assert!(start.elapsed() < Duration::from_secs(2), "{:?}", start.elapsed());
    }

    #[test]
    fn a_signal_sends_the_safe_command_and_stops() {
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let robot_side = StandIn::start(link.local_addr(), 300, |_| Some(vec![0.2, 5.0]));
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 500 };
        let start = Instant::now();
        let s =
            run_session(&task, &mut link, echo(0, false), &|| start.elapsed() > Duration::from_millis(300), &|_| {})
                .unwrap();
        assert!(matches!(s.stopped, Some((_, StopReason::Interrupted))), "{:?}", s.stopped);
        assert!(s.periods.len() < 30, "{}", s.periods.len());
        assert_eq!(robot_side.stop().last(), Some(&1.5));
    }

    #[test]
    fn a_missed_deadline_publishes_the_plan_and_is_counted() {
        // Every fourth solve takes 30 ms at 50 Hz (20 ms periods): it misses, and so does the period after it,
        // whose tick finds the solver still busy.
        let (s, commands) = session(50.0, 20, 300, |_| Some(vec![0.2, 5.0]), echo(30, false), |_| {});
        assert!(s.stopped.is_none(), "{:?}", s.stopped);
        assert!((8..=12).contains(&s.misses), "{}", s.misses);
        let solved = s.periods.iter().filter(|p| p.on_time).count();
        assert_eq!(solved + s.misses, 20, "every period either solved on time or missed");
        // The fallback is the plan's next command (0.5), never an unfinished solve's.
        assert!(commands.contains(&0.5), "{commands:?}");
        let missed: Vec<f64> = s.periods[..20].iter().filter(|p| !p.on_time).map(|p| p.command[0]).collect();
        assert!(missed.iter().all(|&c| c == 0.5), "{missed:?}");
    }

    #[test]
    fn a_rate_the_solver_cannot_meet_is_warned_of_before_the_start() {
        struct Sleepy;
        impl LiveController for Sleepy {
            fn name(&self) -> String {
                "sleepy".into()
            }
            fn compensates_delay(&self) -> bool {
                false
            }
            fn solve(
                &mut self,
                _: usize,
                _: f64,
                _: &[f64],
                _: &[f64],
                _: &Reference,
            ) -> Result<Solution, ControlError> {
                std::thread::sleep(Duration::from_millis(25));
                Ok(Solution { command: vec![0.0], plan: Vec::new() })
            }
        }
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let robot_side = StandIn::start(link.local_addr(), 100, |_| Some(vec![0.2, 5.0]));
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 5 };
        let warnings = Mutex::new(Vec::new());
        let factory: ControllerFactory = Box::new(|| Ok(Box::new(Sleepy) as Box<dyn LiveController>));
        let s = run_session(&task, &mut link, factory, &|| false, &|m| warnings.lock().unwrap().push(m.to_string()));
        let s = s.unwrap();
        robot_side.stop();
        assert!(s.warmup_solve >= 0.025, "{}", s.warmup_solve);
        let w = warnings.lock().unwrap();
        assert_eq!(w.len(), 1, "{w:?}");
        assert!(w[0].contains("more than the 16.0 ms a period at 50 Hz leaves it"), "{}", w[0]);
        // The echo solves in microseconds: no warning.
        let (fast, _) = session(50.0, 5, 100, |_| Some(vec![0.2, 5.0]), echo(0, false), |_| {});
        assert!(fast.warmup_solve < 0.016);
    }

    #[test]
    fn with_delay_compensation_the_command_lands_one_period_after_its_state() {
        let (s, _) = session(50.0, 20, 300, |_| Some(vec![0.2, 5.0]), echo(2, true), |_| {});
        assert!(s.stopped.is_none() && s.misses == 0, "{:?} {}", s.stopped, s.misses);
        // Period 0 publishes nothing new; from period 1 on each publishes the command solved one period before,
        // at its tick, so latency is about one period.
        let p = &s.periods[5];
        assert_eq!(p.command, [-0.2]);
        assert!(p.published_after < 0.005, "published at the tick: {}", p.published_after);
        assert!((0.015..0.035).contains(&p.latency), "about one 20 ms period: {}", p.latency);
    }

    #[test]
    fn the_rate_limit_bounds_each_step() {
        let (s, _) = session(50.0, 20, 300, |_| Some(vec![-0.9, 5.0]), echo(0, false), |l| l.rate_limit = vec![5.0]);
        // From the safe 1.5 towards 0.9 at 5 per second: 0.1 per 20 ms period.
        let c: Vec<f64> = s.periods.iter().take(4).map(|p| p.command[0]).collect();
        for (i, v) in c.iter().enumerate() {
            assert!((v - (1.5 - 0.1 * (i + 1) as f64)).abs() < 1e-9, "{c:?}");
        }
    }

    #[test]
    fn the_readmes_python_robot_talks_to_the_loop() {
        // docs/udp_robot.py, as the README shows it: a robot at rest that prints every command it applies.
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/docs/udp_robot.py");
        let free = || std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let (moldy_port, robot_port) = (free(), free());
        let listen = format!("127.0.0.1:{moldy_port}").parse().unwrap();
        let robot_addr = format!("127.0.0.1:{robot_port}").parse().unwrap();
        let mut link = UdpController::bind(listen, Some(robot_addr), 2).unwrap();
        let child = std::process::Command::new("python3")
            .args([script, &moldy_port.to_string(), &robot_port.to_string(), "2.5"])
            .stdout(std::process::Stdio::piped())
            .spawn();
        let Ok(child) = child else {
            let reason = "python3 is not on PATH";
            assert!(std::env::var_os("CI").is_none(), "{reason}");
            moldy_kernels::isa::testing::skipped(
                "live::session::tests::the_readmes_python_robot_talks_to_the_loop",
                reason,
            );
            return;
        };
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 25 };
        let s = run_session(&task, &mut link, echo(0, false), &|| false, &|_| {});
        let out = child.wait_with_output().unwrap();
        let s = s.unwrap();
        assert!(s.stopped.is_none(), "{:?}", s.stopped);
        let lines: Vec<String> = String::from_utf8_lossy(&out.stdout).lines().map(str::to_string).collect();
        // The safe command while holding, the echo's −0 while controlling the robot at rest, the safe one last.
        assert_eq!(lines.first().map(String::as_str), Some("1.5"), "{lines:?}");
        assert!(lines.iter().any(|l| l == "-0"), "{lines:?}");
        assert_eq!(lines.last().map(String::as_str), Some("1.5"), "{lines:?}");
    }

    /// A robot written from the datagram table alone, on its own loopback socket: it streams the state [0.2, 5]
    /// every 10 ms until `controlled` of the controller's commands (any but the safe 1.5) have arrived, sends its
    /// last state `phase` after the last of them (a command arrives just after its tick), then falls silent and
    /// timestamps every command that arrives, up to the safe one. Bounded: 5 s, and 100 000 rounds of one send or
    /// one receive. When the last state left, and each command after it with its arrival.
    fn stream_then_fall_silent(
        socket: std::net::UdpSocket,
        moldy: std::net::SocketAddr,
        controlled: usize,
        phase: Duration,
    ) -> (Option<Instant>, Vec<(Instant, f64)>) {
        let state = |seq: u64| {
            let mut d = b"MLDY".to_vec();
            d.extend([1, 1, 2, 0]);
            d.extend(seq.to_le_bytes());
            d.extend(0.0f64.to_le_bytes());
            d.extend(0.2f64.to_le_bytes());
            d.extend(5.0f64.to_le_bytes());
            d
        };
        let command = |d: &[u8]| {
            (d.len() == 32 && &d[..6] == b"MLDY\x01\x02" && d[6..8] == [1, 0])
                .then(|| f64::from_le_bytes(d[24..32].try_into().unwrap()))
        };
        let start = Instant::now();
        let (mut next, mut seq, mut seen) = (start, 0u64, 0usize);
        let (mut last_due, mut last): (Option<Instant>, Option<Instant>) = (None, None);
        let mut after = Vec::new();
        let mut buf = [0u8; 256];
        for _ in 0..100_000 {
            let now = Instant::now();
            if now > start + Duration::from_secs(5) {
                break;
            }
            let due = last_due.map_or(next, |t| t.min(next));
            if last.is_none() && now >= due {
                seq += 1;
                let sent = Instant::now();
                // Refused while moldy is not yet listening: the robot streams regardless.
                let _ = socket.send_to(&state(seq), moldy);
                if last_due.is_some_and(|t| sent >= t) {
                    last = Some(sent);
                }
                next += Duration::from_millis(10);
                continue;
            }
            let wait = if last.is_none() { due - now } else { Duration::from_millis(20) };
            socket.set_read_timeout(Some(wait.max(Duration::from_micros(100)))).unwrap();
            let Ok(n) = socket.recv(&mut buf) else { continue };
            let arrived = Instant::now();
            let Some(u) = command(&buf[..n]) else { continue };
            if last.is_some() {
                after.push((arrived, u));
                if u == 1.5 {
                    break;
                }
            } else if u != 1.5 {
                seen += 1;
                if seen == controlled {
                    last_due = Some(arrived + phase);
                }
            }
        }
        (last, after)
    }

    #[test]
    fn the_safe_command_reaches_a_silent_robot_within_stale_periods_of_its_last_state() {
        // A robot streaming at 100 Hz falls silent under a 25 Hz loop with `stale_periods: 3`. The safe command
        // must leave at the first tick at or after the last state's arrival plus 3 periods: the robot, timing it
        // from its side of the link, sees the controller's commands of the 3 ticks after its silence, then the safe
        // one. Tried at three phases of the silence within the loop's period.
        let (period, stale) = (0.04, 3);
        for phase_ms in [10, 20, 30] {
            let r = robot();
            let (control, mut live) = spec(25.0);
            live.stale_periods = stale;
            let reference = reference();
            let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
            let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let moldy = link.local_addr();
            let phase = Duration::from_millis(phase_ms);
            let robot_side = std::thread::spawn(move || stream_then_fall_silent(socket, moldy, 5, phase));
            let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 100 };
            let s = run_session(&task, &mut link, echo(0, false), &|| false, &|_| {}).unwrap();
            let (last, after) = robot_side.join().unwrap();
            assert!(matches!(s.stopped, Some((_, StopReason::Stale { periods: 3, .. }))), "{:?}", s.stopped);
            let last = last.expect("the robot fell silent");
            let safe = after.last().filter(|(_, u)| *u == 1.5).expect("the safe command arrived").0;
            let latency = (safe - last).as_secs_f64();
            let lo = (stale - 1) as f64 * period;
            let hi = stale as f64 * period + period + 0.010;
            assert!(lo < latency && latency <= hi, "phase {phase_ms} ms: the safe command after {latency} s");
            let controller: Vec<f64> = after[..after.len() - 1].iter().map(|(_, u)| *u).collect();
            assert_eq!(
                controller, [-0.2; 3],
                "phase {phase_ms} ms: the commands after the silence, before the safe one"
            );
        }
    }

    #[test]
    fn the_watchdog_allows_the_margin_and_not_more() {
        let r = robot();
        assert_eq!(out_of_bounds(&r, 0.1, &[1.19, 5.0]), None, "0.19 past max is inside 10% of the range 2");
        match out_of_bounds(&r, 0.1, &[1.21, 5.0]) {
            Some(StopReason::OutOfBounds { state, value, .. }) => assert_eq!((state.as_str(), value), ("a", 1.21)),
            other => panic!("{other:?}"),
        }
        assert!(out_of_bounds(&r, 0.0, &[0.0, f64::NAN]).is_some(), "NaN is never inside");
        assert!(out_of_bounds(&r, 0.0, &[0.0, -0.01]).is_some());
    }

    #[test]
    fn the_shaper_filters_then_limits_then_clamps() {
        let r = robot();
        let control = ControlSpec { rate: 10.0, command_filter: 0.1, ..Default::default() };
        let live = LiveSpec::default();
        let s = Shaper::new(&r, &control, &live);
        // τ = T: the filter moves 1 − e^{-1} of the way.
        let v = s.shape(&[1.0], &[0.0]);
        assert!((v[0] - (1.0 - (-1.0f64).exp())).abs() < 1e-12, "{v:?}");
        let live = LiveSpec { rate_limit: vec![1.0], ..Default::default() };
        let s = Shaper::new(&r, &ControlSpec { rate: 10.0, ..Default::default() }, &live);
        assert_eq!(s.shape(&[5.0], &[0.0]), [0.1], "1 per second at 10 Hz: 0.1 per period");
        assert_eq!(s.shape(&[f64::NAN], &[0.3]), [0.3], "a NaN command keeps the last one");
        let s = Shaper::new(&r, &ControlSpec { rate: 10.0, ..Default::default() }, &LiveSpec::default());
        assert_eq!(s.shape(&[5.0], &[0.0]), [2.0], "the input bounds");
    }
}
