//! Where a run's jobs are computed: here (`Executor::Local`), or as Slurm jobs (`Executor::Slurm`) that run
//! `moldy worker` on a node sharing the results directory.
//!
//! A remote job is a directory under `results/slurm/`: the coordinator writes `job.cbor` (the resolved spec and
//! the `Work`) and `job.sh`, and submits it; the worker writes its artifacts (checkpoints) and then `result.cbor`,
//! atomically, listing each artifact's sha256, which the coordinator checks before it records anything. A tuning
//! group's worker asks the coordinator about every epoch it reports (`reports/N.cbor`, answered by
//! `decisions/N.cbor`), so the study, and every ASHA decision, stays with the coordinator.
//!
//! Each submission is a row of `slurm_jobs` (the coordinator is the database's only writer): a restarted
//! coordinator finds the job of the same work still queued or running and waits for it instead of submitting it
//! again, and ingests what finished meanwhile. Slurm's own endings (failed, cancelled, timeout, node failure, out
//! of memory) are recorded with its reason and submitted again up to `retries` times.

use std::path::{Path, PathBuf};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use crate::cluster::{JobId, JobState, JobStatus, Queue, Slurm};
use crate::pipeline::console::interrupt;
use crate::pipeline::console::log::log;
use crate::pipeline::error::{Ended, PipelineError};
use crate::pipeline::work::job::{
    exchange_file, read_cbor, to_cbor, write_cbor, write_file, Done, JobFile, Judge, Report, ResultFile, Work,
    DECISIONS, FILE_FORMAT, JOB_FILE, PROBE_ANSWER, PROBE_TOKEN, REPORTS, RESULT_FILE,
};
use crate::spec::{DeviceChoice, ExperimentSpec, SlurmSpec};
use crate::store::{SlurmJobRow, Store};
use crate::util::hash::{sha256_file, sha256_hex};

/// Where a run's jobs are computed.
pub enum Executor {
    Local,
    Slurm(Box<SlurmExecutor>),
}

impl Executor {
    /// The Slurm executor, when the jobs go to Slurm.
    pub fn remote(&self) -> Option<&SlurmExecutor> {
        match self {
            Executor::Local => None,
            Executor::Slurm(s) => Some(s),
        }
    }
}

/// How long a completed job's result may trail Slurm's word that it ended (a network filesystem's attribute
/// cache). A job that failed wrote none; one Slurm forgot may have, so it gets a few looks.
fn grace(state: &JobState) -> Duration {
    match state {
        JobState::Completed => Duration::from_secs(20),
        JobState::Unknown => QUEUE_INTERVAL * 3,
        _ => Duration::from_millis(500),
    }
}
/// How often the queue is asked.
const QUEUE_INTERVAL: Duration = Duration::from_secs(1);
/// How long Slurm may not answer before the jobs waiting on it fail.
const QUEUE_OUTAGE: Duration = Duration::from_secs(300);

/// Jobs to Slurm, waited for and checked.
pub struct SlurmExecutor {
    queue: Queue,
    spec: SlurmSpec,
    /// `results/slurm`.
    dir: PathBuf,
    database: PathBuf,
    exe: PathBuf,
    /// The resolved spec, as every job file carries it.
    spec_yaml: String,
    spec_dir: PathBuf,
    /// The results directory as an absolute path, as the workers are given it.
    results_dir: PathBuf,
    /// The results directory as this run names it (relative, perhaps), as it records paths.
    run_results_dir: PathBuf,
    device: DeviceChoice,
    slots: Slots,
}

/// Connects to the cluster and checks the job options with Slurm, writing nothing: `sbatch` missing, no
/// controller, or options Slurm refuses (an unknown partition: its own message) are bad input.
pub fn connect(spec: &SlurmSpec) -> Result<Slurm, crate::Error> {
    let slurm = Slurm::connect(spec.clone())?;
    slurm.check_options()?;
    Ok(slurm)
}

/// `moldy run --dry-run`'s check of the executor: Slurm's commands, its controller and the job options, as a run
/// checks them first (the probe job, which needs a results directory, is left to the run).
pub fn check_executor(spec: &ExperimentSpec) -> Result<(), crate::Error> {
    match &spec.resources.executor {
        crate::spec::ExecutorSpec::Slurm(s) => connect(s).map(drop),
        crate::spec::ExecutorSpec::Local(_) => Ok(()),
    }
}

/// A shell-quoted word.
fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

impl SlurmExecutor {
    /// The executor of `plan`'s run, on a cluster `connect` reached.
    pub fn new(
        plan: &crate::pipeline::plan::Plan,
        spec: &SlurmSpec,
        slurm: Slurm,
        device: DeviceChoice,
    ) -> Result<Self, crate::Error> {
        let exe = std::env::current_exe().map_err(|e| crate::Error::System {
            action: "find the moldy binary for the workers",
            reason: e.to_string(),
        })?;
        let results_dir = std::path::absolute(&plan.results_dir).unwrap_or_else(|_| plan.results_dir.clone());
        let spec_dir = std::path::absolute(&plan.spec_dir).unwrap_or_else(|_| plan.spec_dir.clone());
        Ok(Self {
            queue: Queue::new(slurm, QUEUE_INTERVAL),
            spec: spec.clone(),
            dir: results_dir.join("slurm"),
            database: std::path::absolute(&plan.database).unwrap_or_else(|_| plan.database.clone()),
            exe,
            spec_yaml: serde_yaml::to_string(&plan.spec).unwrap_or_default(),
            spec_dir,
            results_dir,
            run_results_dir: plan.results_dir.clone(),
            device,
            slots: Slots::new(spec.max_jobs.max(1)),
        })
    }

    /// Shows, with one small job, that the workers see the results directory and can run this moldy binary:
    /// refused as bad input when the probe ends without answering.
    pub fn probe(&self) -> Result<(), crate::Error> {
        let nonce = sha256_hex(format!("{}-{:?}", std::process::id(), std::time::SystemTime::now()).as_bytes());
        let dir = self.dir.join(format!("probe-{}", &nonce[..12]));
        write_file(&dir.join(PROBE_TOKEN), nonce.as_bytes())?;
        let script = self.write_script(&dir, "--probe ")?;
        let result = self.await_probe(&dir, &script, &nonce);
        let _ = std::fs::remove_dir_all(&dir);
        result
    }

    fn await_probe(&self, dir: &Path, script: &Path, nonce: &str) -> Result<(), crate::Error> {
        let id = self.queue.slurm().submit("moldy-probe", dir, script)?;
        self.queue.refresh();
        let mut outage = None;
        log(format!("slurm: probe job {id} checks that the workers see {}", self.results_dir.display()));
        let started = Instant::now();
        let expected = sha256_hex(nonce.as_bytes());
        let mut ended: Option<(Instant, JobStatus)> = None;
        loop {
            if let Ok(answer) = std::fs::read_to_string(dir.join(PROBE_ANSWER)) {
                if answer.trim() == expected {
                    return Ok(());
                }
            }
            if interrupt::requested() {
                let _ = self.queue.slurm().cancel(&id);
                return Err(crate::Error::Interrupted);
            }
            if started.elapsed().as_secs_f64() > self.spec.probe_timeout {
                let _ = self.queue.slurm().cancel(&id);
                return Err(PipelineError::ProbeTimeout { job: id.0.clone(), seconds: self.spec.probe_timeout }.into());
            }
            let Some(status) = self.status(&id, &mut outage)? else {
                std::thread::sleep(QUEUE_INTERVAL);
                continue;
            };
            if !status.state.is_over() {
                ended = None;
            } else {
                let (at, status) = ended.get_or_insert((Instant::now(), status));
                if at.elapsed() > grace(&status.state) {
                    let out = std::fs::read_to_string(dir.join(format!("slurm-{id}.out"))).unwrap_or_default();
                    return Err(PipelineError::ProbeUnseen {
                        results_dir: self.results_dir.clone(),
                        exe: self.exe.clone(),
                        job: id.0.clone(),
                        ended: Ended { state: status.state.word(), reason: status.reason.clone() },
                        output: out,
                    }
                    .into());
                }
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Computes `work` (job `job_key` of the database) on the cluster: re-attaches to a submission of the same work
    /// that is still queued, running or unread, else submits it; answers its reports with `judge`; retries what
    /// Slurm ended without a result. `bar` shows the queue state.
    pub fn run(
        &self,
        run: crate::store::RunId,
        job_key: &str,
        work: Work,
        judge: &mut Judge,
        bar: &crate::pipeline::console::progress::JobBar,
    ) -> Result<Done, crate::Error> {
        let kind = work.kind();
        let file = JobFile {
            format: FILE_FORMAT,
            spec: self.spec_yaml.clone(),
            spec_dir: self.spec_dir.clone(),
            results_dir: self.results_dir.clone(),
            device: self.device,
            threads: self.spec.cpus_per_task.max(1),
            work,
        };
        let bytes = to_cbor(&file)?;
        let work_key = format!("{kind}-{}", &sha256_hex(&bytes)[..16]);
        let _slot = self.slots.take();
        let mut store = Store::open(&self.database)?;
        let mut memo = Memo::default();
        let mut failures = 0;
        let latest = store.latest_slurm_job(&work_key)?;
        let mut attempt = latest.as_ref().map_or(0, |r| r.attempt);
        let mut current = match latest {
            Some(row) if !row.ingested && !ended_badly(&row.state) => {
                log(format!("slurm: {job_key}: re-attached to job {} ({})", row.slurm_id, row.state));
                Some(row)
            }
            _ => None,
        };
        loop {
            let row = match current.take() {
                Some(row) => row,
                None => {
                    attempt += 1;
                    let dir = self.dir.join(format!("{work_key}-{attempt}"));
                    let _ = std::fs::remove_dir_all(&dir);
                    // The bytes the work key is the hash of.
                    write_file(&dir.join(JOB_FILE), &bytes)?;
                    let script = self.write_script(&dir, "")?;
                    let id = self.queue.slurm().submit(&format!("moldy-{kind}"), &dir, &script)?;
                    // The snapshot may predate the job: the next look asks Slurm again.
                    self.queue.refresh();
                    let row = SlurmJobRow {
                        work_key: work_key.clone(),
                        attempt,
                        job_key: job_key.to_string(),
                        slurm_id: id.0.clone(),
                        kind: kind.to_string(),
                        dir: dir.display().to_string(),
                        state: "PENDING".into(),
                        reason: None,
                        ingested: false,
                    };
                    store.put_slurm_job(run, &row)?;
                    row
                }
            };
            bar.set(0, format!("Slurm job {} {}", row.slurm_id, row.state.to_lowercase()));
            let waited = self.wait(&mut store, &row, judge, &mut memo, bar);
            if let Err(e) = &waited {
                // A job the coordinator gave up on (its reports could not be judged, the database failed) would
                // wait for decisions until its time limit; one it was stopped from waiting on stays queued.
                if !matches!(e, crate::Error::Interrupted) {
                    let _ = self.queue.slurm().cancel(&JobId(row.slurm_id.clone()));
                }
            }
            match waited? {
                Ok(result) => {
                    check_artifacts(&result, &row)?;
                    store.ingest_slurm_job(&row.work_key, row.attempt)?;
                    return result
                        .outcome
                        .map_err(|message| PipelineError::Remote { key: row.work_key.clone(), message }.into());
                }
                Err(status) => {
                    failures += 1;
                    let ended = Ended { state: status.state.word(), reason: status.reason };
                    if failures > self.spec.retries {
                        return Err(PipelineError::NoResult {
                            job: row.slurm_id.clone(),
                            ended,
                            attempts: failures,
                            retries: self.spec.retries,
                            output_dir: row.dir.clone(),
                        }
                        .into());
                    }
                    log(format!(
                        "slurm: {job_key}: Slurm job {} ended {ended} without a result; submitting it again",
                        row.slurm_id
                    ));
                }
            }
        }
    }

    /// Waits for job `row`: its result, or the status it ended with when it left none.
    fn wait(
        &self,
        store: &mut Store,
        row: &SlurmJobRow,
        judge: &mut Judge,
        memo: &mut Memo,
        bar: &crate::pipeline::console::progress::JobBar,
    ) -> Result<Result<ResultFile, JobStatus>, crate::Error> {
        let dir = PathBuf::from(&row.dir);
        let id = JobId(row.slurm_id.clone());
        let mut recorded = (row.state.clone(), row.reason.clone().unwrap_or_default());
        let mut next = 0;
        let mut ended: Option<Instant> = None;
        let mut outage = None;
        loop {
            if interrupt::requested() {
                // Left in the queue: `moldy run` again re-attaches to it.
                return Err(crate::Error::Interrupted);
            }
            if let Some(result) = read_cbor::<ResultFile>(&dir.join(RESULT_FILE))? {
                store.update_slurm_job(&row.work_key, row.attempt, "COMPLETED", None)?;
                return Ok(Ok(result));
            }
            let mut answered = false;
            while let Some(reports) = read_cbor::<Vec<Report>>(&exchange_file(&dir, REPORTS, next))? {
                let decisions = memo.judge(next, &reports, judge)?;
                let path = exchange_file(&dir, DECISIONS, next);
                if !path.exists() {
                    write_cbor(&path, &decisions)?;
                }
                next += 1;
                answered = true;
            }
            let Some(status) = self.status(&id, &mut outage)? else {
                std::thread::sleep(QUEUE_INTERVAL);
                continue;
            };
            let now = (status.state.word(), status.reason.clone());
            if now != recorded {
                store.update_slurm_job(
                    &row.work_key,
                    row.attempt,
                    &now.0,
                    Some(now.1.as_str()).filter(|r| !r.is_empty()),
                )?;
                bar.set(0, format!("Slurm job {id} {}", now.0.to_lowercase()));
                recorded = now;
            }
            if !status.state.is_over() {
                ended = None;
            } else {
                let at = *ended.get_or_insert_with(Instant::now);
                if at.elapsed() > grace(&status.state) {
                    return Ok(Err(status));
                }
            }
            std::thread::sleep(Duration::from_millis(if answered { 2 } else { 25 }));
        }
    }

    /// Writes `dir/job.sh`, which runs `moldy worker OPTIONS DIR` (`options`: empty, or `--probe `).
    fn write_script(&self, dir: &Path, options: &str) -> Result<PathBuf, crate::Error> {
        let script = dir.join("job.sh");
        let body = format!(
            "#!/bin/sh\nexec {} worker {options}{}\n",
            quote(&self.exe.display().to_string()),
            quote(&dir.display().to_string())
        );
        write_file(&script, body.as_bytes())?;
        Ok(script)
    }

    /// Job `id`'s status; `None` while Slurm cannot be asked (a controller restarting), which fails the wait only
    /// once it has lasted `QUEUE_OUTAGE`.
    fn status(&self, id: &JobId, outage: &mut Option<Instant>) -> Result<Option<JobStatus>, crate::Error> {
        match self.queue.status(id) {
            Ok(status) => {
                *outage = None;
                Ok(Some(status))
            }
            Err(e) => {
                let since = *outage.get_or_insert_with(|| {
                    log(format!("slurm: cannot read the queue ({e}); waiting for it"));
                    Instant::now()
                });
                if since.elapsed() > QUEUE_OUTAGE {
                    return Err(e.into());
                }
                Ok(None)
            }
        }
    }

    /// A path a worker wrote under the results directory, as this run names it, so that the rows of a Slurm run
    /// are those of a local one.
    pub fn run_path(&self, path: &Path) -> PathBuf {
        path.strip_prefix(&self.results_dir).map_or_else(|_| path.to_path_buf(), |rest| self.run_results_dir.join(rest))
    }

    /// A path of this run as a worker, in another directory, opens it.
    pub fn worker_path(&self, path: &Path) -> PathBuf {
        std::path::absolute(path).unwrap_or_else(|_| path.to_path_buf())
    }
}

/// Whether a recorded state is an ending without a result (the next run submits the work again).
fn ended_badly(state: &str) -> bool {
    !matches!(state, "PENDING" | "RUNNING" | "COMPLETED" | "UNKNOWN")
}

/// Checks that the artifacts a result names are the files the worker wrote.
fn check_artifacts(result: &ResultFile, row: &SlurmJobRow) -> Result<(), crate::Error> {
    for (path, sha) in &result.artifacts {
        let found =
            sha256_file(path).map_err(|source| crate::Error::Io { action: "read", path: path.clone(), source })?;
        if &found != sha {
            return Err(PipelineError::ArtifactChanged {
                job: row.slurm_id.clone(),
                file: path.clone(),
                found,
                written: sha.clone(),
            }
            .into());
        }
    }
    Ok(())
}

/// The decisions given so far to a work's reports, by sequence number: a resubmitted job reports the same values
/// again, and must hear the same answers without the study hearing the reports twice.
#[derive(Default)]
struct Memo {
    given: Vec<(Vec<Report>, Vec<bool>)>,
}

impl Memo {
    fn judge(&mut self, n: usize, reports: &[Report], judge: &mut Judge) -> Result<Vec<bool>, crate::Error> {
        if let Some((seen, decisions)) = self.given.get(n) {
            if seen.as_slice() == reports {
                return Ok(decisions.clone());
            }
            return Err(PipelineError::ReportsDiffer { report: n }.into());
        }
        let decisions = judge(reports)?;
        self.given.push((reports.to_vec(), decisions.clone()));
        Ok(decisions)
    }
}

/// A counting semaphore: at most `max_jobs` jobs queued or running at once.
struct Slots {
    free: Mutex<usize>,
    freed: Condvar,
}

impl Slots {
    fn new(n: usize) -> Self {
        Self { free: Mutex::new(n), freed: Condvar::new() }
    }

    fn take(&self) -> SlotGuard<'_> {
        let mut free = self.free.lock().unwrap_or_else(|p| p.into_inner());
        while *free == 0 {
            free = self.freed.wait(free).unwrap_or_else(|p| p.into_inner());
        }
        *free -= 1;
        SlotGuard(self)
    }
}

struct SlotGuard<'a>(&'a Slots);

impl Drop for SlotGuard<'_> {
    fn drop(&mut self) {
        *self.0.free.lock().unwrap_or_else(|p| p.into_inner()) += 1;
        self.0.freed.notify_one();
    }
}

/// The worker's side of a tuning job's reports: writes each batch and waits for the coordinator's decisions.
pub fn ask_coordinator(dir: &Path) -> impl FnMut(&[Report]) -> Result<Vec<bool>, crate::Error> + '_ {
    let mut n = 0;
    move |reports: &[Report]| {
        write_cbor(&exchange_file(dir, REPORTS, n), &reports.to_vec())?;
        let path = exchange_file(dir, DECISIONS, n);
        let mut pause = Duration::from_millis(1);
        // Bounded by the job's own time limit: Slurm ends a worker whose coordinator never comes back.
        loop {
            if interrupt::requested() {
                return Err(crate::Error::Interrupted);
            }
            if let Some(decisions) = read_cbor::<Vec<bool>>(&path)? {
                n += 1;
                return Ok(decisions);
            }
            std::thread::sleep(pause);
            pause = (pause * 2).min(Duration::from_millis(50));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cbor_keeps_every_float_bit_for_bit() {
        let values = vec![f64::NAN, f64::INFINITY, -0.0, 0.1 + 0.2, f64::MIN_POSITIVE / 3.0];
        let dir = crate::test_dir::TempDir::new("executor-cbor");
        let path = dir.0.join("x.cbor");
        write_cbor(&path, &values).unwrap();
        let back: Vec<f64> = read_cbor(&path).unwrap().unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&values));
        assert!(read_cbor::<Vec<f64>>(&dir.0.join("absent.cbor")).unwrap().is_none());
    }

    #[test]
    fn a_resubmitted_job_hears_the_first_answers_and_the_study_hears_each_report_once() {
        let mut memo = Memo::default();
        let mut heard = Vec::new();
        let mut judge = |r: &[Report]| -> Result<Vec<bool>, crate::Error> {
            heard.extend_from_slice(r);
            Ok(r.iter().map(|r| r.value > 1.0).collect())
        };
        let a = [Report { number: 0, step: 1, value: 0.5 }, Report { number: 1, step: 1, value: 2.0 }];
        assert_eq!(memo.judge(0, &a, &mut judge).unwrap(), [false, true]);
        assert_eq!(memo.judge(0, &a, &mut judge).unwrap(), [false, true]);
        let b = [Report { number: 0, step: 1, value: 0.7 }];
        assert!(memo.judge(0, &b, &mut judge).is_err());
        assert_eq!(heard.len(), 2);
    }

    #[test]
    fn slots_bound_the_jobs_in_flight() {
        let slots = std::sync::Arc::new(Slots::new(2));
        let peak = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let now = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let threads: Vec<_> = (0..6)
            .map(|_| {
                let (slots, peak, now) = (slots.clone(), peak.clone(), now.clone());
                std::thread::spawn(move || {
                    let _slot = slots.take();
                    let n = now.fetch_add(1, std::sync::atomic::Ordering::SeqCst) + 1;
                    peak.fetch_max(n, std::sync::atomic::Ordering::SeqCst);
                    std::thread::sleep(Duration::from_millis(20));
                    now.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
                })
            })
            .collect();
        for t in threads {
            t.join().unwrap();
        }
        assert_eq!(peak.load(std::sync::atomic::Ordering::SeqCst), 2);
    }

    #[test]
    fn shell_words_are_quoted() {
        assert_eq!(quote("/a b/it's"), r"'/a b/it'\''s'");
    }
}
