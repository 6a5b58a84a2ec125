//! Plain timestamped lines on stderr: they survive pipes, CI logs and `nohup`. While terminal progress bars are up
//! (`progress`), the lines print above them instead of being drawn over.

use std::time::{SystemTime, UNIX_EPOCH};

/// Prints `[HH:MM:SS] message` (UTC) to stderr.
pub fn log(message: impl AsRef<str>) {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (h, m, s) = ((secs / 3600) % 24, (secs / 60) % 60, secs % 60);
    super::progress::print_line(&format!("[{h:02}:{m:02}:{s:02}] {}", message.as_ref()));
}
