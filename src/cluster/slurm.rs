//! `Slurm`: submits batch jobs with `sbatch`, reads their states from `squeue` (and from `sacct` once the
//! controller has forgotten them), cancels with `scancel`. `Queue` shares one `squeue` call among every thread that
//! waits on a job, so that a coordinator waiting on hundreds of jobs asks the controller once per interval.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use super::error::ClusterError;
use crate::spec::SlurmSpec;

/// The sbatch arguments of the spec's job options.
fn sbatch_args(o: &SlurmSpec) -> Vec<String> {
    let mut a = Vec::new();
    if !o.partition.is_empty() {
        a.push(format!("--partition={}", o.partition));
    }
    a.push(format!("--time={}", o.time));
    a.push(format!("--cpus-per-task={}", o.cpus_per_task.max(1)));
    if o.gpus > 0 {
        a.push(format!("--gpus={}", o.gpus));
    }
    if !o.mem.is_empty() {
        a.push(format!("--mem={}", o.mem));
    }
    a.extend(o.extra_args.iter().cloned());
    a
}

/// A Slurm job id as `sbatch --parsable` prints it (the cluster name after `;` dropped).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JobId(pub String);

impl std::fmt::Display for JobId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// A job's state, as Slurm names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobState {
    Pending,
    Running,
    /// Ran to the end with exit code 0.
    Completed,
    /// Ended by Slurm or by its exit code: FAILED, CANCELLED, TIMEOUT, NODE_FAIL, OUT_OF_MEMORY, PREEMPTED,
    /// BOOT_FAIL, DEADLINE, as Slurm spells them.
    Ended(String),
    /// Neither `squeue` nor `sacct` knows the job any more.
    Unknown,
}

impl JobState {
    fn parse(word: &str) -> Self {
        // sacct writes `CANCELLED by 1000`; squeue the bare state.
        let word = word.split_whitespace().next().unwrap_or_default();
        match word {
            "PENDING" | "CONFIGURING" | "REQUEUED" | "REQUEUE_HOLD" | "REQUEUE_FED" | "RESIZING" | "SUSPENDED" => {
                Self::Pending
            }
            "RUNNING" | "COMPLETING" | "STAGE_OUT" | "SIGNALING" | "STOPPED" => Self::Running,
            "COMPLETED" => Self::Completed,
            other => Self::Ended(other.to_string()),
        }
    }

    /// Whether the job will not run (again) on its own.
    pub fn is_over(&self) -> bool {
        !matches!(self, Self::Pending | Self::Running)
    }

    /// The word `moldy status` shows and the database records.
    pub fn word(&self) -> String {
        match self {
            Self::Pending => "PENDING".into(),
            Self::Running => "RUNNING".into(),
            Self::Completed => "COMPLETED".into(),
            Self::Ended(s) => s.clone(),
            Self::Unknown => "UNKNOWN".into(),
        }
    }
}

/// A job's state and Slurm's reason for it (`Resources`, `Priority`, `NonZeroExitCode`, `TimeLimit`, …).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JobStatus {
    pub state: JobState,
    pub reason: String,
}

/// A cluster reached through its commands.
#[derive(Debug, Clone)]
pub struct Slurm {
    options: SlurmSpec,
}

/// How long one Slurm command may take before the controller counts as unreachable.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(60);

impl Slurm {
    /// A client for jobs with `options`: refused when `sbatch` is not on PATH or no controller answers
    /// `scontrol ping`.
    pub fn connect(options: SlurmSpec) -> Result<Self, ClusterError> {
        for command in ["sbatch", "squeue", "scontrol", "scancel"] {
            if !on_path(command) {
                return Err(ClusterError::Missing { command });
            }
        }
        let out = run("scontrol", &["ping".to_string()])?;
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        if !out.status.success() || !text.contains("is UP") {
            let reason = text.split_whitespace().collect::<Vec<_>>().join(" ");
            return Err(ClusterError::NoController {
                reason: if reason.is_empty() { format!("exit status {}", out.status) } else { reason },
            });
        }
        Ok(Self { options })
    }

    /// Asks Slurm whether it would take a job with these options (`sbatch --test-only`), passing its refusal on
    /// (an unknown partition, a time limit over the partition's).
    pub fn check_options(&self) -> Result<(), ClusterError> {
        let mut args = vec!["--test-only".to_string()];
        args.extend(sbatch_args(&self.options));
        args.extend(["--wrap".into(), "true".into()]);
        let out = run("sbatch", &args)?;
        if !out.status.success() {
            return Err(ClusterError::Refused { message: message_of(&out) });
        }
        Ok(())
    }

    /// Submits `script` as job `name`, run in `dir` with its output in `dir/slurm-JOBID.out`.
    pub fn submit(&self, name: &str, dir: &Path, script: &Path) -> Result<JobId, ClusterError> {
        let mut args = vec![
            "--parsable".to_string(),
            format!("--job-name={name}"),
            format!("--chdir={}", dir.display()),
            format!("--output={}", dir.join("slurm-%j.out").display()),
        ];
        args.extend(sbatch_args(&self.options));
        args.push(script.display().to_string());
        let out = run("sbatch", &args)?;
        if !out.status.success() {
            return Err(ClusterError::Command { command: "sbatch".into(), message: message_of(&out) });
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let id = text.trim().split(';').next().unwrap_or_default().trim().to_string();
        if id.is_empty() || !id.chars().all(|c| c.is_ascii_digit() || c == '_') {
            return Err(ClusterError::Command {
                command: "sbatch --parsable".into(),
                message: format!("printed no job id: `{}`", text.trim()),
            });
        }
        Ok(JobId(id))
    }

    /// Cancels job `id`; a job that already ended is no error.
    pub fn cancel(&self, id: &JobId) -> Result<(), ClusterError> {
        let out = run("scancel", std::slice::from_ref(&id.0))?;
        if !out.status.success() {
            return Err(ClusterError::Command { command: format!("scancel {id}"), message: message_of(&out) });
        }
        Ok(())
    }

    /// The states of this user's jobs that the controller still holds (finished ones included, for as long as it
    /// keeps them).
    fn queue(&self) -> Result<HashMap<JobId, JobStatus>, ClusterError> {
        let args = ["-h", "--me", "-t", "all", "-o", "%i|%T|%r"].map(String::from);
        let out = run("squeue", &args)?;
        if !out.status.success() {
            return Err(ClusterError::Command { command: "squeue".into(), message: message_of(&out) });
        }
        Ok(parse_table(&String::from_utf8_lossy(&out.stdout)))
    }

    /// The states the accounting database recorded for `ids`; empty when the cluster keeps no accounting.
    fn accounting(&self, ids: &[JobId]) -> HashMap<JobId, JobStatus> {
        if ids.is_empty() || !on_path("sacct") {
            return HashMap::new();
        }
        let list = ids.iter().map(|i| i.0.as_str()).collect::<Vec<_>>().join(",");
        let args = ["-n", "-P", "-X", "-o", "JobID,State,Reason", "-j", &list].map(String::from);
        match run("sacct", &args) {
            Ok(out) if out.status.success() => parse_table(&String::from_utf8_lossy(&out.stdout)),
            _ => HashMap::new(),
        }
    }
}

/// Rows `id|STATE|reason` by id.
fn parse_table(text: &str) -> HashMap<JobId, JobStatus> {
    text.lines()
        .filter_map(|line| {
            let mut parts = line.trim().splitn(3, '|');
            let id = parts.next()?.trim();
            let state = parts.next()?.trim();
            let reason = parts.next().unwrap_or_default().trim();
            (!id.is_empty()).then(|| {
                let reason = if reason == "None" { String::new() } else { reason.to_string() };
                (JobId(id.to_string()), JobStatus { state: JobState::parse(state), reason })
            })
        })
        .collect()
}

/// The states of many jobs, from one `squeue` per `interval` however many threads ask.
pub struct Queue {
    slurm: Slurm,
    interval: Duration,
    snapshot: Mutex<Option<(Instant, HashMap<JobId, JobStatus>)>>,
}

impl Queue {
    pub fn new(slurm: Slurm, interval: Duration) -> Self {
        Self { slurm, interval, snapshot: Mutex::new(None) }
    }

    pub fn slurm(&self) -> &Slurm {
        &self.slurm
    }

    /// Job `id`'s state, at most `interval` old. A job the controller forgot is looked up in `sacct`, and is
    /// `Unknown` where that has no record either.
    pub fn status(&self, id: &JobId) -> Result<JobStatus, ClusterError> {
        let mut snapshot = self.snapshot.lock().unwrap_or_else(|p| p.into_inner());
        let fresh = snapshot.as_ref().is_some_and(|(at, _)| at.elapsed() < self.interval);
        if !fresh {
            *snapshot = Some((Instant::now(), self.slurm.queue()?));
        }
        let table = &mut snapshot.as_mut().expect("filled above").1;
        if let Some(s) = table.get(id) {
            return Ok(s.clone());
        }
        let status = self
            .slurm
            .accounting(std::slice::from_ref(id))
            .remove(id)
            .unwrap_or(JobStatus { state: JobState::Unknown, reason: String::new() });
        // Remembered until the next refresh, so that other threads do not ask sacct again.
        table.insert(id.clone(), status.clone());
        Ok(status)
    }

    /// Forgets the snapshot: the next `status` asks Slurm.
    pub fn refresh(&self) {
        *self.snapshot.lock().unwrap_or_else(|p| p.into_inner()) = None;
    }
}

fn on_path(command: &str) -> bool {
    std::env::var_os("PATH").is_some_and(|paths| std::env::split_paths(&paths).any(|dir| dir.join(command).is_file()))
}

/// Runs a Slurm command with its output captured, killed after `COMMAND_TIMEOUT` (a controller that is down makes
/// them retry for a long time).
fn run(command: &str, args: &[String]) -> Result<Output, ClusterError> {
    let failed = |message: String| ClusterError::Command { command: command.to_string(), message };
    let mut child = Command::new(command)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| failed(e.to_string()))?;
    // The pipes are read while the command runs: a long answer (squeue with thousands of jobs) would otherwise
    // fill a pipe and block the command until the timeout killed it.
    let stdout = drain(child.stdout.take());
    let stderr = drain(child.stderr.take());
    let started = Instant::now();
    let status = loop {
        match child.try_wait().map_err(|e| failed(e.to_string()))? {
            Some(status) => break status,
            None if started.elapsed() > COMMAND_TIMEOUT => {
                let _ = child.kill();
                let _ = child.wait();
                if command == "scontrol" {
                    return Err(ClusterError::NoController {
                        reason: format!("no answer in {} s", COMMAND_TIMEOUT.as_secs()),
                    });
                }
                return Err(failed(format!(
                    "no answer in {} s; is the Slurm controller up?",
                    COMMAND_TIMEOUT.as_secs()
                )));
            }
            None => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    let joined = |h: std::thread::JoinHandle<Vec<u8>>| h.join().map_err(|_| failed("reading its output failed".into()));
    Ok(Output { status, stdout: joined(stdout)?, stderr: joined(stderr)? })
}

/// A thread that reads `pipe` to its end.
fn drain(pipe: Option<impl Read + Send + 'static>) -> std::thread::JoinHandle<Vec<u8>> {
    std::thread::spawn(move || {
        let mut bytes = Vec::new();
        if let Some(mut pipe) = pipe {
            let _ = pipe.read_to_end(&mut bytes);
        }
        bytes
    })
}

/// Slurm's own words: stderr, else stdout, on one line.
fn message_of(out: &Output) -> String {
    let err = String::from_utf8_lossy(&out.stderr);
    let text = if err.trim().is_empty() { String::from_utf8_lossy(&out.stdout) } else { err };
    let text = text.lines().map(str::trim).filter(|l| !l.is_empty()).collect::<Vec<_>>().join("; ");
    if text.is_empty() {
        format!("exit status {}", out.status)
    } else {
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_long_answer_is_read_whole_while_the_command_runs() {
        // Far more than a pipe holds (64 KiB on Linux) on both streams: a command that waited on its pipes would
        // only end at the timeout, and then as a failure.
        let script = "for i in $(seq 1 20000); do echo \"$i|RUNNING|None\"; echo \"warning $i\" >&2; done";
        let started = Instant::now();
        let out = run("sh", &["-c".to_string(), script.to_string()]).unwrap();
        assert!(out.status.success());
        assert!(started.elapsed() < COMMAND_TIMEOUT, "the command waited on its full pipes");
        let table = parse_table(&String::from_utf8_lossy(&out.stdout));
        assert_eq!(table.len(), 20000);
        assert_eq!(table[&JobId("20000".into())].state, JobState::Running);
        assert_eq!(String::from_utf8_lossy(&out.stderr).lines().count(), 20000);
    }

    #[test]
    fn queue_rows_parse_into_states_and_reasons() {
        let t = parse_table("12|PENDING|Resources\n13_2|RUNNING|None\n14|TIMEOUT|TimeLimit\n15|CANCELLED by 0|\n\n");
        let s = |id: &str| t[&JobId(id.into())].clone();
        assert_eq!(s("12"), JobStatus { state: JobState::Pending, reason: "Resources".into() });
        assert_eq!(s("13_2"), JobStatus { state: JobState::Running, reason: String::new() });
        assert_eq!(s("14").state, JobState::Ended("TIMEOUT".into()));
        assert_eq!(s("15").state, JobState::Ended("CANCELLED".into()));
        assert!(s("14").state.is_over() && !s("12").state.is_over() && JobState::Completed.is_over());
        assert_eq!(t.len(), 4);
    }

    #[test]
    fn options_become_sbatch_arguments() {
        let o = SlurmSpec {
            partition: "gpu".into(),
            time: "2:00:00".into(),
            cpus_per_task: 4,
            gpus: 1,
            mem: "8G".into(),
            extra_args: vec!["--qos=short".into()],
            ..SlurmSpec::default()
        };
        assert_eq!(
            sbatch_args(&o),
            ["--partition=gpu", "--time=2:00:00", "--cpus-per-task=4", "--gpus=1", "--mem=8G", "--qos=short"]
        );
        let plain = SlurmSpec { time: "30".into(), ..SlurmSpec::default() };
        assert_eq!(sbatch_args(&plain), ["--time=30", "--cpus-per-task=1"]);
    }
}
