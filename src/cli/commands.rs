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

/// `err` and its causes joined by ": ", each text once: many errors also print their source, and a chain that
/// repeats it ("open database F: file is not a database: file is not a database") buries what went wrong.
pub fn chain_once(err: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in err.chain() {
        let part = cause.to_string();
        if !text.contains(&part) {
            if !text.is_empty() {
                text.push_str(": ");
            }
            text.push_str(&part);
        }
    }
    text
}

/// Prints `err` on stderr, one `error:` line per problem, and returns the exit code it deserves.
pub fn report_error(err: &anyhow::Error) -> u8 {
    let moldy_error = err.chain().find_map(|e| e.downcast_ref::<crate::Error>());
    match moldy_error {
        Some(crate::Error::Spec(errors)) => {
            for e in &errors.0 {
                eprintln!("error: {e}");
            }
            let n = errors.0.len();
            eprintln!("error: the spec has {n} problem{}; nothing was run", if n == 1 { "" } else { "s" });
        }
        _ => eprintln!("error: {}", chain_once(err)),
    }
    moldy_error.map_or(1, crate::Error::exit_code)
}
