//! Runs a plan's stages in order and reports what each did; stages this build lacks are named, not faked.

use std::fmt::Write as _;

use super::plan::{Plan, StageKind};

/// What one stage of a run amounted to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StageOutcome {
    Done(String),
    NotBuilt,
}

/// The outcome of `moldy run`.
#[derive(Debug)]
pub struct RunReport {
    pub experiment: String,
    pub device: String,
    pub workers: usize,
    pub threads: usize,
    pub stages: Vec<(StageKind, StageOutcome)>,
    /// What failed (the run went on without it).
    pub failures: Vec<String>,
    /// Set when Ctrl-C or SIGTERM stopped the run.
    pub interruption: Option<Interruption>,
}

/// What a signal left undone.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Interruption {
    /// Jobs that were running and stopped (recorded `interrupted`, redone by the next run).
    pub stopped: Vec<String>,
    /// Jobs that never started.
    pub not_started: usize,
}

impl RunReport {
    pub fn new(plan: &Plan) -> Self {
        Self {
            experiment: plan.spec.name.clone(),
            device: crate::device::describe(plan.device),
            workers: plan.workers,
            threads: plan.threads,
            stages: Vec::new(),
            failures: Vec::new(),
            interruption: None,
        }
    }

    /// The exit status the run deserves: 130 after a signal, 1 when a job failed (the others went on), else 0.
    pub fn exit_code(&self) -> u8 {
        if self.interruption.is_some() {
            super::interrupt::EXIT_CODE
        } else if !self.failures.is_empty() {
            1
        } else {
            0
        }
    }

    pub fn push(&mut self, kind: StageKind, outcome: StageOutcome) {
        self.stages.push((kind, outcome));
    }

    pub fn not_built(&self) -> Vec<StageKind> {
        self.stages.iter().filter(|(_, o)| *o == StageOutcome::NotBuilt).map(|(k, _)| *k).collect()
    }

    pub fn render(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "experiment {} on {} ({} workers × {} threads)",
            self.experiment, self.device, self.workers, self.threads
        );
        for (kind, outcome) in &self.stages {
            match outcome {
                StageOutcome::Done(what) => {
                    let _ = writeln!(s, "  {kind:<9} done: {what}");
                }
                StageOutcome::NotBuilt => {
                    let _ = writeln!(s, "  {kind:<9} not built yet in this version of moldy");
                }
            }
        }
        for f in &self.failures {
            let _ = writeln!(s, "failed: {f}");
        }
        if let Some(i) = &self.interruption {
            let stopped = if i.stopped.is_empty() { "no running job".to_string() } else { i.stopped.join(", ") };
            let _ = writeln!(s, "interrupted: stopped {stopped}; {} job(s) not started", i.not_started);
            let _ = writeln!(s, "run `moldy run` again to resume: what is done is kept, the rest is redone");
        }
        let missing = self.not_built();
        if !missing.is_empty() {
            let names: Vec<String> = missing.iter().map(ToString::to_string).collect();
            let _ = writeln!(s, "note: stages not built yet, so not run: {}", names.join(", "));
        }
        s
    }
}
