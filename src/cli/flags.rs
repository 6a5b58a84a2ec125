//! Command-line flags that set a spec key (`moldy emulate --duration` sets `emulator.duration`, `moldy simulate
//! --dt` and `--substeps` set `data.dt` and `data.substeps`, `--controller` sets `control.controller`): each is
//! applied as an override of its key before the spec is checked, so the key's own check judges the flag's value
//! and a message names the flag, not the file.

use serde_yaml::Value;

use super::args::SpecArgs;
use crate::spec::{ExperimentSpec, Override, SpecErrors, SpecSource};

/// The override `--NAME VALUE` makes of spec key `path`.
pub(super) fn flag(name: &str, value: impl Into<serde_yaml::Number> + std::fmt::Display, path: &str) -> Override {
    let shown = format!("--{name} {value}");
    Override::flag(shown, path, Value::Number(value.into()))
}

/// The override `--controller NAME` makes of `control.controller` (`moldy control` and `moldy live`), if given.
pub(super) fn controller_flag(name: Option<&str>) -> Option<Override> {
    name.map(|n| Override::flag(format!("--controller {n}"), "control.controller", Value::String(n.into())))
}

/// Reads, parses and checks the spec named on the command line with its `--set` overrides, then `flags`, applied.
pub(super) fn load_spec_with(
    args: &SpecArgs,
    flags: impl IntoIterator<Item = Override>,
) -> Result<(SpecSource, ExperimentSpec), crate::Error> {
    let mut overrides =
        args.set.iter().map(|raw| Override::parse(raw)).collect::<Result<Vec<_>, _>>().map_err(SpecErrors::from)?;
    overrides.extend(flags);
    let source = SpecSource::read(&args.spec).map_err(SpecErrors::from)?.with_overrides(overrides);
    let spec = source.load()?;
    Ok((source, spec))
}
