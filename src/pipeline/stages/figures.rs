//! The figures stage: the figures the spec lists, drawn from the database alone (as `moldy figures` would).

use std::path::Path;

use crate::pipeline::console::interrupt;
use crate::pipeline::console::log::log;
use crate::pipeline::jobs::{Context, Outputs, Trouble};
use crate::pipeline::plan::Plan;
use crate::pipeline::runner::StageOutcome;
use crate::store::Store;

/// Draws the figures unless the run was interrupted; a failure is recorded and reported as the stage's outcome.
pub(in crate::pipeline) fn run(
    cx: &Context,
    _: &mut Store,
    _: &mut Outputs,
    trouble: &mut Trouble,
) -> Result<StageOutcome, crate::Error> {
    if interrupt::requested() {
        trouble.interruption.not_started += 1;
        return Ok(StageOutcome::Done("not started (interrupted)".into()));
    }
    let bar = cx.progress.job("figures", 1, "");
    let outcome = figures_stage(cx.plan, &cx.db, &mut trouble.failures);
    match &outcome {
        StageOutcome::Done(what) => bar.finish(what),
        StageOutcome::Failed(why) => bar.finish(format!("failed: {why}")),
        StageOutcome::Skipped(why) => bar.finish(format!("skipped: {why}")),
    }
    Ok(outcome)
}

/// Renders the figures the spec lists, from the database alone (as `moldy figures` would).
fn figures_stage(plan: &Plan, db: &Path, failures: &mut Vec<String>) -> StageOutcome {
    use crate::figures::{render_figures, FigureKind};
    let which: Vec<FigureKind> = plan.spec.figures.iter().filter_map(|f| f.parse().ok()).collect();
    if which.is_empty() {
        return StageOutcome::Done("none listed under `figures:`".into());
    }
    let out = plan.results_dir.join("figures").join(&plan.spec.name);
    match render_figures(db, &plan.spec.name, &out, &which) {
        Ok(r) => {
            for n in &r.notes {
                log(format!("figures: {}: {}", n.figure, n.message));
            }
            StageOutcome::Done(format!("{} drawn, {} skipped, in {}", r.rendered.len(), r.skipped.len(), out.display()))
        }
        Err(e) => {
            let e = crate::error::chain(&e);
            failures.push(format!("figures: {e}"));
            StageOutcome::Failed(e)
        }
    }
}
