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
}

impl RunReport {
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
        let missing = self.not_built();
        if !missing.is_empty() {
            let names: Vec<String> = missing.iter().map(ToString::to_string).collect();
            let _ = writeln!(s, "note: stages not built yet, so not run: {}", names.join(", "));
        }
        s
    }
}

/// Runs every stage of `plan` that this build has.
pub fn run(plan: &Plan) -> Result<RunReport, crate::Error> {
    tch::set_num_threads(plan.threads as i32);
    let mut stages = Vec::new();
    for &kind in &plan.stages {
        let outcome = match kind {
            StageKind::Dataset => {
                let p = crate::data::prepare(&plan.spec, &plan.spec_dir, &plan.results_dir)?;
                let m = &p.dataset.meta;
                StageOutcome::Done(format!(
                    "{} {} samples ({} train / {} validation), {} at {}",
                    if p.reused { "reused" } else { "built" },
                    m.train_rows + m.validation_rows,
                    m.train_rows,
                    m.validation_rows,
                    m.source,
                    p.dir.display()
                ))
            }
            other => {
                debug_assert!(!other.is_built(), "a built stage needs its runner wired in here");
                StageOutcome::NotBuilt
            }
        };
        stages.push((kind, outcome));
    }
    Ok(RunReport {
        experiment: plan.spec.name.clone(),
        device: crate::device::describe(plan.device),
        workers: plan.workers,
        threads: plan.threads,
        stages,
    })
}
