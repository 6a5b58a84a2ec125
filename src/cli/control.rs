//! `moldy control`: closed-loop trials of a planner (NEMPC, MPPI or CEM) with given checkpoints on the spec's
//! control task, from the command line, printing IAE and solve times.

use std::fmt::Write as _;

use super::args::ControlArgs;
use crate::control::{LearnedRollout, TrialStatus};
use crate::model::LearnedModel;
use crate::pipeline::{planner_seeds, planner_trials, ControlTask};

/// Runs one trial per model (all in lock-step) and renders the results.
pub fn control(args: &ControlArgs) -> Result<String, crate::Error> {
    let controller = super::flags::controller_flag(args.controller.as_deref());
    let (source, spec) = super::flags::load_spec_with(&args.spec, controller)?;
    let device = crate::pipeline::device::resolve(args.device.unwrap_or(spec.resources.device))?;
    let spec_dir = source.file().parent().unwrap_or(std::path::Path::new("."));
    let task = ControlTask::new(&spec, spec_dir)?;
    // Every checkpoint is checked against the plant's signals before any is used.
    let model = LearnedModel::load(&args.models, device, &(&task.robot).into())?;
    let plant = task.plant.as_ref();
    let c = &spec.control;
    // The study's seeds and noise: the checkpoints of a configuration, in its order, repeat its trials.
    let kind = c.controller;
    let seeds = planner_seeds(&spec, kind, args.models.len());
    let rollout = Box::new(LearnedRollout::for_spec(model, c.precision(kind)));
    let mut go_on = |_, _| std::ops::ControlFlow::Continue(());
    let results = planner_trials(&spec, &task, kind, rollout, &seeds, &mut go_on)?;
    let (candidates, horizon) = c.rollout_shape(kind);
    let mut s = format!(
        "{} on {} ({} steps at {} Hz, {candidates} candidates, horizon {horizon}); IAE sums |x − x_desired| over \
         steps, no dt\n",
        kind.label(),
        plant.name(),
        c.steps(),
        c.rate,
    );
    let _ =
        writeln!(s, "{:<40} {:>10} {:>12} {:>10} {:>10}  state", "model", "IAE", "IAE·dt rad·s", "p50 ms", "max ms");
    let mut failed = 0;
    for (r, path) in results.iter().zip(&args.models) {
        let state = match &r.status {
            TrialStatus::Ok => "ok".to_string(),
            TrialStatus::Failed { step, reason } => {
                failed += 1;
                format!("failed at step {step}: {reason}")
            }
        };
        let name = path.display().to_string();
        let short = if name.len() > 40 { format!("…{}", &name[name.len() - 39..]) } else { name };
        let _ = writeln!(
            s,
            "{short:<40} {:>10.3} {:>12.4} {:>10.2} {:>10.2}  {state}",
            r.iae.total,
            r.iae.total_seconds,
            r.solve.p50 * 1e3,
            r.solve.max * 1e3
        );
        for (name, v) in r.states.iter().zip(&r.iae.per_state) {
            let _ = writeln!(s, "  {name:<38} {v:>10.3}");
        }
    }
    let lockstep = results[0].lockstep;
    let _ = writeln!(
        s,
        "steps on time (≤ {:.1} ms): {:.1}%{}",
        c.period() * 1e3,
        100.0 * results[0].solve.within_period,
        if lockstep > 1 { format!("; each solve served all {lockstep} trials at once") } else { String::new() }
    );
    if failed > 0 {
        return Err(crate::Error::TrialsFailed { report: s, failed });
    }
    Ok(s)
}
