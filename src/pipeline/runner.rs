//! What a run's stages amounted to, and the summary `moldy run` prints: each stage, the networks libtorch trained
//! on the CPU where moldy's kernels did not, what failed and what a signal left undone.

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
    /// The networks this run trained on libtorch on the CPU.
    pub fallbacks: Vec<LibtorchFallback>,
    /// Whether `MOLDY_TRAIN_KERNEL=libtorch` turned moldy's training kernels off for this run.
    pub kernels_off: bool,
    /// Set when Ctrl-C or SIGTERM stopped the run.
    pub interruption: Option<Interruption>,
}

/// Networks of one shape that a run trained on libtorch on the CPU, where moldy's kernels are the fast path and
/// libtorch the fallback for what they do not cover (on a GPU libtorch is the intended path).
#[derive(Debug, Clone, PartialEq)]
pub struct LibtorchFallback {
    /// The layer widths, inputs to outputs.
    pub sizes: Vec<usize>,
    pub dropout: f64,
    /// Models of the train stage.
    pub models: usize,
    pub tuning_trials: usize,
}

impl LibtorchFallback {
    /// `12 → 256 → 256 → 8 with dropout 0.1`.
    fn shape(&self) -> String {
        let widths: Vec<String> = self.sizes.iter().map(usize::to_string).collect();
        let dropout = if self.dropout > 0.0 { format!(" with dropout {}", self.dropout) } else { String::new() };
        format!("{}{dropout}", widths.join(" → "))
    }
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
            fallbacks: Vec::new(),
            kernels_off: std::env::var("MOLDY_TRAIN_KERNEL").as_deref() == Ok("libtorch"),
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
        // After Ctrl-C a stage may have stopped or never started some of its jobs, which its line names: it is
        // not done, only as far as it got.
        let reached = if self.interruption.is_some() { "so far" } else { "done" };
        for (kind, outcome) in &self.stages {
            match outcome {
                StageOutcome::Done(what) => {
                    let _ = writeln!(s, "  {kind:<9} {reached}: {what}");
                }
                StageOutcome::Failed(why) => {
                    let _ = writeln!(s, "  {kind:<9} FAILED: {why}");
                }
                StageOutcome::Skipped(why) => {
                    let _ = writeln!(s, "  {kind:<9} skipped: {why}");
                }
            }
        }
        if let Some(w) = self.fallback_warning() {
            let _ = writeln!(s, "{w}");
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

impl RunReport {
    /// One line naming how many networks libtorch trained on the CPU and their shapes, or None when the kernels (or
    /// a GPU) trained them all.
    fn fallback_warning(&self) -> Option<String> {
        let mut shapes: Vec<(String, usize, usize)> = Vec::new();
        for f in &self.fallbacks {
            let shape = f.shape();
            match shapes.iter_mut().find(|s| s.0 == shape) {
                Some(s) => {
                    s.1 += f.models;
                    s.2 += f.tuning_trials;
                }
                None => shapes.push((shape, f.models, f.tuning_trials)),
            }
        }
        let models: usize = shapes.iter().map(|s| s.1).sum();
        let trials: usize = shapes.iter().map(|s| s.2).sum();
        let count = |n: usize, what: &str| format!("{n} {what}{}", if n == 1 { "" } else { "s" });
        let networks = match (models, trials) {
            (0, 0) => return None,
            (m, 0) => count(m, "model"),
            (0, t) => count(t, "tuning trial"),
            (m, t) => format!("{} and {}", count(m, "model"), count(t, "tuning trial")),
        };
        let why = if self.kernels_off {
            "MOLDY_TRAIN_KERNEL=libtorch turned moldy's kernels off"
        } else {
            "moldy's kernels do not cover them, and libtorch trains them several times slower"
        };
        let shapes: Vec<&str> = shapes.iter().map(|s| s.0.as_str()).collect();
        Some(format!("warning: {networks} trained on libtorch on the CPU ({}): {why}", shapes.join("; ")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn report(fallbacks: Vec<LibtorchFallback>, kernels_off: bool) -> RunReport {
        RunReport {
            experiment: "e".into(),
            device: "cpu".into(),
            workers: 1,
            threads: 2,
            slurm: false,
            stages: vec![(StageKind::Train, StageOutcome::Done("default/uniform: 3 models".into()))],
            failures: Vec::new(),
            fallbacks,
            kernels_off,
            interruption: None,
        }
    }

    fn fallback(sizes: &[usize], dropout: f64, models: usize, tuning_trials: usize) -> LibtorchFallback {
        LibtorchFallback { sizes: sizes.to_vec(), dropout, models, tuning_trials }
    }

    #[test]
    fn the_summary_warns_once_of_every_network_libtorch_trained_on_the_cpu() {
        let quiet = report(Vec::new(), false).render();
        assert!(!quiet.contains("warning"), "{quiet}");
        let deep = [12, 256, 256, 8];
        let text = report(
            vec![fallback(&deep, 0.1, 3, 0), fallback(&[12, 64, 64, 8], 0.0, 0, 2), fallback(&deep, 0.1, 2, 1)],
            false,
        )
        .render();
        let warnings: Vec<&str> = text.lines().filter(|l| l.starts_with("warning")).collect();
        assert_eq!(
            warnings,
            ["warning: 5 models and 3 tuning trials trained on libtorch on the CPU (12 → 256 → 256 → 8 with dropout \
              0.1; 12 → 64 → 64 → 8): moldy's kernels do not cover them, and libtorch trains them several times slower"]
        );
        let one = report(vec![fallback(&[3, 32, 2], 0.0, 1, 0)], true).render();
        assert!(
            one.contains(
                "warning: 1 model trained on libtorch on the CPU (3 → 32 → 2): MOLDY_TRAIN_KERNEL=libtorch turned \
                 moldy's kernels off\n"
            ),
            "{one}"
        );
        let trials = report(vec![fallback(&[3, 32, 2], 0.0, 0, 4)], false).render();
        assert!(trials.contains("warning: 4 tuning trials trained on libtorch"), "{trials}");
    }

    #[test]
    fn an_interrupted_run_says_how_far_each_stage_got_not_that_it_is_done() {
        let done = report(Vec::new(), false).render();
        assert!(done.contains("  train     done: default/uniform: 3 models\n"), "{done}");
        let mut stopped = report(Vec::new(), false);
        stopped.interruption = Some(Interruption { stopped: vec!["train default/uniform".into()], not_started: 2 });
        let text = stopped.render();
        assert!(text.contains("  train     so far: default/uniform: 3 models\n"), "{text}");
        assert!(!text.contains(" done: "), "{text}");
        assert!(text.contains("interrupted: stopped train default/uniform; 2 job(s) not started"), "{text}");
    }
}
