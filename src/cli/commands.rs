//! Glue between parsed arguments and the library: loading a spec with its overrides, and printing errors.

use crate::spec::{ExperimentSpec, SpecSource};

use super::args::SpecArgs;

/// Reads, parses and checks the spec named on the command line, with its `--set` overrides applied.
pub fn load_spec(args: &SpecArgs) -> Result<(SpecSource, ExperimentSpec), crate::Error> {
    super::flags::load_spec_with(args, [])
}

/// Writes a command's output file atomically; a failure names the file.
pub(super) fn write_output(path: &std::path::Path, text: &str) -> Result<(), crate::Error> {
    crate::util::hash::write_atomic(path, text.as_bytes())
        .map_err(|source| crate::Error::on_path("write", path, source))
}

/// Prints `err` on stderr, one `error:` line per problem, and returns the exit code it deserves: that of the first
/// [`crate::Error`] in its chain, 1 for an error that is none.
pub fn report_error(err: &(dyn std::error::Error + 'static)) -> u8 {
    let mut chain = std::iter::successors(Some(err), |e| e.source());
    let moldy_error = chain.find_map(|e| e.downcast_ref::<crate::Error>());
    match moldy_error {
        Some(crate::Error::Spec(errors)) => {
            for e in &errors.0 {
                eprintln!("error: {e}");
            }
            let n = errors.0.len();
            eprintln!("error: the spec has {n} problem{}; nothing was run", if n == 1 { "" } else { "s" });
        }
        // Each error says what failed and leaves why to its source, so the chain says each part once.
        _ => eprintln!("error: {}", crate::error::chain(err)),
    }
    moldy_error.map_or(1, crate::Error::exit_code)
}
