//! `moldy serve`: the dashboard runs as its own binary, `moldy-dashboard` beside this one, which links no libtorch.
//! This process replaces itself with it (same process, same arguments), so what serves holds the dashboard's memory
//! only, not libtorch's and CUDA's. Where that binary is missing (a `moldy` copied alone), it serves from this
//! process, and says why it holds more memory.

use std::path::PathBuf;

use super::args::ServeArgs;

/// The dashboard binary's name.
const DASHBOARD: &str = "moldy-dashboard";

/// Serves `args`' dashboard until Ctrl-C or SIGTERM: by `moldy-dashboard` when it lies beside this executable.
pub fn serve(args: &ServeArgs) -> Result<(), crate::Error> {
    if let Some(binary) = dashboard_binary() {
        let err = replace_with(&binary, args);
        eprintln!("note: could not start {} ({err}); serving from this process instead", binary.display());
    } else {
        eprintln!(
            "note: {DASHBOARD} is not beside this executable; serving from this process, which holds libtorch's memory too"
        );
    }
    let dashboard = crate::serve::Dashboard::open(&args.results.database())?;
    Ok(dashboard.serve(args.bind)?)
}

/// `moldy-dashboard` in this executable's directory, if it is there.
fn dashboard_binary() -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let binary = exe.parent()?.join(DASHBOARD);
    binary.is_file().then_some(binary)
}

/// Replaces this process with `binary` serving `args`; returns only when that failed.
#[cfg(unix)]
fn replace_with(binary: &std::path::Path, args: &ServeArgs) -> std::io::Error {
    use std::os::unix::process::CommandExt;
    std::process::Command::new(binary)
        .arg("--db")
        .arg(args.results.database())
        .arg("--bind")
        .arg(args.bind.to_string())
        .exec()
}

/// Elsewhere there is no exec: the dashboard is served from this process.
#[cfg(not(unix))]
fn replace_with(_binary: &std::path::Path, _args: &ServeArgs) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::Unsupported, "a process cannot replace itself on this system")
}
