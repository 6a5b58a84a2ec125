//! `moldy live` and `moldy emulate`: the command line onto `live::live` and `live::emulate`.

use super::args::{EmulateArgs, LiveArgs};
use crate::live::{Drive, LiveRequest};

/// Runs one live trial; the report, and whether the watchdog or a failure stopped it.
pub fn live(args: &LiveArgs) -> Result<(String, bool), crate::Error> {
    let controller = super::flags::controller_flag(args.controller.as_deref());
    let (source, spec) = super::flags::load_spec_with(&args.spec, controller)?;
    let spec_dir = source.file().parent().unwrap_or(std::path::Path::new("."));
    let drive = match (&args.configuration, &args.model, args.pid, &args.schedule, &args.out) {
        (_, _, true, _, _) => Drive::Pid,
        (_, _, _, Some(file), Some(out)) => Drive::Schedule { file: file.clone(), out: out.clone() },
        (None, None, _, _, _) => return Err(crate::error::UsageError::NothingToDrive.into()),
        (configuration, model, _, _, _) => {
            Drive::Planner { configuration: configuration.clone(), checkpoint: model.clone() }
        }
    };
    let device = crate::pipeline::device::resolve(args.device.unwrap_or(spec.resources.device))?;
    let report = crate::live::live(&LiveRequest {
        spec: &spec,
        spec_dir,
        results: &args.results.results,
        database: args.results.database(),
        drive,
        device,
    })?;
    Ok((report.text, report.failed))
}

/// Runs the emulator; a summary of what it did.
pub fn emulate(args: &EmulateArgs) -> Result<String, crate::Error> {
    let duration = args.duration.map(|d| super::flags::flag("duration", d, "emulator.duration"));
    let (_, spec) = super::flags::load_spec_with(&args.spec, duration)?;
    // The flag is the spec's `emulator.duration` now, checked as that key.
    let r = crate::live::emulate(&spec, None)?;
    Ok(format!(
        "emulated {:.1} s: {} physics steps, {} states sent, {} dropped, {} commands ({} malformed)",
        r.seconds, r.physics_steps, r.states_sent, r.states_dropped, r.commands, r.bad_commands
    ))
}
