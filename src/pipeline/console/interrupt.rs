//! Ctrl-C and SIGTERM during `moldy run`. The first asks the run to stop cleanly: running trainings stop at their
//! next epoch and control trials at their next step, their jobs are recorded `interrupted` (so the next run redoes
//! them), and no new job starts. The second ends the process at once, and so does the first if the work has not
//! stopped within [`GRACE`] (a job stuck where it never looks at the flag must not make the signal powerless); the
//! jobs left `running` are what the next run's startup sweep is for.

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::OnceLock;

use crate::pipeline::console::log::log;

/// Set by the first signal; every job looks at it between steps of work.
static STOP: AtomicBool = AtomicBool::new(false);
/// Signals received.
static SIGNALS: AtomicUsize = AtomicUsize::new(0);

/// The exit status of a run that a signal stopped: 128 + SIGINT, what a shell reports for Ctrl-C.
pub const EXIT_CODE: u8 = 130;

/// How long the first signal lets running jobs take to reach their next epoch or step before the process ends
/// anyway: far longer than any one epoch or control step of a study.
pub const GRACE: std::time::Duration = std::time::Duration::from_secs(60);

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
        after(GRACE, || {
            stop_now(&format!("the running jobs did not stop within {} s", GRACE.as_secs()));
        });
    } else {
        stop_now("interrupted again");
    }
}

fn stop_now(why: &str) -> ! {
    crate::pipeline::console::log::clear_terminal();
    log(format!("{why}: stopping now; the next `moldy run` redoes the jobs that were running"));
    // `_exit`, not `exit`: the workers are still inside libtorch, whose static destructors `exit` would run under
    // them. SQLite's WAL keeps the database whole either way.
    moldy_kernels::sys::exit_now(i32::from(EXIT_CODE))
}

/// Runs `then` on a thread of its own once `delay` has passed (if the process still runs); a thread that cannot be
/// started leaves the second signal as the way to stop.
fn after(delay: std::time::Duration, then: impl FnOnce() + Send + 'static) {
    let _ = std::thread::Builder::new().name("moldy-interrupt-grace".into()).spawn(move || {
        std::thread::sleep(delay);
        then();
    });
}

/// Whether a signal asked the run to stop.
pub fn requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// What a step observer answers: stop once Ctrl-C asked for it.
pub(crate) fn stop_if_interrupted() -> ControlFlow<()> {
    if requested() {
        ControlFlow::Break(())
    } else {
        ControlFlow::Continue(())
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_grace_timer_fires_once_its_delay_has_passed_and_not_before() {
        let (tx, rx) = std::sync::mpsc::channel();
        let start = std::time::Instant::now();
        super::after(std::time::Duration::from_millis(200), move || tx.send(std::time::Instant::now()).unwrap());
        let fired = rx.recv_timeout(std::time::Duration::from_secs(10)).expect("the timer fires");
        assert!(fired.duration_since(start) >= std::time::Duration::from_millis(200));
    }
}
