//! The run and job lifecycle on `Store`: a `moldy run` is recorded, its jobs begin, finish (inside the transaction
//! that writes their results, `Tx::finish_job`) or fail, and jobs left running by a process that is gone become
//! `interrupted` so that the next run redoes them. A job recorded `done` is never redone.

use rusqlite::{params, OptionalExtension};

use super::database::Store;
use super::error::StoreError;
use super::lock::RunLock;
use super::records::{JobKind, JobState, NewRun, RunId, RunState};
use super::transaction::NOW;

impl Store {
    /// Records the start of a `moldy run` (creating its experiment on first use) and returns its id.
    pub fn begin_run(&mut self, run: &NewRun) -> Result<RunId, StoreError> {
        let action = format!("record a run of experiment `{}`", run.experiment);
        let file = self.file().to_path_buf();
        self.transaction(|tx| {
            let tx = tx.raw_conn();
            tx.execute(
                "INSERT INTO experiments (name, description) VALUES (?1, ?2)
                 ON CONFLICT (name) DO UPDATE SET description = coalesce(excluded.description, description)",
                params![run.experiment, run.description],
            )
            .map_err(StoreError::sql(&file, &action))?;
            tx.query_row(
                "INSERT INTO runs (experiment_id, spec, spec_hash, git_revision, moldy_version, libtorch_version,
                     device, host, pid, cpu, kernels)
                 VALUES ((SELECT id FROM experiments WHERE name = ?1), ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11)
                 RETURNING id",
                params![
                    run.experiment,
                    run.spec,
                    run.spec_hash,
                    run.git_revision,
                    run.moldy_version,
                    run.libtorch_version,
                    run.device,
                    run.host,
                    std::process::id(),
                    run.cpu,
                    run.kernels
                ],
                |row| row.get(0),
            )
            .map_err(StoreError::sql(&file, &action))
        })
    }

    /// Records how run `run` ended (`error` says why it failed).
    pub fn finish_run(&mut self, run: RunId, state: RunState, error: Option<&str>) -> Result<(), StoreError> {
        let changed = self.write(&format!("record the end of run {run}"), |conn| {
            conn.execute(
                &format!("UPDATE runs SET state = ?2, error = ?3, finished = {NOW} WHERE id = ?1"),
                params![run, state, error],
            )
        })?;
        if changed == 0 {
            return Err(StoreError::NoSuchRun { file: self.file().to_path_buf(), action: "finish run", run: run.0 });
        }
        Ok(())
    }

    /// Records that run `run` skipped `stage`, and why.
    pub fn skip_stage(&mut self, run: RunId, stage: &str, reason: &str) -> Result<(), StoreError> {
        self.write(&format!("record the skipped stage {stage} of run {run}"), |conn| {
            conn.execute(
                "INSERT INTO skipped_stages (run_id, stage, reason) VALUES (?1, ?2, ?3)
                 ON CONFLICT (run_id, stage) DO UPDATE SET reason = excluded.reason",
                params![run, stage, reason],
            )
        })?;
        Ok(())
    }

    /// Records the jobs run `run` plans as `pending` (those already recorded, in any state, are left alone), so
    /// that `status` can count what is still to do. Returns how many were new.
    pub fn plan_jobs(&mut self, run: RunId, jobs: &[(&str, JobKind)]) -> Result<usize, StoreError> {
        let file = self.file().to_path_buf();
        self.transaction(|tx| {
            let conn = tx.raw_conn();
            let mut insert = conn
                .prepare(
                    "INSERT INTO jobs (key, experiment_id, kind, state, run_id)
                     SELECT ?1, experiment_id, ?2, 'pending', id FROM runs WHERE id = ?3
                     ON CONFLICT (key) DO NOTHING",
                )
                .map_err(StoreError::sql(&file, format!("plan the jobs of run {run}")))?;
            let mut new = 0;
            for &(key, kind) in jobs {
                new += insert
                    .execute(params![key, kind, run])
                    .map_err(StoreError::sql(&file, format!("plan job `{key}` of run {run}")))?;
            }
            Ok(new)
        })
    }

    /// The recorded state of job `key`, `None` if it was never recorded.
    pub fn job_state(&self, key: &str) -> Result<Option<JobState>, StoreError> {
        self.conn()
            .query_row("SELECT state FROM jobs WHERE key = ?1", [key], |row| row.get(0))
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read job `{key}`")))
    }

    /// Marks job `key` running as part of `run`: a new key is inserted; a pending, failed, interrupted or stale
    /// running one is reset (error cleared, attempts counted) and the rows its earlier attempt left are deleted. A
    /// `done` job is refused with `StoreError::JobDone`, and a key recorded with another kind with `JobKind`.
    pub fn begin_job(&mut self, key: &str, kind: JobKind, run: RunId) -> Result<(), StoreError> {
        self.transaction(|tx| tx.begin_job(key, kind, run))
    }

    /// Marks running job `key` failed with `error` (in its own transaction: the failed job's results, if any were
    /// being written, were rolled back).
    pub fn fail_job(&mut self, key: &str, error: &str) -> Result<(), StoreError> {
        self.transaction(|tx| tx.fail_job(key, error))
    }

    /// Undoes job `key` and its sub-jobs (`key/…`, e.g. a train job's `seed-NN` models) for `moldy run --force`:
    /// their result rows are deleted, tuning trials included, and so are the control jobs that ran their models
    /// (what was measured with a model that is redone is stale); all of those jobs become `pending`, so the next
    /// `begin_job` starts them afresh. One IMMEDIATE transaction: a crash leaves the job as it was or reset whole.
    /// Dataset rows stay: they are keyed by content and the redo writes them again. Returns how many jobs it reset.
    pub fn reset_job(&mut self, key: &str) -> Result<usize, StoreError> {
        let file = self.file().to_path_buf();
        let action = format!("reset job `{key}`");
        self.transaction(|tx| {
            let conn = tx.raw_conn();
            let sql = |e| StoreError::sql(&file, &action)(e);
            // A family is a job and its sub-jobs. Keys are built from hashes, so a `/` boundary cannot be forged.
            let family = |root: &str| -> Result<Vec<String>, StoreError> {
                let mut stmt = conn
                    .prepare_cached(
                        "SELECT key FROM jobs WHERE key = ?1 OR substr(key, 1, length(?1) + 1) = ?1 || '/' ORDER BY key",
                    )
                    .map_err(sql)?;
                let keys = stmt.query_map([root], |row| row.get(0)).map_err(sql)?;
                keys.collect::<Result<_, _>>().map_err(sql)
            };
            let own = family(key)?;
            // Control jobs that used this family's models: each is reset as a whole family (`control/<hash>`).
            let mut users: Vec<String> = Vec::new();
            {
                let mut stmt = conn
                    .prepare_cached(
                        "SELECT DISTINCT c.job_key FROM control_trials c JOIN models m ON m.id = c.model_id
                         WHERE m.job_key = ?1",
                    )
                    .map_err(sql)?;
                for model_job in &own {
                    let rows = stmt.query_map([model_job], |row| row.get::<_, String>(0)).map_err(sql)?;
                    for trial_job in rows {
                        let trial_job = trial_job.map_err(sql)?;
                        let root = trial_job.rsplit_once('/').map_or(trial_job.as_str(), |(parent, _)| parent);
                        for k in family(root)? {
                            if !users.contains(&k) && !own.contains(&k) {
                                users.push(k);
                            }
                        }
                    }
                }
            }
            // Users first: their trials reference this family's models.
            for k in users.iter().chain(&own) {
                tx.clear_job_rows(k)?;
                conn.execute(
                    "UPDATE jobs SET state = 'pending', error = NULL, started = NULL, finished = NULL, seconds = NULL
                     WHERE key = ?1",
                    [k],
                )
                .map_err(sql)?;
            }
            Ok(users.len() + own.len())
        })
    }

    /// Marks run `run` and its jobs still running `interrupted` (on Ctrl-C). Returns how many jobs that stopped.
    pub fn mark_interrupted(&mut self, run: RunId) -> Result<usize, StoreError> {
        self.write(&format!("mark run {run} interrupted"), |conn| {
            let jobs = conn.execute(
                &format!(
                    "UPDATE jobs SET state = 'interrupted', error = 'interrupted', finished = {NOW},
                         seconds = (julianday({NOW}) - julianday(started)) * 86400.0
                     WHERE run_id = ?1 AND state = 'running'"
                ),
                [run],
            )?;
            conn.execute(
                &format!("UPDATE runs SET state = 'interrupted', finished = {NOW} WHERE id = ?1 AND state = 'running'"),
                [run],
            )?;
            Ok(jobs)
        })
    }

    /// The startup sweep: with the results directory's lock held, no other process can be running jobs here, so
    /// every job (and run) still recorded `running` was left so by a process that died. They become `interrupted`,
    /// to be redone; their end time stays unknown (null). Call it after acquiring `lock` and before `begin_run`.
    /// Returns how many jobs it marked.
    pub fn sweep_interrupted(&mut self, lock: &RunLock) -> Result<usize, StoreError> {
        let _ = lock; // Only proof that the caller holds the lock.
        self.write("mark jobs left running by a dead process interrupted", |conn| {
            let jobs = conn.execute(
                "UPDATE jobs SET state = 'interrupted',
                     error = coalesce((SELECT 'left running by run ' || r.id || ' (pid ' || r.pid || ' on '
                                           || r.host || '), which ended without finishing it'
                                       FROM runs r WHERE r.id = jobs.run_id),
                                      'left running by a moldy process that ended')
                 WHERE state = 'running'",
                [],
            )?;
            conn.execute(
                "UPDATE runs SET state = 'interrupted', error = 'the process ended without recording how'
                 WHERE state = 'running'",
                [],
            )?;
            Ok(jobs)
        })
    }

    /// Runs `f` in one IMMEDIATE transaction, mapping any failure to `StoreError::Sql` with `action`.
    fn write<T>(
        &mut self,
        action: &str,
        f: impl FnOnce(&rusqlite::Connection) -> rusqlite::Result<T>,
    ) -> Result<T, StoreError> {
        let file = self.file().to_path_buf();
        self.transaction(|tx| f(tx.raw_conn()).map_err(StoreError::sql(&file, action)))
    }
}

#[cfg(test)]
mod tests {
    use super::super::database::tests::TempDir;
    use super::*;

    fn new_run(experiment: &str) -> NewRun {
        NewRun {
            experiment: experiment.into(),
            description: Some("a test".into()),
            spec: "name: test\n".into(),
            spec_hash: "abc123".into(),
            git_revision: Some("0123456789abcdef".into()),
            moldy_version: "0.1.0".into(),
            libtorch_version: None,
            device: "cpu".into(),
            host: "testhost".into(),
            cpu: None,
            kernels: None,
        }
    }

    #[test]
    fn a_job_goes_from_running_to_done_and_is_never_begun_again() {
        let dir = TempDir::new("job-life");
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run("e")).unwrap();
        assert_eq!(store.job_state("k").unwrap(), None);
        store.begin_job("k", JobKind::Train, run).unwrap();
        assert_eq!(store.job_state("k").unwrap(), Some(JobState::Running));
        store.transaction(|tx| tx.finish_job("k", 1.5)).unwrap();
        assert_eq!(store.job_state("k").unwrap(), Some(JobState::Done));

        let err = store.begin_job("k", JobKind::Train, run).unwrap_err();
        assert!(matches!(err, StoreError::JobDone { .. }), "{err}");
        assert_eq!(store.job_state("k").unwrap(), Some(JobState::Done));
        let err = store.transaction(|tx| tx.finish_job("k", 2.0)).unwrap_err();
        assert!(err.to_string().contains("the job is done, not running"), "{err}");
        let seconds: f64 =
            store.conn().query_row("SELECT seconds FROM jobs WHERE key = 'k'", [], |row| row.get(0)).unwrap();
        assert_eq!(seconds, 1.5);
    }

    #[test]
    fn failed_and_interrupted_jobs_are_begun_again_and_counted() {
        let dir = TempDir::new("job-retry");
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run("e")).unwrap();
        store.begin_job("a", JobKind::Tune, run).unwrap();
        store.fail_job("a", "out of memory").unwrap();
        let (state, error): (JobState, String) = store
            .conn()
            .query_row("SELECT state, error FROM jobs WHERE key = 'a'", [], |row| Ok((row.get(0)?, row.get(1)?)))
            .unwrap();
        assert_eq!((state, error.as_str()), (JobState::Failed, "out of memory"));
        assert!(store.fail_job("a", "again").is_err(), "a failed job is not running");

        let err = store.begin_job("a", JobKind::Train, run).unwrap_err();
        assert!(matches!(err, StoreError::JobKind { .. }), "{err}");

        store.begin_job("a", JobKind::Tune, run).unwrap();
        assert_eq!(store.mark_interrupted(run).unwrap(), 1);
        assert_eq!(store.job_state("a").unwrap(), Some(JobState::Interrupted));
        let run_state: RunState =
            store.conn().query_row("SELECT state FROM runs WHERE id = ?1", [run], |row| row.get(0)).unwrap();
        assert_eq!(run_state, RunState::Interrupted);

        let run2 = store.begin_run(&new_run("e")).unwrap();
        store.begin_job("a", JobKind::Tune, run2).unwrap();
        let (attempts, error, run_id): (i64, Option<String>, RunId) = store
            .conn()
            .query_row("SELECT attempts, error, run_id FROM jobs WHERE key = 'a'", [], |row| {
                Ok((row.get(0)?, row.get(1)?, row.get(2)?))
            })
            .unwrap();
        assert_eq!((attempts, error, run_id), (3, None, run2));
    }

    #[test]
    fn the_startup_sweep_interrupts_what_a_dead_process_left_running() {
        let dir = TempDir::new("sweep");
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run("e")).unwrap();
        store.begin_job("left", JobKind::Train, run).unwrap();
        store.begin_job("ok", JobKind::Train, run).unwrap();
        store.transaction(|tx| tx.finish_job("ok", 1.0)).unwrap();
        drop(store); // the "process" dies without finishing `left` or the run

        let lock = RunLock::acquire(&dir.0).unwrap();
        let mut store = Store::open(dir.db()).unwrap();
        assert_eq!(store.sweep_interrupted(&lock).unwrap(), 1);
        assert_eq!(store.job_state("left").unwrap(), Some(JobState::Interrupted));
        assert_eq!(store.job_state("ok").unwrap(), Some(JobState::Done));
        let error: String =
            store.conn().query_row("SELECT error FROM jobs WHERE key = 'left'", [], |row| row.get(0)).unwrap();
        assert!(error.contains(&format!("run {run} (pid {}", std::process::id())), "{error}");
        let finished: Option<String> =
            store.conn().query_row("SELECT finished FROM jobs WHERE key = 'left'", [], |row| row.get(0)).unwrap();
        assert_eq!(finished, None, "when a dead process stopped is unknown");
        let state: RunState =
            store.conn().query_row("SELECT state FROM runs WHERE id = ?1", [run], |row| row.get(0)).unwrap();
        assert_eq!(state, RunState::Interrupted);
        assert_eq!(store.sweep_interrupted(&lock).unwrap(), 0);
    }

    #[test]
    fn planned_jobs_are_pending_and_planning_again_keeps_their_state() {
        let dir = TempDir::new("plan");
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run("e")).unwrap();
        assert_eq!(store.plan_jobs(run, &[("d", JobKind::Dataset), ("t", JobKind::Train)]).unwrap(), 2);
        store.begin_job("d", JobKind::Dataset, run).unwrap();
        store.transaction(|tx| tx.finish_job("d", 0.1)).unwrap();
        assert_eq!(store.plan_jobs(run, &[("d", JobKind::Dataset), ("t", JobKind::Train)]).unwrap(), 0);
        assert_eq!(store.job_state("d").unwrap(), Some(JobState::Done));
        assert_eq!(store.job_state("t").unwrap(), Some(JobState::Pending));
        store.finish_run(run, RunState::Finished, None).unwrap();
        assert!(matches!(
            store.finish_run(RunId(999), RunState::Failed, Some("x")),
            Err(StoreError::NoSuchRun { run: 999, .. })
        ));
        assert!(matches!(store.begin_job("z", JobKind::Train, RunId(999)), Err(StoreError::NoSuchRun { .. })));
    }

    #[test]
    fn concurrent_writers_with_immediate_transactions_never_fail_busy() {
        let dir = TempDir::new("concurrent");
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run("e")).unwrap();
        drop(store);
        const JOBS: usize = 60;
        let writers: Vec<_> = (0..3)
            .map(|w| {
                let file = dir.db();
                std::thread::spawn(move || -> Result<(), StoreError> {
                    let mut store = Store::open(&file)?;
                    for j in 0..JOBS {
                        let key = format!("w{w}-j{j}");
                        // Read, then write, inside one transaction each: the pattern that fails with BUSY_SNAPSHOT
                        // under DEFERRED transactions.
                        store.begin_job(&key, JobKind::Train, run)?;
                        store.transaction(|tx| {
                            assert_eq!(tx.job_state(&key)?, Some(JobState::Running));
                            tx.finish_job(&key, j as f64)
                        })?;
                        if j % 7 == 0 {
                            store.fail_job(&key, "never").unwrap_err();
                        }
                    }
                    Ok(())
                })
            })
            .collect();
        // A reader alongside, which must never be blocked or see partial work.
        let reader = {
            let file = dir.db();
            std::thread::spawn(move || {
                let store = Store::open_read_only(&file).unwrap();
                for _ in 0..50 {
                    let running: i64 = store
                        .conn()
                        .query_row("SELECT count(*) FROM jobs WHERE state NOT IN ('running', 'done')", [], |r| r.get(0))
                        .unwrap();
                    assert_eq!(running, 0);
                }
            })
        };
        for w in writers {
            w.join().unwrap().unwrap();
        }
        reader.join().unwrap();
        let store = Store::open_read_only(dir.db()).unwrap();
        let done: i64 =
            store.conn().query_row("SELECT count(*) FROM jobs WHERE state = 'done'", [], |r| r.get(0)).unwrap();
        assert_eq!(done as usize, 3 * JOBS);
    }
}
