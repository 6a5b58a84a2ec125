//! The one way these tests start `moldy`: the real executable in a test's directory, as a user's shell starts it
//! (without `LD_LIBRARY_PATH`: the binary finds libtorch by its RUNPATH), run to its end, bounded in time, or in the
//! background; signals to it; and the check that it refused an input, built on them.

use std::io::Read;
use std::path::Path;
use std::process::{Child, ChildStderr, Command, Stdio};
use std::time::Duration;

use super::Scratch;

/// How a `moldy` run ended: its exit code (-1 for a signal) and its output.
pub struct Run {
    pub code: i32,
    pub stdout: String,
    pub stderr: String,
}

/// `moldy args` in `dir`, as a user's shell would start it; every run below starts from this.
pub fn moldy_command(dir: &Path, args: &[&str]) -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_moldy"));
    command.args(args).current_dir(dir).env_remove("LD_LIBRARY_PATH");
    command
}

/// `moldy args` in `dir`, run to its end.
pub fn moldy_in(dir: &Path, args: &[&str]) -> Run {
    let out = moldy_command(dir, args).output().expect("moldy runs");
    Run {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

/// `moldy args` in the repository (where `experiments/` is).
pub fn moldy(args: &[&str]) -> Run {
    moldy_in(Path::new(env!("CARGO_MANIFEST_DIR")), args)
}

pub fn seconds(s: f64) -> Duration {
    Duration::from_secs_f64(s)
}

/// A child process of a test (an emulator, a stand-in robot, a master), killed by its pid when the test ends,
/// however it ends.
pub struct Killed(pub Child);

impl Killed {
    /// Waits up to `limit` for it to end by itself: its exit code, or `None` while it still runs.
    pub fn wait_for(&mut self, limit: Duration) -> Option<i32> {
        let deadline = std::time::Instant::now() + limit;
        loop {
            if let Some(status) = self.0.try_wait().expect("wait") {
                return Some(status.code().unwrap_or(-1));
            }
            if std::time::Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `moldy args` in `dir` with `envs`; killed, and the test failed, if it runs past `limit`.
pub fn moldy_within(dir: &Path, args: &[&str], envs: &[(&str, String)], limit: Duration) -> Run {
    let mut child = Killed(
        moldy_command(dir, args)
            .envs(envs.iter().map(|(k, v)| (k, v)))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("moldy starts"),
    );
    fn drain(mut pipe: impl Read + Send + 'static) -> std::thread::JoinHandle<String> {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            text
        })
    }
    let (stdout, stderr) = (drain(child.0.stdout.take().unwrap()), drain(child.0.stderr.take().unwrap()));
    let code = child.wait_for(limit);
    drop(child);
    let run = Run { code: code.unwrap_or(-1), stdout: stdout.join().unwrap(), stderr: stderr.join().unwrap() };
    assert!(code.is_some(), "moldy {args:?} ran past {limit:?}; killed:\n{}\n{}", run.stdout, run.stderr);
    run
}

/// `moldy args` started in `dir` with `envs`, in the background, its output to `dir/<log>`.
pub fn spawn_moldy(dir: &Path, log: &str, args: &[&str], envs: &[(&str, String)]) -> Killed {
    let file = std::fs::File::create(dir.join(log)).unwrap();
    let child = moldy_command(dir, args)
        .envs(envs.iter().map(|(k, v)| (k, v)))
        .stdout(file.try_clone().unwrap())
        .stderr(file)
        .spawn()
        .expect("moldy starts");
    Killed(child)
}

/// Starts `moldy args` in `dir`, with its log to read line by line.
pub fn spawn_logging(dir: &Path, args: &[&str], stdout: Stdio) -> (Child, std::io::BufReader<ChildStderr>) {
    let mut child = moldy_command(dir, args).stdout(stdout).stderr(Stdio::piped()).spawn().unwrap();
    let stderr = std::io::BufReader::new(child.stderr.take().unwrap());
    (child, stderr)
}

/// SIGKILL's number, as `ExitStatusExt::signal` reports it.
pub const SIGKILL: i32 = 9;

/// Sends signal `name` (`INT`, `TERM`, `KILL`) to process `pid` with the system's `kill`.
pub fn send_signal(pid: u32, name: &str) {
    let status = Command::new("kill").args(["-s", name, &pid.to_string()]).status().expect("kill runs");
    assert!(status.success(), "kill -s {name} {pid}: {status}");
}

/// Runs `moldy args` in a scratch directory holding `spec.yaml` (and what `prepare` puts there); checks that it
/// refused them as bad input: exit 2, within `seconds` (a hang is killed and fails), and everything in the
/// directory as it was (see [`Scratch::snapshot`]). The run, for its message.
pub fn refused_in(spec: &[u8], args: &[&str], seconds: u64, prepare: impl FnOnce(&Scratch)) -> Run {
    let dir = Scratch::new();
    std::fs::write(dir.0.join("spec.yaml"), spec).unwrap();
    prepare(&dir);
    let before = dir.snapshot();
    let run = moldy_within(&dir.0, args, &[], Duration::from_secs(seconds));
    let shown: String = String::from_utf8_lossy(spec).chars().take(400).collect();
    assert_eq!(run.code, 2, "expected exit 2 for moldy {args:?} on {shown:?}; stderr:\n{}", run.stderr);
    assert!(dir.snapshot() == before, "moldy {args:?} must leave the directory as it was: {:?}", dir.files());
    run
}

/// `moldy validate spec.yaml extra…` on `spec`, checked as [`refused_in`] checks it.
pub fn refused(spec: &str, extra: &[&str]) -> Run {
    let mut args = vec!["validate", "spec.yaml"];
    args.extend_from_slice(extra);
    refused_in(spec.as_bytes(), &args, 60, |_| {})
}
