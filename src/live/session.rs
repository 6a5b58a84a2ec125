//! A live trial from end to end: wait for the robot's first state and check it, warm the solver up, hold the safe
//! command while the watchdog already judges, run the control loop (`period`), then send the safe command and hold
//! it. Everything each period did is kept in the returned [`LiveSession`], whatever stopped it.

use std::ops::ControlFlow::{self, Break, Continue};
use std::time::{Duration, Instant};

use moldy_links::{sleep_until, unix_now, ControllerLink, LinkError, StateMsg};

use super::error::LiveError;
use super::period::{publish, read_at, Clock, ControlLoop, Parts, Period};
use super::shaper::Shaper;
use super::stop::StopReason;
use super::watchdog::{out_of_bounds, Watchdog};
use super::worker::{ControllerFactory, Solver};
use crate::control::Reference;
use crate::plant::Robot;
use crate::spec::{ControlSpec, LiveSpec};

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
    let safe = live.safe_command(robot);
    let first = usable_first_state(link, robot, live)?;
    let mut solver = Solver::spawn(factory, task.reference.clone())?;
    let warmup_solve = solver.warm_up(&first.values, &safe)?;
    warn_if_slow(&solver, warmup_solve, control, warn);
    // The watchdog's rules hold from the start: a robot that misbehaves while the safe command is held is never
    // controlled.
    let watchdog = Watchdog::new(robot, live, period);
    let mut newest = first;
    let at_start = hold(link, &safe, live.hold_start, period, &mut newest, Some(&watchdog));

    let (controller, link_name, started_unix) = (solver.name.clone(), link.describe(), unix_now());
    let parts = Parts {
        link: &mut *link,
        solver: &mut solver,
        watchdog: &watchdog,
        shaper: Shaper::new(robot, control, live),
        reference: task.reference,
        interrupted,
    };
    let mut periods = ControlLoop::new(parts, Clock::start(period), newest, safe.clone(), task.steps + 1);
    if let Break(reason) = at_start {
        periods.stop_at_start(reason);
    }
    let stopped = periods.run(task.steps);
    let (periods, misses, mut newest) = periods.finish();

    // Safe at once, then held.
    let _ = publish(link, &safe);
    drop(solver);
    let _ = hold(link, &safe, live.hold_end, period, &mut newest, None);
    Ok(LiveSession { controller, link: link_name, period, periods, stopped, misses, started_unix, warmup_solve })
}

/// Warns when the solver's warm-up took more of a period than the loop leaves it: all of it with delay
/// compensation (the command is published at the next tick), else 80 % (the command goes out after the solve).
fn warn_if_slow(solver: &Solver, seconds: f64, control: &ControlSpec, warn: &dyn Fn(&str)) {
    let period = control.period();
    let budget = if solver.compensates_delay { period } else { 0.8 * period };
    if seconds > budget {
        warn(&format!(
            "{} solves in {:.1} ms, more than the {:.1} ms a period at {} Hz leaves it: expect deadline misses \
             (lower control.rate, the population or the horizon; `moldy bench nempc` measures the shapes)",
            solver.name,
            seconds * 1e3,
            budget * 1e3,
            control.rate
        ));
    }
}

/// Holds `command` for `seconds`, publishing it every period (the robot's own watchdog sees a live link), and
/// keeps the newest state that arrives meanwhile in `newest`. With a `watchdog` (the start's hold), the first
/// state it would stop control for, or a link that fails, ends the hold early.
fn hold(
    link: &mut dyn ControllerLink,
    command: &[f64],
    seconds: f64,
    period: f64,
    newest: &mut StateMsg,
    watchdog: Option<&Watchdog>,
) -> ControlFlow<StopReason> {
    let clock = Clock::start(period);
    let ticks = (seconds / period).ceil() as usize;
    for k in 0..ticks.max(1) {
        let tick = clock.tick(k);
        sleep_until(tick);
        // The link may be what failed: holding goes on regardless, as far as the link lets it.
        let _ = publish(link, command);
        match link.next_state(Duration::ZERO) {
            Ok(Some(s)) => *newest = read_at(s, tick),
            Ok(None) => {}
            Err(e) if watchdog.is_some() => return Break(StopReason::Link(e.to_string())),
            Err(_) => {}
        }
        if let Some(watchdog) = watchdog {
            watchdog.judge(newest, Instant::now())?;
        }
    }
    Continue(())
}

/// The first state, up to the connect timeout, checked: as many values as the robot declares states, and inside
/// their bounds (nothing is commanded otherwise).
fn usable_first_state(link: &mut dyn ControllerLink, robot: &Robot, live: &LiveSpec) -> Result<StateMsg, LiveError> {
    let first = first_state(link, live.connect_timeout)?;
    let nx = robot.state_dim();
    if first.values.len() != nx {
        return Err(LiveError::BadFirstState {
            reason: format!("{} values, the robot declares {nx} states", first.values.len()),
        });
    }
    if let Some(reason) = out_of_bounds(robot, live.bounds_margin, &first.values) {
        return Err(LiveError::BadFirstState { reason: reason.to_string() });
    }
    Ok(first)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::{ControlError, Controller};
    use crate::live::testing::{echo, reference, robot, spec, FakeLink, Read};
    use crate::live::worker::LiveController;
    use moldy_links::udp::{UdpController, UdpRobot};
    use moldy_links::RobotLink;
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::{Arc, Mutex};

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
        impl Controller for Sleepy {
            fn name(&self) -> String {
                "sleepy".into()
            }
            fn trials(&self) -> usize {
                1
            }
            fn act(&mut self, _: usize, _: f64, _: &[f64], _: &[f64], _: &Reference) -> Result<Vec<f64>, ControlError> {
                std::thread::sleep(Duration::from_millis(25));
                Ok(vec![0.0])
            }
        }
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let mut link = UdpController::bind("127.0.0.1:0".parse().unwrap(), None, 2).unwrap();
        let robot_side = StandIn::start(link.local_addr(), 100, |_| Some(vec![0.2, 5.0]));
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps: 5 };
        let warnings = Mutex::new(Vec::new());
        let factory: ControllerFactory =
            Box::new(|| Ok(LiveController { controller: Box::new(Sleepy), compensates_delay: false }));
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

    /// `run_session` over a fake link at 20 Hz, no hold at the start or the end beyond their one tick.
    fn fake_session(link: &mut FakeLink, steps: usize) -> LiveSession {
        let r = robot();
        let (control, mut live) = spec(20.0);
        (live.hold_start, live.hold_end) = (0.0, 0.0);
        let reference = reference();
        let task = LiveTask { robot: &r, control: &control, live: &live, reference: &reference, steps };
        run_session(&task, link, echo(0, false), &|| false, &|_| {}).unwrap()
    }

    #[test]
    fn a_link_lost_while_controlling_gets_the_safe_command_and_the_session_says_why() {
        // Reads: the first state, the start's hold, periods 0 and 1, then the loss in period 2.
        let state = || Read::State(vec![0.2, 5.0]);
        let mut link = FakeLink::new([state(), state(), state(), state(), Read::Lost]);
        let s = fake_session(&mut link, 10);
        assert_eq!(s.stopped, Some((2, StopReason::Link("link lost (fake): unplugged".into()))));
        assert_eq!(s.periods.len(), 3);
        assert_eq!(s.periods[2].state, [0.2, 5.0], "the last state read");
        // The start's hold, periods 0 and 1, then the safe command at once and the end's hold.
        let sent: Vec<f64> = link.sent.iter().map(|c| c[0]).collect();
        assert_eq!(sent.len(), 5, "{sent:?}");
        assert_eq!((sent[0], sent[3], sent[4]), (1.5, 1.5, 1.5), "{sent:?}");
    }

    #[test]
    fn a_publication_the_link_refuses_stops_control_after_the_next_state_is_recorded() {
        let script = [0.2, 0.2, 0.2, 0.3].map(|a| Read::State(vec![a, 5.0]));
        let mut link = FakeLink::new(script);
        // Send 0 is the start's hold; send 1 is period 0's command.
        link.refuse = vec![1];
        let s = fake_session(&mut link, 10);
        assert_eq!(s.stopped, Some((0, StopReason::Link("link lost (fake): refused".into()))));
        assert_eq!(s.periods.len(), 2);
        assert_eq!(s.periods[1].state, [0.3, 5.0]);
        let sent: Vec<f64> = link.sent.iter().map(|c| c[0]).collect();
        assert_eq!((sent.len(), sent[2], sent[3]), (4, 1.5, 1.5), "{sent:?}");
    }
}
