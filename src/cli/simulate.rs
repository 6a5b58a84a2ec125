//! `moldy simulate`: the plant's response to a command file, written as CSV with named columns.

use std::fmt::Write as _;

use super::args::SimulateArgs;
use super::commands::load_spec;
use super::flags::{flag, load_spec_with};
use crate::data::Recording;
use crate::error::UsageError;
use crate::spec::DataSpec;

/// Runs the simulation; returns a one-line summary.
pub fn simulate(args: &SimulateArgs) -> Result<String, crate::Error> {
    let (_, mut spec) = load_spec(&args.spec)?;
    // A simulated dataset's period and sub-steps are the keys these flags replace: they are judged as those keys.
    if let (DataSpec::Simulate(_), true) = (&spec.data, args.dt.is_some() || args.substeps.is_some()) {
        let dt = args.dt.map(|v| flag("dt", v, "data.dt"));
        let substeps = args.substeps.map(|v| flag("substeps", v as u64, "data.substeps"));
        spec = load_spec_with(&args.spec, dt.into_iter().chain(substeps))?.1;
    }
    let plant = spec.plant.simulator().ok_or_else(|| crate::pipeline::PipelineError::NoSimulator {
        needed_by: "moldy simulate",
        reason: spec.plant.no_simulator().unwrap_or_default(),
    })?;
    let (spec_dt, spec_substeps) = match &spec.data {
        DataSpec::Simulate(s) => (s.dt, s.substeps),
        DataSpec::File(f) => (f.period * f.stride as f64, 1),
        DataSpec::Recordings(r) => (r.period * r.stride as f64, 1),
    };
    // --x0 has no spec key; it is judged as a state is, before any file is read.
    if let Some((i, v)) = args.x0.iter().flatten().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(UsageError::NotFinite { flag: "--x0", index: i + 1, value: *v }.into());
    }
    let rec = Recording::read(&args.commands, None)?;
    // A schedule written by `moldy schedule` carries its period in its `time` column.
    let file_dt = match rec.columns.iter().position(|c| c == "time").filter(|_| rec.rows() > 1) {
        None => None,
        Some(tc) => {
            let w = rec.columns.len();
            let t: Vec<f64> = (0..rec.rows()).map(|r| rec.data[r * w + tc]).collect();
            let step = t[1] - t[0];
            if let Some(k) = (1..t.len()).find(|&k| ((t[k] - t[k - 1]) - step).abs() > 1e-6 * step.abs().max(1e-12)) {
                let (line, gap) = (rec.lines[k], t[k] - t[k - 1]);
                return Err(UsageError::UnevenTime { file: args.commands.clone(), line, gap, step }.into());
            }
            Some(step)
        }
    };
    let dt = args.dt.or(file_dt).unwrap_or(spec_dt);
    let substeps = args.substeps.unwrap_or(spec_substeps);
    if !(dt.is_finite() && dt > 0.0) || substeps == 0 {
        return Err(UsageError::Step { dt, substeps }.into());
    }
    let x0 = args.x0.clone().unwrap_or_else(|| plant.default_state());
    if x0.len() != plant.state_dim() {
        let states = plant.states().iter().map(|s| s.name.to_string()).collect();
        return Err(UsageError::StateCount { given: x0.len(), plant: plant.name().to_string(), states }.into());
    }
    let mut cols = Vec::new();
    for s in plant.inputs() {
        let c = rec.columns.iter().position(|c| c == s.name).ok_or_else(|| UsageError::NoInputColumn {
            file: args.commands.clone(),
            column: s.name.to_string(),
            plant: plant.name().to_string(),
            inputs: plant.inputs().iter().map(|s| s.name.to_string()).collect(),
            columns: rec.columns.clone(),
        })?;
        cols.push(c);
    }
    let width = rec.columns.len();
    let commands: Vec<f64> =
        (0..rec.rows()).flat_map(|r| cols.iter().map(move |&c| r * width + c)).map(|i| rec.data[i]).collect();
    let states = crate::plant::rollout(plant.as_ref(), &x0, &commands, dt, substeps);
    let (nx, nu) = (plant.state_dim(), plant.input_dim());
    let mut csv = String::from("time");
    for s in plant.states().iter().chain(plant.inputs()) {
        let _ = write!(csv, ",{}", s.name);
    }
    csv.push('\n');
    for t in 0..=rec.rows() {
        let _ = write!(csv, "{}", t as f64 * dt);
        for v in &states[t * nx..(t + 1) * nx] {
            let _ = write!(csv, ",{v}");
        }
        // The final state shows the last command still held (zero-order hold), so the file re-imports cleanly.
        let row = t.min(rec.rows().saturating_sub(1));
        for v in &commands[row * nu..(row + 1) * nu] {
            let _ = write!(csv, ",{v}");
        }
        csv.push('\n');
    }
    super::commands::write_output(&args.out, &csv)?;
    Ok(format!(
        "{}: {} steps of {dt} s of the {} plant written to {}",
        args.commands.display(),
        rec.rows(),
        plant.name(),
        args.out.display()
    ))
}
