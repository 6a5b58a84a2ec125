//! The solver thread: the controller is built on it (libtorch tensors stay on the thread that made them) and
//! answers one request at a time, so that a slow solve never holds up the loop's clock. The loop waits for an
//! answer up to its deadline; an answer that comes later is dropped.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::time::Instant;

use super::error::LiveError;
use crate::control::{ControlError, Controller, Reference};

/// A controller as the live loop drives it.
pub struct LiveController {
    pub controller: Box<dyn Controller>,
    /// It plans from the model's prediction of the state one period ahead, so its command is published at the next
    /// tick, when that state is due.
    pub compensates_delay: bool,
}

/// Builds the controller on the solver thread.
pub type ControllerFactory = Box<dyn FnOnce() -> Result<LiveController, ControlError> + Send>;

/// Solves of the first state before the start, whose median is the loop's expected solve time.
const WARMUP_SOLVES: usize = 3;

/// What the worker computes from one state.
pub(super) struct Solution {
    pub command: Vec<f64>,
    /// The commands planned for the periods after this one (entry 0 is the one after `command`): what a missed
    /// deadline publishes.
    pub plan: Vec<Vec<f64>>,
}

/// Solve period `step`'s state `measured` at reference time `t`, with `applied` the command being applied.
pub(super) struct Request {
    pub step: usize,
    pub t: f64,
    pub measured: Vec<f64>,
    pub applied: Vec<f64>,
}

/// The answer to the request of period `step`, with how long its solve took, s.
pub(super) struct Reply {
    pub step: usize,
    pub seconds: f64,
    pub solution: Result<Solution, ControlError>,
}

/// What waiting for a period's answer found.
pub(super) enum Awaited {
    /// The answer to this period's request, in time.
    Answer(Reply),
    /// None by the deadline: the solve is still running, or the worker was busy with an older request, whose
    /// answer (dropped) came instead.
    Late,
    /// The worker is gone.
    Ended,
}

/// The worker thread ended: control cannot go on.
#[derive(Debug)]
pub(super) struct WorkerEnded;

/// The loop's end of the solver thread.
pub(super) struct Solver {
    requests: Sender<Request>,
    replies: Receiver<Reply>,
    /// The worker is still on a request whose answer has not been received.
    busy: bool,
    /// The controller's name, and whether it compensates the delay.
    pub name: String,
    pub compensates_delay: bool,
}

impl Solver {
    /// Starts the worker and builds the controller on it; the controller's solves see `reference`.
    pub fn spawn(factory: ControllerFactory, reference: Reference) -> Result<Self, LiveError> {
        let (req_tx, req_rx) = mpsc::channel::<Request>();
        let (rep_tx, rep_rx) = mpsc::channel::<Reply>();
        let (ready_tx, ready_rx) = mpsc::channel::<Result<(String, bool), ControlError>>();
        std::thread::Builder::new()
            .name("moldy-live-solver".into())
            .spawn(move || {
                let mut live = match factory() {
                    Ok(live) => {
                        let _ = ready_tx.send(Ok((live.controller.name(), live.compensates_delay)));
                        live
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                for r in req_rx {
                    let start = Instant::now();
                    let solution = solve(live.controller.as_mut(), &r, &reference);
                    let reply = Reply { step: r.step, seconds: start.elapsed().as_secs_f64(), solution };
                    if rep_tx.send(reply).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| LiveError::Worker(e.to_string()))?;
        let (name, compensates_delay) = ready_rx
            .recv()
            .map_err(|_| LiveError::Worker("it ended while building the controller".into()))?
            .map_err(LiveError::Control)?;
        Ok(Self::new(req_tx, rep_rx, name, compensates_delay))
    }

    /// The loop's end of a worker that reads `requests` and answers on `replies`.
    pub(super) fn new(
        requests: Sender<Request>,
        replies: Receiver<Reply>,
        name: String,
        compensates_delay: bool,
    ) -> Self {
        Self { requests, replies, busy: false, name, compensates_delay }
    }

    /// Solves the first state `WARMUP_SOLVES` times before anything moves: the warm-up a cold solver needs, and
    /// the median solve time, s, to warn on when the rate asks for more than the machine gives.
    pub fn warm_up(&mut self, measured: &[f64], applied: &[f64]) -> Result<f64, LiveError> {
        let mut seconds = Vec::with_capacity(WARMUP_SOLVES);
        for _ in 0..WARMUP_SOLVES {
            let request = Request { step: 0, t: 0.0, measured: measured.to_vec(), applied: applied.to_vec() };
            self.requests.send(request).map_err(|_| LiveError::Worker("it ended before the first solve".into()))?;
            let reply = self.replies.recv().map_err(|_| LiveError::Worker("it ended in the first solve".into()))?;
            reply.solution.map_err(LiveError::Control)?;
            seconds.push(reply.seconds);
        }
        seconds.sort_by(f64::total_cmp);
        Ok(seconds[WARMUP_SOLVES / 2])
    }

    /// Asks for the solve of period `step`'s state, unless the worker is still on an older request (this period
    /// then gets no solve of its own).
    pub fn ask(&mut self, step: usize, t: f64, measured: &[f64], applied: &[f64]) -> Result<(), WorkerEnded> {
        if self.busy {
            return Ok(());
        }
        let request = Request { step, t, measured: measured.to_vec(), applied: applied.to_vec() };
        self.requests.send(request).map_err(|_| WorkerEnded)?;
        self.busy = true;
        Ok(())
    }

    /// Waits up to `deadline` for the answer to period `step`'s request (after `ask`).
    pub fn answer(&mut self, step: usize, deadline: Instant) -> Awaited {
        match self.replies.recv_timeout(deadline.saturating_duration_since(Instant::now())) {
            Ok(reply) => {
                self.busy = false;
                // An answer to an older request came too late: dropped.
                if reply.step == step {
                    Awaited::Answer(reply)
                } else {
                    Awaited::Late
                }
            }
            Err(RecvTimeoutError::Timeout) => Awaited::Late,
            Err(RecvTimeoutError::Disconnected) => Awaited::Ended,
        }
    }
}

/// One solve: the controller's command for the request's state, and the plan it made for the periods after.
fn solve(controller: &mut dyn Controller, r: &Request, reference: &Reference) -> Result<Solution, ControlError> {
    let command = controller.act(r.step, r.t, &r.measured, &r.applied, reference)?;
    Ok(Solution { command, plan: controller.plan_ahead() })
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::live::testing::{echo, reference};

    fn reply(step: usize, seconds: f64) -> Reply {
        Reply { step, seconds, solution: Ok(Solution { command: vec![0.0], plan: Vec::new() }) }
    }

    #[test]
    fn the_warm_up_solves_the_first_state_and_gives_the_median_time() {
        let (req_tx, req_rx) = mpsc::channel();
        let (rep_tx, rep_rx) = mpsc::channel();
        for seconds in [0.3, 0.1, 0.2] {
            rep_tx.send(reply(0, seconds)).unwrap();
        }
        let mut solver = Solver::new(req_tx, rep_rx, "fake".into(), false);
        assert_eq!(solver.warm_up(&[0.1, 5.0], &[1.5]).unwrap(), 0.2);
        let asked: Vec<Request> = req_rx.try_iter().collect();
        assert_eq!(asked.len(), WARMUP_SOLVES);
        assert!(asked.iter().all(|r| r.step == 0 && r.measured == [0.1, 5.0] && r.applied == [1.5]));
    }

    #[test]
    fn a_busy_worker_is_not_asked_again_and_its_late_answer_is_dropped() {
        let (req_tx, req_rx) = mpsc::channel();
        let (rep_tx, rep_rx) = mpsc::channel();
        let mut solver = Solver::new(req_tx, rep_rx, "fake".into(), false);
        solver.ask(4, 0.08, &[0.0, 5.0], &[1.5]).unwrap();
        assert!(matches!(solver.answer(4, Instant::now()), Awaited::Late), "nothing came by the deadline");
        solver.ask(5, 0.1, &[0.0, 5.0], &[1.5]).unwrap();
        assert_eq!(req_rx.try_iter().map(|r| r.step).collect::<Vec<_>>(), [4], "still busy with 4");
        rep_tx.send(reply(4, 0.03)).unwrap();
        assert!(matches!(solver.answer(5, Instant::now()), Awaited::Late), "4's answer is not 5's");
        solver.ask(6, 0.12, &[0.0, 5.0], &[1.5]).unwrap();
        rep_tx.send(reply(6, 0.001)).unwrap();
        match solver.answer(6, Instant::now()) {
            Awaited::Answer(r) => assert_eq!((r.step, r.seconds), (6, 0.001)),
            _ => panic!("6's own answer"),
        }
        drop(rep_tx);
        solver.ask(7, 0.14, &[0.0, 5.0], &[1.5]).unwrap();
        assert!(matches!(solver.answer(7, Instant::now()), Awaited::Ended));
        // A worker that stopped reading cannot be asked.
        let (req_tx, req_rx) = mpsc::channel();
        let (_rep_tx, rep_rx) = mpsc::channel();
        let mut solver = Solver::new(req_tx, rep_rx, "fake".into(), false);
        drop(req_rx);
        assert!(solver.ask(0, 0.0, &[0.0, 5.0], &[1.5]).is_err());
    }

    #[test]
    fn the_thread_builds_the_controller_and_answers_with_its_plan() {
        let mut solver = Solver::spawn(echo(0, true), reference()).unwrap();
        assert_eq!((solver.name.as_str(), solver.compensates_delay), ("echo", true));
        solver.ask(0, 0.0, &[0.25, 5.0], &[1.5]).unwrap();
        match solver.answer(0, Instant::now() + Duration::from_secs(5)) {
            Awaited::Answer(r) => {
                let s = r.solution.unwrap();
                assert_eq!((s.command, s.plan), (vec![-0.25], vec![vec![0.5], vec![0.5]]));
                assert!(r.seconds >= 0.0);
            }
            _ => panic!("an answer within 5 s"),
        }
        let failing: ControllerFactory = Box::new(|| Err(ControlError::Setup("no model".into())));
        match Solver::spawn(failing, reference()) {
            Err(LiveError::Control(e)) => assert!(e.to_string().contains("no model"), "{e}"),
            Err(e) => panic!("{e}"),
            Ok(_) => panic!("a controller that cannot be built"),
        }
    }
}
