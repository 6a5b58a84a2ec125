//! Ctrl-C and SIGTERM during `moldy run`. The first asks the run to stop cleanly: running trainings stop at their
//! next epoch and control trials at their next step, their jobs are recorded `interrupted` (so the next run redoes
//! them), and no new job starts. The second ends the process at once; the jobs it left `running` are what the next
//! run's startup sweep is for.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::OnceLock;

use super::log::log;

/// Set by the first signal; every job looks at it between steps of work.
static STOP: AtomicBool = AtomicBool::new(false);
/// Signals received.
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// The exit status of a run that a signal stopped: 128 + SIGINT, what a shell reports for Ctrl-C.
pub const EXIT_CODE: u8 = 130;

/// Installs the handler (once per process; later calls do nothing).
pub fn catch_interrupts() -> Result<(), crate::Error> {
    static INSTALLED: OnceLock<Result<(), String>> = OnceLock::new();
    INSTALLED
        .get_or_init(|| ctrlc::set_handler(on_signal).map_err(|e| e.to_string()))
        .clone()
        .map_err(|reason| crate::Error::System { action: "catch Ctrl-C and SIGTERM", reason })
}

/// Runs on ctrlc's own thread, so it may print and exit.
fn on_signal() {
    if SIGNALS.fetch_add(1, Ordering::SeqCst) == 0 {
        STOP.store(true, Ordering::SeqCst);
        log("interrupted: finishing running jobs, starting no new ones (Ctrl-C again to stop now)");
    } else {
        super::log::clear_terminal();
        log("interrupted again: stopping now; the next `moldy run` redoes the jobs that were running");
        // `_exit`, not `exit`: the workers are still inside libtorch, whose static destructors `exit` would run
        // under them. SQLite's WAL keeps the database whole either way.
        moldy_kernels::sys::exit_now(i32::from(EXIT_CODE))
    }
}

/// Whether a signal asked the run to stop.
pub fn requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// What a step observer answers: stop once Ctrl-C asked for it.
pub(super) fn stop_if_interrupted() -> ControlFlow<()> {
    if requested() {
        ControlFlow::Break(())
    } else {
        ControlFlow::Continue(())
    }
}
