//! `moldy schedule`: the spec's data-collection schedule written as a commands CSV.

use super::args::ScheduleArgs;
use super::commands::load_spec;
use crate::error::UsageError;
use crate::spec::DataSpec;

/// Writes the schedule; returns a one-line summary.
pub fn schedule(args: &ScheduleArgs) -> Result<String, crate::Error> {
    let (_, spec) = load_spec(&args.spec)?;
    let robot = spec.plant.robot();
    let s = &spec.schedule;
    let period = if s.period > 0.0 {
        s.period
    } else {
        match &spec.data {
            DataSpec::Simulate(d) => d.dt,
            DataSpec::File(f) => f.period,
            DataSpec::Recordings(r) => r.period,
        }
    };
    let mut rng = crate::util::rng::Rng::new(spec.seed).fork(crate::util::rng::streams::SCHEDULE);
    let commands = crate::data::schedule(s, &robot, period, &mut rng)
        .map_err(|reason| UsageError::Schedule { spec: args.spec.spec.clone(), reason })?;
    let csv = crate::data::schedule_csv(&commands, &robot, period);
    super::commands::write_output(&args.out, &csv)?;
    Ok(format!(
        "{} rows of {} inputs ({} s at {period} s, steps held {}–{} s) written to {}",
        commands.len() / robot.input_dim().max(1),
        robot.input_dim(),
        s.duration,
        s.hold_min,
        s.hold_max,
        args.out.display()
    ))
}
