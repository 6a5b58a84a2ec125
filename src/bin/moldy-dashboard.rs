//! `moldy-dashboard`: the read-only web dashboard over a results database, in a process that links the results
//! crate alone, never libtorch. `moldy serve` replaces itself with this binary when it lies beside it.

use std::process::ExitCode;

use clap::Parser;

use moldy_results::cli::DashboardCli;
use moldy_results::serve::Dashboard;
use moldy_results::util::chain;

fn main() -> ExitCode {
    let cli = DashboardCli::parse();
    // A file that is not a moldy database is refused (exit 2) before anything listens.
    let dashboard = match Dashboard::open(&cli.serve.results.database()) {
        Ok(dashboard) => dashboard,
        Err(e) => return fail(&e, if e.is_bad_input() { 2 } else { 1 }),
    };
    match dashboard.serve(cli.serve.bind) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(&e, 1),
    }
}

/// Prints `err`'s whole chain on stderr, as moldy prints its errors, and exits with `code`.
fn fail(err: &dyn std::error::Error, code: u8) -> ExitCode {
    eprintln!("error: {}", chain(err));
    ExitCode::from(code)
}
