//! What a run shows and hears: timestamped log lines (`log`), progress bars on a terminal and plain lines when
//! piped (`progress`), and Ctrl-C or SIGTERM (`interrupt`).

pub mod interrupt;
pub mod log;
pub mod progress;
