//! Plain timestamped lines on stderr: they survive pipes, CI logs and `nohup`. While terminal progress bars are up
//! (`progress`), the lines print above them instead of being drawn over.

use std::sync::{Mutex, PoisonError};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use indicatif::MultiProgress;

/// Prints `[HH:MM:SS] message` (UTC) to stderr.
pub fn log(message: impl AsRef<str>) {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (h, m, s) = ((secs / 3600) % 24, (secs / 60) % 60, secs % 60);
    print_line(&format!("[{h:02}:{m:02}:{s:02}] {}", message.as_ref()));
}

/// The bars of the terminal-mode `Progress` alive, if any. `log()` prints above them through it: a line written
/// straight to stderr would be drawn over by the next redraw.
pub(crate) static TERMINAL: Mutex<Option<MultiProgress>> = Mutex::new(None);

/// When the last line was printed: a run's heartbeat speaks only after a silence.
static LAST_LINE: Mutex<Option<Instant>> = Mutex::new(None);

/// The time since the last line any part of the process printed (`None` before the first).
pub(crate) fn since_last_line() -> Option<std::time::Duration> {
    LAST_LINE.lock().unwrap_or_else(PoisonError::into_inner).map(|t| t.elapsed())
}

/// Prints one finished line on stderr, above the bars when there are some.
fn print_line(line: &str) {
    *LAST_LINE.lock().unwrap_or_else(PoisonError::into_inner) = Some(Instant::now());
    let terminal = TERMINAL.lock().unwrap_or_else(PoisonError::into_inner).clone();
    match terminal {
        Some(multi) if multi.println(line).is_ok() => {}
        _ => eprintln!("{line}"),
    }
}

/// Makes `log()` print above `bars` until `clear_terminal`.
pub(crate) fn show_above(bars: MultiProgress) {
    *TERMINAL.lock().unwrap_or_else(PoisonError::into_inner) = Some(bars);
}

/// Takes the bars off the terminal, for a process about to end without unwinding (a second Ctrl-C).
pub(crate) fn clear_terminal() {
    if let Some(multi) = TERMINAL.lock().unwrap_or_else(PoisonError::into_inner).take() {
        let _ = multi.clear();
    }
}
