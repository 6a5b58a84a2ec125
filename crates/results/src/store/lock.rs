//! `RunLock`: one `moldy run` per results directory. An OS lock on `<results>/moldy.lock` (which the OS drops when
//! the process ends, however it ends, so a stale lock cannot exist), with the holder's pid and host written inside
//! for the error message of whoever comes second.
//!
//! A second run fails at once rather than waiting: runs take hours, so waiting would look like a hang. The file is
//! never deleted (deleting a lock file races with a process that has just opened it); it is emptied on release.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use super::error::StoreError;

/// Held for as long as this value lives; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
}

impl RunLock {
    /// The lock file's name inside a results directory.
    pub const FILE_NAME: &'static str = "moldy.lock";

    /// Takes the lock of `results_dir` (creating the directory if needed), or fails with `StoreError::Locked`
    /// naming the lock file and the pid and host holding it.
    pub fn acquire(results_dir: impl AsRef<Path>) -> Result<RunLock, StoreError> {
        let dir = results_dir.as_ref();
        std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir { dir: dir.to_path_buf(), source })?;
        let path = dir.join(Self::FILE_NAME);
        let io_failed = |source| StoreError::Lock { lock: path.clone(), source };
        let mut file =
            OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io_failed)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                // Best effort: the holder may be between taking the lock and writing who it is.
                let _ = file.read_to_string(&mut text);
                return Err(StoreError::Locked { lock: path, holder: describe_holder(&text) });
            }
            Err(TryLockError::Error(source)) => return Err(io_failed(source)),
        }
        let since = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let stamp = format!("pid={}\nhost={}\nsince={since}\n", std::process::id(), host_name());
        file.set_len(0)
            .and_then(|()| file.seek(SeekFrom::Start(0)))
            .and_then(|_| file.write_all(stamp.as_bytes()))
            .and_then(|()| file.flush())
            .map_err(io_failed)?;
        Ok(RunLock { file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // Empty the file while still holding the lock, so nobody reads a stale holder; closing the file unlocks.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

/// "pid 123 on host lab1 (for 42 s)" from the lock file's `key=value` lines.
fn describe_holder(text: &str) -> String {
    let field = |key: &str| {
        text.lines().find_map(|line| line.strip_prefix(key).and_then(|rest| rest.strip_prefix('='))).map(str::trim)
    };
    let Some(pid) = field("pid") else {
        return "another process (which has not written its pid yet)".to_string();
    };
    let mut holder = format!("pid {pid} on host {}", field("host").unwrap_or("?"));
    let now = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    if let Some(since) = field("since").and_then(|s| s.parse::<u64>().ok()) {
        holder.push_str(&format!(" (for {} s)", now.saturating_sub(since)));
    }
    holder
}

/// This machine's host name, for the lock file and `runs.host`; "unknown" when the system will not say.
pub fn host_name() -> String {
    ["/proc/sys/kernel/hostname", "/etc/hostname"]
        .iter()
        .find_map(|path| std::fs::read_to_string(path).ok())
        .map(|name| name.trim().to_string())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| std::env::var("COMPUTERNAME").ok())
        .filter(|name| !name.is_empty())
        .unwrap_or_else(|| "unknown".to_string())
}

#[cfg(test)]
mod tests {
    use super::super::database::tests::TempDir;
    use super::*;

    #[test]
    fn a_second_holder_is_refused_with_the_first_ones_pid_and_the_lock_frees_on_drop() {
        let dir = TempDir::new("lock");
        let first = RunLock::acquire(&dir.0).unwrap();
        assert_eq!(first.path(), dir.0.join(RunLock::FILE_NAME));
        let stamp = std::fs::read_to_string(first.path()).unwrap();
        assert!(stamp.starts_with(&format!("pid={}\n", std::process::id())), "{stamp}");

        let err = RunLock::acquire(&dir.0).unwrap_err();
        let message = err.to_string();
        assert!(matches!(err, StoreError::Locked { .. }), "{message}");
        assert!(message.contains(&first.path().display().to_string()), "{message}");
        assert!(message.contains(&format!("pid {} on host {}", std::process::id(), host_name())), "{message}");

        drop(first);
        assert_eq!(std::fs::read_to_string(dir.0.join(RunLock::FILE_NAME)).unwrap(), "", "stale holder left behind");
        let again = RunLock::acquire(&dir.0).expect("the lock was not released on drop");
        drop(again);
    }

    #[test]
    fn a_lock_file_left_by_a_dead_process_does_not_block() {
        let dir = TempDir::new("lock-stale");
        // What a killed process leaves: its stamp in the file, but no OS lock (that died with it).
        std::fs::write(dir.0.join(RunLock::FILE_NAME), "pid=999999\nhost=gone\nsince=1\n").unwrap();
        let lock = RunLock::acquire(&dir.0).unwrap();
        let stamp = std::fs::read_to_string(lock.path()).unwrap();
        assert!(stamp.starts_with(&format!("pid={}\n", std::process::id())), "{stamp}");
        assert!(!stamp.contains("gone"), "{stamp}");
    }

    #[test]
    fn holders_are_described_even_half_written() {
        assert_eq!(describe_holder(""), "another process (which has not written its pid yet)");
        assert_eq!(describe_holder("pid=12\nhost=lab\n"), "pid 12 on host lab");
        assert!(describe_holder("pid=12\nhost=lab\nsince=0\n").starts_with("pid 12 on host lab (for "));
    }
}
