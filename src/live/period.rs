//! One control period as a small state machine. At its tick a period publishes what the period before solved (with
//! delay compensation), reads the newest state, judges it (a link failure, a signal, the watchdog), asks the solver
//! for its command and awaits it up to the deadline, falls back to the plan when the answer is late, shapes the
//! command and publishes it (or keeps it for the next tick). Each step returns whether control goes on or why it
//! stops (`ControlFlow<StopReason>`); whatever stops a period, its record keeps what it did, the state read
//! included, and every command leaves through one function, `publish`, the safe one too.
//!
//! Timing. Period k starts at `t0 + k T`. Without delay compensation the state read at that tick is solved at once
//! and the command published as soon as the solve returns. With it (NEMPC on a learned model), the solve plans from
//! the model's prediction of the state one period ahead and its command is published at the next tick, when that
//! prediction is due: the command lands a fixed period after the measurement, and the solve has the whole period.
//! A solve that misses its deadline publishes the previous plan's next command instead, and the miss is counted;
//! the worker's late answer is dropped.

use std::ops::ControlFlow::{self, Break, Continue};
use std::time::{Duration, Instant};

use moldy_links::{sleep_until, unix_now, ControllerLink, LinkError, StateMsg};

use super::shaper::Shaper;
use super::stop::StopReason;
use super::watchdog::Watchdog;
use super::worker::{Awaited, Solver};
use crate::control::Reference;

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

/// Publishes `command` stamped with the Unix time: the one place a command leaves for the robot, whether a
/// controller's, a held one or the safe one. When it left, and whether the link took it.
pub(super) fn publish(link: &mut dyn ControllerLink, command: &[f64]) -> (Instant, Result<(), LinkError>) {
    let taken = link.send_command(unix_now(), command);
    (Instant::now(), taken)
}

/// `state` as read at `tick`: it arrived by the tick at the latest. A polled link (UDP) stamps a state when the loop
/// reads it, microseconds after the tick, though it came before; counted from the read, its age at the tick
/// `stale_periods` periods on is that many periods give or take the two reads' jitter, and whether the watchdog
/// stopped there or a period later was a coin toss.
pub(super) fn read_at(mut state: StateMsg, tick: Instant) -> StateMsg {
    state.received = state.received.min(tick);
    state
}

/// The ticks of a fixed-rate loop.
#[derive(Debug, Clone, Copy)]
pub(super) struct Clock {
    t0: Instant,
    period: f64,
}

impl Clock {
    /// A clock of `period` seconds whose tick 0 is now.
    pub fn start(period: f64) -> Self {
        Self { t0: Instant::now(), period }
    }

    pub fn tick(&self, k: usize) -> Instant {
        self.t0 + Duration::from_secs_f64(k as f64 * self.period)
    }

    /// When period `k`'s solve must have answered: the next tick, or just before it when the command is published
    /// at that tick (delay compensation).
    fn deadline(&self, k: usize, compensates: bool) -> Instant {
        if compensates {
            self.tick(k + 1) - Duration::from_micros(500)
        } else {
            self.tick(k + 1)
        }
    }
}

/// The commands the last on-time solve planned for the periods after it: what a late solve publishes.
#[derive(Debug, Default)]
struct Plan {
    commands: Vec<Vec<f64>>,
    /// The period of `commands[0]`.
    from: usize,
}

impl Plan {
    /// The plan's command for period `k`, if it reaches that far.
    fn at(&self, k: usize) -> Option<&Vec<f64>> {
        k.checked_sub(self.from).and_then(|i| self.commands.get(i))
    }
}

/// What the loop reads and commands, and by which rules.
pub(super) struct Parts<'a> {
    pub link: &'a mut dyn ControllerLink,
    pub solver: &'a mut Solver,
    pub watchdog: &'a Watchdog<'a>,
    pub shaper: Shaper,
    pub reference: &'a Reference,
    pub interrupted: &'a dyn Fn() -> bool,
}

/// The loop between the holds: its parts, its clock, and what it carries from one period to the next.
pub(super) struct ControlLoop<'a> {
    parts: Parts<'a>,
    clock: Clock,
    /// The command being applied: published last (the safe one before the first).
    applied: Vec<f64>,
    /// With delay compensation, the command solved last period and when the state it was planned from arrived.
    pending: Option<(Vec<f64>, Instant)>,
    plan: Plan,
    /// The newest state read.
    newest: StateMsg,
    /// A stop found after its period's state was recorded, at that period: it takes effect at the next tick, which
    /// records the state the robot is in then.
    stopping: Option<(usize, StopReason)>,
    periods: Vec<Period>,
    misses: usize,
}

impl<'a> ControlLoop<'a> {
    /// The loop on `clock`, from the newest state so far and the command being applied (the safe one).
    pub fn new(parts: Parts<'a>, clock: Clock, newest: StateMsg, applied: Vec<f64>, periods: usize) -> Self {
        Self {
            parts,
            clock,
            applied,
            pending: None,
            plan: Plan::default(),
            newest,
            stopping: None,
            periods: Vec::with_capacity(periods),
            misses: 0,
        }
    }

    /// Stops the loop at its first tick, for `reason` found before it (the start's hold): that tick records the
    /// state, and nothing is commanded.
    pub fn stop_at_start(&mut self, reason: StopReason) {
        self.stopping = Some((0, reason));
    }

    /// Runs periods 0 to `steps`, the last of which only reads and judges (a command solved then would land after
    /// the trial). Why it stopped early, at which period.
    pub fn run(&mut self, steps: usize) -> Option<(usize, StopReason)> {
        (0..=steps).find_map(|k| self.run_period(k, k == steps).break_value())
    }

    /// The periods as they ran, the deadline misses, and the newest state (which the end's hold goes on from).
    pub fn finish(self) -> (Vec<Period>, usize, StateMsg) {
        (self.periods, self.misses, self.newest)
    }

    /// Waits for period `k`'s tick, runs it and records it.
    fn run_period(&mut self, k: usize, last: bool) -> ControlFlow<(usize, StopReason)> {
        sleep_until(self.clock.tick(k));
        let now = Instant::now();
        let mut row = self.row(k);
        let flow = match self.stopping.take() {
            Some(stop) => {
                // The stop stands, whatever the read finds.
                let _ = self.read_state(k, &mut row, now);
                Break(stop)
            }
            None => self.period(k, last, &mut row, now).map_break(|reason| (k, reason)),
        };
        self.periods.push(row);
        flow
    }

    /// Period `k`'s record before it runs: its tick and reference, and the command being applied.
    fn row(&self, k: usize) -> Period {
        let t = k as f64 * self.clock.period;
        Period {
            t,
            state: Vec::new(),
            stamp: f64::NAN,
            age: f64::NAN,
            reference: self.parts.reference.at(t),
            command: self.applied.clone(),
            published_after: f64::NAN,
            latency: f64::NAN,
            solve: f64::NAN,
            on_time: false,
        }
    }

    /// The steps of period `k`, which began at `now`, recorded in `row`.
    fn period(&mut self, k: usize, last: bool, row: &mut Period, now: Instant) -> ControlFlow<StopReason> {
        let published = self.publish_pending(row, now);
        // The state is read and recorded even when the publication failed.
        let read = self.read_state(k, row, now);
        published?;
        read?;
        self.judge()?;
        if last {
            return Continue(());
        }
        let command = self.solve(k, row)?;
        let command = self.parts.shaper.shape(&command, &self.applied);
        let planned_from = self.newest.received;
        if self.parts.solver.compensates_delay {
            self.pending = Some((command, planned_from));
        } else if let Break(reason) = self.publish_planned(command, planned_from, row, now) {
            // This period's state is recorded already: the next tick records what the robot did meanwhile.
            self.stopping = Some((k, reason));
        }
        Continue(())
    }

    /// Delay compensation: the command solved last period lands at this tick.
    fn publish_pending(&mut self, row: &mut Period, now: Instant) -> ControlFlow<StopReason> {
        match self.pending.take() {
            Some((command, planned_from)) => self.publish_planned(command, planned_from, row, now),
            None => Continue(()),
        }
    }

    /// Publishes the controller's `command`, planned from the state that arrived at `planned_from`, and records it
    /// in `row`, the period that began at `now`. It is the applied command from then on, whether or not the link
    /// took it.
    fn publish_planned(
        &mut self,
        command: Vec<f64>,
        planned_from: Instant,
        row: &mut Period,
        now: Instant,
    ) -> ControlFlow<StopReason> {
        let (sent, taken) = publish(self.parts.link, &command);
        row.published_after = (sent - now).as_secs_f64();
        row.latency = (sent - planned_from).as_secs_f64();
        row.command.clone_from(&command);
        self.applied = command;
        match taken {
            Ok(()) => Continue(()),
            Err(e) => Break(StopReason::Link(e.to_string())),
        }
    }

    /// Reads the newest state at period `k`'s tick (keeping the last one when none came) and records it in `row`,
    /// with its age at `now`; a link that fails stops control.
    fn read_state(&mut self, k: usize, row: &mut Period, now: Instant) -> ControlFlow<StopReason> {
        let flow = match self.parts.link.next_state(Duration::ZERO) {
            Ok(Some(state)) => {
                self.newest = read_at(state, self.clock.tick(k));
                Continue(())
            }
            Ok(None) => Continue(()),
            Err(e) => Break(StopReason::Link(e.to_string())),
        };
        row.state.clone_from(&self.newest.values);
        row.stamp = self.newest.stamp;
        row.age = now.saturating_duration_since(self.newest.received).as_secs_f64();
        flow
    }

    /// Whether control may go on from the newest state: no signal came, and the watchdog lets it.
    fn judge(&self) -> ControlFlow<StopReason> {
        if (self.parts.interrupted)() {
            return Break(StopReason::Interrupted);
        }
        self.parts.watchdog.judge(&self.newest, Instant::now())
    }

    /// Period `k`'s command: the solve of its state when it answers by the deadline, else the plan's command for
    /// the period (else the one being applied). A solver that fails or ends stops control.
    fn solve(&mut self, k: usize, row: &mut Period) -> ControlFlow<StopReason, Vec<f64>> {
        let ended = || Break(StopReason::Solver("the solver thread ended".into()));
        if self.parts.solver.ask(k, row.t, &self.newest.values, &self.applied).is_err() {
            return ended();
        }
        match self.parts.solver.answer(k, self.clock.deadline(k, self.parts.solver.compensates_delay)) {
            Awaited::Answer(reply) => {
                row.solve = reply.seconds;
                match reply.solution {
                    Ok(solution) => {
                        row.on_time = true;
                        self.plan = Plan { commands: solution.plan, from: k + 1 };
                        Continue(solution.command)
                    }
                    Err(e) => Break(StopReason::Solver(e.to_string())),
                }
            }
            Awaited::Late => {
                self.misses += 1;
                Continue(self.plan.at(k).cloned().unwrap_or_else(|| self.applied.clone()))
            }
            // The answer this period waited for never came: a miss, as a late one is.
            Awaited::Ended => {
                self.misses += 1;
                ended()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::mpsc::{self, Receiver, Sender};

    use super::*;
    use crate::control::ControlError;
    use crate::live::testing::{reference, robot, spec, FakeLink, Read};
    use crate::live::worker::{Reply, Request, Solution};

    /// The test's side of the solver: it reads the loop's requests and answers when it chooses.
    struct Worker {
        requests: Receiver<Request>,
        replies: Sender<Reply>,
    }

    impl Worker {
        /// Queues the answer to period `step` with `command` and `plan`, solved in 1 ms.
        fn answer(&self, step: usize, command: f64, plan: &[f64]) {
            let plan = plan.iter().map(|&u| vec![u]).collect();
            let solution = Ok(Solution { command: vec![command], plan });
            self.replies.send(Reply { step, seconds: 0.001, solution }).unwrap();
        }

        /// The periods whose states the loop asked to have solved, so far.
        fn asked(&self) -> Vec<usize> {
            self.requests.try_iter().map(|r| r.step).collect()
        }
    }

    /// How a test's loop is set up.
    struct Setup {
        script: Vec<Read>,
        refuse: Vec<usize>,
        compensates: bool,
        /// The newest state before period 0, and when it arrived.
        newest: (Vec<f64>, Instant),
        interrupted: bool,
    }

    impl Default for Setup {
        fn default() -> Self {
            Self {
                script: Vec::new(),
                refuse: Vec::new(),
                compensates: false,
                newest: (vec![0.1, 5.0], Instant::now()),
                interrupted: false,
            }
        }
    }

    /// Runs `test` on a loop at 50 Hz (20 ms periods) over a fake link, with the test as its solver; returns what
    /// `test` returned, the periods recorded, the misses, and the link.
    fn with_loop<R>(
        setup: Setup,
        test: impl FnOnce(&mut ControlLoop, Worker) -> R,
    ) -> (R, Vec<Period>, usize, FakeLink) {
        let r = robot();
        let (control, live) = spec(50.0);
        let reference = reference();
        let watchdog = Watchdog::new(&r, &live, control.period());
        let mut link = FakeLink::new(setup.script);
        link.refuse = setup.refuse;
        let (req_tx, req_rx) = mpsc::channel();
        let (rep_tx, rep_rx) = mpsc::channel();
        let mut solver = Solver::new(req_tx, rep_rx, "fake".into(), setup.compensates);
        let worker = Worker { requests: req_rx, replies: rep_tx };
        let signal = setup.interrupted;
        let interrupted = move || signal;
        let parts = Parts {
            link: &mut link,
            solver: &mut solver,
            watchdog: &watchdog,
            shaper: Shaper::new(&r, &control, &live),
            reference: &reference,
            interrupted: &interrupted,
        };
        let (values, received) = setup.newest;
        let newest = StateMsg { seq: 0, stamp: 0.0, received, values };
        let mut control_loop = ControlLoop::new(parts, Clock::start(control.period()), newest, vec![1.5], 8);
        let out = test(&mut control_loop, worker);
        let (periods, misses, _) = control_loop.finish();
        (out, periods, misses, link)
    }

    #[test]
    fn a_period_publishes_its_solve_and_records_it() {
        let setup = Setup { script: vec![Read::State(vec![0.2, 5.0])], ..Setup::default() };
        let (flow, periods, misses, link) = with_loop(setup, |l, w| {
            w.answer(0, -0.2, &[0.5]);
            let flow = l.run_period(0, false);
            let asked: Vec<Request> = w.requests.try_iter().collect();
            assert_eq!(asked.len(), 1);
            assert_eq!(
                (asked[0].step, &asked[0].measured[..], &asked[0].applied[..]),
                (0, &[0.2, 5.0][..], &[1.5][..])
            );
            flow
        });
        assert_eq!(flow, Continue(()));
        assert_eq!((link.sent.as_slice(), misses), (&[vec![-0.2]][..], 0));
        let p = &periods[0];
        assert_eq!(
            (p.t, &p.state[..], &p.command[..], &p.reference[..]),
            (0.0, &[0.2, 5.0][..], &[-0.2][..], &[0.0][..])
        );
        assert!(p.on_time && p.solve == 0.001, "{p:?}");
        assert!(p.published_after >= 0.0 && p.age >= 0.0, "{p:?}");
        // The state arrived by the tick at the latest, so the command left at least as long after it.
        assert!(p.latency >= p.published_after, "{p:?}");
    }

    #[test]
    fn with_delay_compensation_the_command_leaves_at_the_next_tick_before_its_read() {
        let script = vec![Read::State(vec![0.2, 5.0]), Read::State(vec![0.3, 5.0])];
        let setup = Setup { script, compensates: true, ..Setup::default() };
        let (_, periods, _, link) = with_loop(setup, |l, w| {
            w.answer(0, -0.2, &[]);
            assert_eq!(l.run_period(0, false), Continue(()));
            w.answer(1, -0.3, &[]);
            assert_eq!(l.run_period(1, false), Continue(()));
        });
        assert_eq!(link.sent, [vec![-0.2]], "period 1's own command waits for period 2");
        assert_eq!(link.sent_after_reads, [1], "published before period 1 read its state");
        assert_eq!((&periods[0].command[..], periods[0].published_after.is_nan()), (&[1.5][..], true));
        let p = &periods[1];
        assert_eq!(p.command, [-0.2]);
        // Planned from period 0's state, which arrived by tick 0: published at tick 1, a 20 ms period later.
        assert!(p.latency >= 0.02 && p.published_after < p.latency, "{p:?}");
    }

    #[test]
    fn a_late_solve_falls_back_to_the_plan_and_is_counted() {
        let script = (0..4).map(|_| Read::State(vec![0.2, 5.0])).collect();
        let (asked, periods, misses, link) = with_loop(Setup { script, ..Setup::default() }, |l, w| {
            w.answer(0, -0.2, &[0.5, 0.7]);
            assert_eq!(l.run_period(0, false), Continue(()));
            // Period 1's solve does not answer by its deadline.
            assert_eq!(l.run_period(1, false), Continue(()));
            // Its answer comes during period 2, too late: dropped, and period 2 got no solve of its own.
            w.answer(1, -9.0, &[9.0]);
            assert_eq!(l.run_period(2, false), Continue(()));
            assert_eq!(l.run_period(3, false), Continue(()));
            w.asked()
        });
        assert_eq!(asked, [0, 1, 3], "no request while the worker was busy");
        assert_eq!(misses, 3);
        let commands: Vec<f64> = link.sent.iter().map(|c| c[0]).collect();
        // The plan's entries for periods 1 and 2, then, past its end, the command being applied.
        assert_eq!(commands, [-0.2, 0.5, 0.7, 0.7]);
        let on_time: Vec<bool> = periods.iter().map(|p| p.on_time).collect();
        assert_eq!(on_time, [true, false, false, false]);
        assert!(periods[1..].iter().all(|p| p.solve.is_nan()), "a late solve is not measured");
    }

    #[test]
    fn a_lost_link_stops_the_period_keeping_the_state_read_last() {
        let script = vec![Read::State(vec![0.2, 5.0]), Read::Lost];
        let (asked, periods, _, link) = with_loop(Setup { script, ..Setup::default() }, |l, w| {
            w.answer(0, -0.2, &[]);
            assert_eq!(l.run_period(0, false), Continue(()));
            assert_eq!(l.run_period(1, false), Break((1, StopReason::Link("link lost (fake): unplugged".into()))));
            w.asked()
        });
        assert_eq!(asked, [0], "the state after the loss is not solved");
        assert_eq!(periods.len(), 2);
        assert_eq!(periods[1].state, [0.2, 5.0]);
        assert_eq!(link.sent, [vec![-0.2]]);
    }

    #[test]
    fn a_stale_state_stops_the_period_with_its_age() {
        let long_ago = Instant::now() - Duration::from_secs(1);
        let setup = Setup { newest: (vec![0.1, 5.0], long_ago), ..Setup::default() };
        let (flow, periods, _, link) = with_loop(setup, |l, w| {
            let flow = l.run_period(0, false);
            assert!(w.asked().is_empty());
            flow
        });
        match flow {
            Break((0, StopReason::Stale { seconds, periods: 3 })) => assert!(seconds >= 1.0, "{seconds}"),
            other => panic!("{other:?}"),
        }
        assert!(periods[0].age >= 1.0 && link.sent.is_empty(), "{:?}", periods[0]);
    }

    #[test]
    fn an_out_of_bounds_state_stops_before_its_solve() {
        let setup = Setup { script: vec![Read::State(vec![3.0, 5.0])], ..Setup::default() };
        let (flow, periods, _, link) = with_loop(setup, |l, w| {
            let flow = l.run_period(0, false);
            assert!(w.asked().is_empty(), "the bad state is never solved");
            flow
        });
        match flow {
            Break((0, StopReason::OutOfBounds { state, value, min, max })) => {
                assert_eq!((state.as_str(), value, min, max), ("a", 3.0, -1.0, 1.0))
            }
            other => panic!("{other:?}"),
        }
        assert_eq!((&periods[0].state[..], link.sent.len()), (&[3.0, 5.0][..], 0));
    }

    #[test]
    fn a_signal_stops_the_period_before_its_solve() {
        let setup = Setup { script: vec![Read::State(vec![0.2, 5.0])], interrupted: true, ..Setup::default() };
        let (flow, _, _, _) = with_loop(setup, |l, w| {
            let flow = l.run_period(0, false);
            assert!(w.asked().is_empty());
            flow
        });
        assert_eq!(flow, Break((0, StopReason::Interrupted)));
    }

    #[test]
    fn a_failed_solve_stops_with_the_solvers_reason_and_is_no_miss() {
        let (flow, periods, misses, link) = with_loop(Setup::default(), |l, w| {
            let solution = Err(ControlError::Setup("no plan".into()));
            w.replies.send(Reply { step: 0, seconds: 0.004, solution }).unwrap();
            l.run_period(0, false)
        });
        match flow {
            Break((0, StopReason::Solver(m))) => assert!(m.contains("no plan"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert_eq!((periods[0].solve, periods[0].on_time, misses, link.sent.len()), (0.004, false, 0, 0));
    }

    #[test]
    fn a_solver_that_ended_stops_control() {
        let ended = Break((0, StopReason::Solver("the solver thread ended".into())));
        // Gone before the request: nothing was awaited.
        let (flow, _, misses, _) = with_loop(Setup::default(), |l, w| {
            drop(w);
            l.run_period(0, false)
        });
        assert_eq!((flow, misses), (ended.clone(), 0));
        // Gone while the loop awaited its answer: the period missed its solve.
        let (flow, _, misses, _) = with_loop(Setup::default(), |l, w| {
            let Worker { requests, replies } = w;
            drop(replies);
            let flow = l.run_period(0, false);
            assert_eq!(requests.try_iter().count(), 1);
            flow
        });
        assert_eq!((flow, misses), (ended, 1));
    }

    #[test]
    fn a_refused_publication_stops_at_the_next_tick_which_records_the_state() {
        let script = vec![Read::State(vec![0.2, 5.0]), Read::State(vec![0.3, 5.0])];
        let setup = Setup { script, refuse: vec![0], ..Setup::default() };
        let (asked, periods, _, link) = with_loop(setup, |l, w| {
            w.answer(0, -0.2, &[]);
            assert_eq!(l.run_period(0, false), Continue(()));
            assert_eq!(l.run_period(1, false), Break((0, StopReason::Link("link lost (fake): refused".into()))));
            w.asked()
        });
        assert_eq!(asked, [0]);
        assert_eq!(link.sent, [vec![-0.2]]);
        assert_eq!((&periods[0].command[..], &periods[1].state[..]), (&[-0.2][..], &[0.3, 5.0][..]));
    }

    #[test]
    fn the_last_period_reads_and_judges_and_solves_nothing() {
        let setup = Setup { script: vec![Read::State(vec![0.2, 5.0])], ..Setup::default() };
        let (asked, periods, _, link) = with_loop(setup, |l, w| {
            assert_eq!(l.run(0), None);
            w.asked()
        });
        assert!(asked.is_empty() && link.sent.is_empty());
        assert_eq!(periods.len(), 1);
        assert_eq!(periods[0].state, [0.2, 5.0]);
    }

    #[test]
    fn a_stop_before_the_first_tick_records_period_0_and_commands_nothing() {
        let setup = Setup { script: vec![Read::State(vec![0.2, 5.0])], ..Setup::default() };
        let (stopped, periods, _, link) = with_loop(setup, |l, w| {
            l.stop_at_start(StopReason::Interrupted);
            let stopped = l.run(5);
            assert!(w.asked().is_empty());
            stopped
        });
        assert_eq!(stopped, Some((0, StopReason::Interrupted)));
        assert_eq!((periods.len(), &periods[0].state[..], link.sent.len()), (1, &[0.2, 5.0][..], 0));
    }

    #[test]
    fn the_plan_covers_the_periods_after_its_solve() {
        let plan = Plan { commands: vec![vec![1.0], vec![2.0]], from: 4 };
        assert_eq!([3, 4, 5, 6].map(|k| plan.at(k).cloned()), [None, Some(vec![1.0]), Some(vec![2.0]), None]);
    }
}
