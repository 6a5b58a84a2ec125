//! What a run's stages amounted to, and the summary `moldy run` prints.

use std::fmt::Write as _;

use crate::pipeline::plan::{Plan, StageKind};

/// What one stage of a run amounted to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StageOutcome {
    Done(String),
    /// The stage failed as a whole (its reason is also among the run's failures); the run went on.
    Failed(String),
    /// The stage cannot run on this experiment (a declared robot has no simulator to control), for this reason.
    Skipped(String),
}

/// The outcome of `moldy run`.
#[derive(Debug)]
pub struct RunReport {
    pub experiment: String,
    pub device: String,
    pub workers: usize,
    pub threads: usize,
    /// `slurm` when the jobs went to Slurm, at most `workers` at once.
    pub slurm: bool,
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
            device: crate::pipeline::device::describe(plan.device),
            workers: plan.workers,
            threads: plan.threads,
            slurm: matches!(plan.spec.resources.executor, crate::spec::ExecutorSpec::Slurm(_)),
            stages: Vec::new(),
            failures: Vec::new(),
            interruption: None,
        }
    }

    /// The exit status the run deserves: 130 after a signal, 1 when a job failed (the others went on), else 0.
    pub fn exit_code(&self) -> u8 {
        if self.interruption.is_some() {
            crate::pipeline::console::interrupt::EXIT_CODE
        } else if !self.failures.is_empty() {
            1
        } else {
            0
        }
    }

    pub fn push(&mut self, kind: StageKind, outcome: StageOutcome) {
        self.stages.push((kind, outcome));
    }

    pub fn render(&self) -> String {
        let mut s = String::new();
        if self.slurm {
            let _ = writeln!(s, "experiment {} on Slurm (at most {} jobs at once)", self.experiment, self.workers);
        } else {
            let _ = writeln!(
                s,
                "experiment {} on {} ({} workers × {} threads)",
                self.experiment, self.device, self.workers, self.threads
            );
        }
        for (kind, outcome) in &self.stages {
            match outcome {
                StageOutcome::Done(what) => {
                    let _ = writeln!(s, "  {kind:<9} done: {what}");
                }
                StageOutcome::Failed(why) => {
                    let _ = writeln!(s, "  {kind:<9} FAILED: {why}");
                }
                StageOutcome::Skipped(why) => {
                    let _ = writeln!(s, "  {kind:<9} skipped: {why}");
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
        s
    }
}
