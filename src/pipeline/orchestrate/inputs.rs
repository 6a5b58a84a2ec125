//! The files a run will read, checked before anything is written: each file the spec names (located at its key),
//! the recordings its patterns match (listed by the data stage's own function) and the reference CSV, parsed by
//! the control stage's own reader, so that a missing recording or a NaN in the reference is refused by `moldy
//! validate` and at the start of `moldy run`, not at the stage that reads it after others have written results.

use crate::spec::{DataSpec, ExperimentSpec, ReferenceSpec, SpecErrors, SpecSource};

/// Refuses `spec` (read from `source`) when a file its run reads is missing, not a regular file, unreadable or,
/// for the reference, not a table of finite values within the plant's bounds.
pub fn check_inputs(source: &SpecSource, spec: &ExperimentSpec) -> Result<(), crate::Error> {
    let dir = source.file().parent().unwrap_or(std::path::Path::new("."));
    let problems = crate::spec::check_inputs(spec, dir);
    if !problems.is_empty() {
        let errors = problems.into_iter().map(|p| source.error_at(&p.field, p.message)).collect();
        return Err(SpecErrors(errors).into());
    }
    if let DataSpec::Recordings(r) = &spec.data {
        // A pattern that matches nothing, or two sessions of one name, is the `files` key's fault.
        let files = crate::data::recording_files(r, dir).map_err(|e| {
            let reason = match e {
                crate::data::DataError::Glob { pattern, reason } => format!("`{pattern}` {reason}"),
                other => other.to_string(),
            };
            SpecErrors::from(source.error_at("data.files", reason))
        })?;
        for file in files {
            if let Some(reason) = crate::spec::readable_file(&file) {
                return Err(SpecErrors::from(source.error_at("data.files", reason)).into());
            }
        }
    }
    if spec.plant.no_simulator().is_none() && matches!(spec.control.reference, ReferenceSpec::File(_)) {
        crate::pipeline::work::control_task::Task::new(spec, dir)?;
    }
    Ok(())
}
