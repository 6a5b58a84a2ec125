//! Fakes for the live loop's tests: a two-state robot, its specs and reference, a controller that echoes the
//! state, and a link in memory that plays a script of reads and keeps every command sent.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use moldy_links::{ControllerLink, LinkError, StateMsg};

use super::worker::{ControllerFactory, LiveController};
use crate::control::{ControlError, Controller, Reference};
use crate::plant::{Bounds, Robot, SignalInfo};
use crate::spec::{ControlSpec, LiveSpec};

/// States `a` in [−1, 1] and `b` in [0, 10], one input `u` in [−2, 2]; `a` is of interest.
pub(crate) fn robot() -> Robot {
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

/// Control at `rate` Hz; a 1 s connect timeout, 0.2 s of hold at the start, 0.05 s at the end, the safe command 1.5.
pub(crate) fn spec(rate: f64) -> (ControlSpec, LiveSpec) {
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

/// `a` held at 0.
pub(crate) fn reference() -> Reference {
    let spec = crate::spec::ReferenceSpec::Steps(crate::spec::StepsReference { points: vec![vec![0.0]], hold: 1.0 });
    Reference::new(&spec, &robot(), &[0], std::path::Path::new(".")).unwrap()
}

/// command = −measured a, with the plan [0.5, 0.5]; every fourth step (3, 7, …) first sleeps `sleep` (a slow
/// solve misses its deadline).
pub(crate) struct Echo {
    pub sleep: Duration,
}

impl Controller for Echo {
    fn name(&self) -> String {
        "echo".into()
    }

    fn trials(&self) -> usize {
        1
    }

    fn act(&mut self, step: usize, _: f64, x: &[f64], _: &[f64], _: &Reference) -> Result<Vec<f64>, ControlError> {
        if step % 4 == 3 {
            std::thread::sleep(self.sleep);
        }
        Ok(vec![-x[0]])
    }

    fn plan_ahead(&self) -> Vec<Vec<f64>> {
        vec![vec![0.5], vec![0.5]]
    }
}

/// The echo, its slow steps taking `sleep_ms`, published at the next tick when `compensate`.
pub(crate) fn echo(sleep_ms: u64, compensate: bool) -> ControllerFactory {
    Box::new(move || {
        let controller = Box::new(Echo { sleep: Duration::from_millis(sleep_ms) });
        Ok(LiveController { controller, compensates_delay: compensate })
    })
}

/// What one read of a `FakeLink` gives.
#[derive(Debug, Clone)]
pub(crate) enum Read {
    /// A state that arrived just now.
    State(Vec<f64>),
    /// Nothing new.
    Nothing,
    /// The link went down.
    Lost,
}

/// A link in memory: each read takes the next entry of `script` (then `Nothing` for ever), and every command sent is
/// kept, in order, the refused ones too (`refuse` refuses the sends whose index, from 0, it lists).
pub(crate) struct FakeLink {
    pub script: VecDeque<Read>,
    pub sent: Vec<Vec<f64>>,
    pub refuse: Vec<usize>,
    /// Reads so far, and how many there had been at each send.
    pub reads: usize,
    pub sent_after_reads: Vec<usize>,
}

impl FakeLink {
    pub fn new(script: impl IntoIterator<Item = Read>) -> Self {
        Self {
            script: script.into_iter().collect(),
            sent: Vec::new(),
            refuse: Vec::new(),
            reads: 0,
            sent_after_reads: Vec::new(),
        }
    }
}

impl ControllerLink for FakeLink {
    fn describe(&self) -> String {
        "fake".into()
    }

    fn next_state(&mut self, _: Duration) -> Result<Option<StateMsg>, LinkError> {
        self.reads += 1;
        match self.script.pop_front().unwrap_or(Read::Nothing) {
            Read::State(values) => Ok(Some(StateMsg {
                seq: self.reads as u64,
                stamp: self.reads as f64,
                received: Instant::now(),
                values,
            })),
            Read::Nothing => Ok(None),
            Read::Lost => Err(LinkError::Lost { what: "fake".into(), reason: "unplugged".into() }),
        }
    }

    fn send_command(&mut self, _: f64, values: &[f64]) -> Result<(), LinkError> {
        let index = self.sent.len();
        self.sent.push(values.to_vec());
        self.sent_after_reads.push(self.reads);
        if self.refuse.contains(&index) {
            return Err(LinkError::Lost { what: "fake".into(), reason: "refused".into() });
        }
        Ok(())
    }
}
