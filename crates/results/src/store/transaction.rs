//! `Tx`: an open IMMEDIATE transaction (from `Store::transaction`) and every write of results. A job writes all its
//! rows and `finish_job` in one `Tx`, so a job is either done with all its results or not done with none.
//!
//! Re-recording is idempotent: each row is keyed by its job (or by its natural key, e.g. a tuning trial's level and
//! number) and written with an upsert, and `begin_job` clears what an unfinished earlier attempt left behind.

use std::path::Path;

use rusqlite::{params, OptionalExtension, Transaction};

use super::error::StoreError;
use super::records::{
    floats_to_json, ControlTrialRecord, DatasetRecord, EpochRow, HparamSource, JobKind, JobState, ModelRecord,
    OpenLoopRecord, RecordedTrial, RunId, TrajectoryTable, TrialId, TuningReport, TuningTrialRecord,
};
use super::rows::read_trials;

/// SQLite's clock, as the schema's timestamps are written.
pub(super) const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

pub struct Tx<'a> {
    tx: Transaction<'a>,
    file: &'a Path,
}

impl<'a> Tx<'a> {
    pub(super) fn new(tx: Transaction<'a>, file: &'a Path) -> Tx<'a> {
        Tx { tx, file }
    }

    pub(super) fn commit(self) -> Result<(), StoreError> {
        self.tx.commit().map_err(StoreError::sql(self.file, "commit a transaction"))
    }

    /// The transaction's connection, for the sibling modules' statements.
    pub(super) fn raw_conn(&self) -> &rusqlite::Connection {
        &self.tx
    }

    fn err(&self, action: impl Into<String>) -> impl FnOnce(rusqlite::Error) -> StoreError {
        StoreError::sql(self.file, action)
    }

    pub fn job_state(&self, key: &str) -> Result<Option<JobState>, StoreError> {
        Ok(self.job_row(key)?.map(|(_, state, _)| state))
    }

    /// The job's kind, state and experiment.
    fn job_row(&self, key: &str) -> Result<Option<(String, JobState, i64)>, StoreError> {
        self.tx
            .query_row("SELECT kind, state, experiment_id FROM jobs WHERE key = ?1", [key], |row| {
                Ok((row.get(0)?, row.get(1)?, row.get(2)?))
            })
            .optional()
            .map_err(self.err(format!("read job `{key}`")))
    }

    /// The experiment of a job that is running; results may only be recorded for such a job, which catches a
    /// pipeline writing for a job it never began (or one already done).
    fn running_job(&self, key: &str, action: &'static str) -> Result<i64, StoreError> {
        match self.job_row(key)? {
            Some((_, JobState::Running, experiment)) => Ok(experiment),
            other => Err(StoreError::NotRunning {
                file: self.file.to_path_buf(),
                action,
                key: key.to_string(),
                found: other.map_or_else(|| "not recorded".to_string(), |(_, state, _)| state.to_string()),
            }),
        }
    }

    fn model_id(&self, model_job: &str, action: &str) -> Result<i64, StoreError> {
        self.tx
            .query_row("SELECT id FROM models WHERE job_key = ?1", [model_job], |row| row.get(0))
            .optional()
            .map_err(self.err(action))?
            .ok_or_else(|| StoreError::NoSuchModel {
                file: self.file.to_path_buf(),
                action: action.to_string(),
                model_job: model_job.to_string(),
            })
    }

    /// Starts (or restarts) job `key` as part of `run`: see `Store::begin_job`.
    pub(super) fn begin_job(&self, key: &str, kind: JobKind, run: RunId) -> Result<(), StoreError> {
        let experiment: i64 = self
            .tx
            .query_row("SELECT experiment_id FROM runs WHERE id = ?1", [run], |row| row.get(0))
            .optional()
            .map_err(self.err(format!("begin job `{key}`")))?
            .ok_or_else(|| StoreError::NoSuchRun { file: self.file.to_path_buf(), action: "begin job", run: run.0 })?;
        match self.job_row(key)? {
            None => {
                self.tx
                    .execute(
                        &format!(
                            "INSERT INTO jobs (key, experiment_id, kind, state, attempts, started, run_id)
                             VALUES (?1, ?2, ?3, 'running', 1, {NOW}, ?4)"
                        ),
                        params![key, experiment, kind, run],
                    )
                    .map_err(self.err(format!("begin job `{key}`")))?;
            }
            Some((_, JobState::Done, _)) => {
                return Err(StoreError::JobDone { file: self.file.to_path_buf(), key: key.to_string() });
            }
            Some((recorded, _, _)) if recorded != kind.as_str() => {
                return Err(StoreError::JobKind {
                    file: self.file.to_path_buf(),
                    key: key.to_string(),
                    recorded,
                    requested: kind.to_string(),
                });
            }
            Some(_) => {
                self.tx
                    .execute(
                        &format!(
                            "UPDATE jobs SET state = 'running', error = NULL, attempts = attempts + 1, started = {NOW},
                                 finished = NULL, seconds = NULL, run_id = ?2
                             WHERE key = ?1"
                        ),
                        params![key, run],
                    )
                    .map_err(self.err(format!("begin job `{key}`")))?;
                // Tuning trials stay: an interrupted study resumes from them (`resume_study`).
                self.clear_rows(key, false)?;
            }
        }
        Ok(())
    }

    /// Marks running job `key` done after `seconds` of work. Call it in the transaction that writes the job's results.
    pub fn finish_job(&self, key: &str, seconds: f64) -> Result<(), StoreError> {
        self.running_job(key, "finish")?;
        self.tx
            .execute(
                &format!("UPDATE jobs SET state = 'done', error = NULL, finished = {NOW}, seconds = ?2 WHERE key = ?1"),
                params![key, seconds],
            )
            .map_err(self.err(format!("finish job `{key}`")))?;
        Ok(())
    }

    /// Marks running job `key` failed with `error`; its time is measured from its start.
    pub(super) fn fail_job(&self, key: &str, error: &str) -> Result<(), StoreError> {
        self.running_job(key, "fail")?;
        self.tx
            .execute(
                &format!(
                    "UPDATE jobs SET state = 'failed', error = ?2, finished = {NOW},
                         seconds = (julianday({NOW}) - julianday(started)) * 86400.0
                     WHERE key = ?1"
                ),
                params![key, error],
            )
            .map_err(self.err(format!("fail job `{key}`")))?;
        Ok(())
    }

    /// Deletes every result row recorded under job `key` (epochs and choices go with their trials and models).
    /// Datasets are kept: they are keyed by content, and a redo writes the same row again.
    pub fn clear_job_rows(&self, key: &str) -> Result<(), StoreError> {
        self.clear_rows(key, true)
    }

    fn clear_rows(&self, key: &str, with_trials: bool) -> Result<(), StoreError> {
        let tables = ["trajectories", "tuning_choices", "open_loop", "control_trials", "models", "tuning_trials"];
        for table in &tables[..if with_trials { tables.len() } else { tables.len() - 1 }] {
            self.tx
                .execute(&format!("DELETE FROM {table} WHERE job_key = ?1"), [key])
                .map_err(self.err(format!("clear table `{table}` of job `{key}`")))?;
        }
        Ok(())
    }

    /// Records dataset `record.key` as made by job `job_key` (again, if it already is).
    pub fn put_dataset(&self, job_key: &str, record: &DatasetRecord) -> Result<(), StoreError> {
        self.running_job(job_key, "record the dataset of")?;
        self.tx
            .execute(
                &format!(
                    "INSERT INTO datasets (key, job_key, path, manifest_sha256, train_rows, validation_rows, source)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7)
                     ON CONFLICT (key) DO UPDATE SET job_key = excluded.job_key, path = excluded.path,
                         manifest_sha256 = excluded.manifest_sha256, train_rows = excluded.train_rows,
                         validation_rows = excluded.validation_rows, source = excluded.source, created = {NOW}"
                ),
                params![
                    record.key,
                    job_key,
                    record.path,
                    record.manifest_sha256,
                    record.train_rows,
                    record.validation_rows,
                    record.source
                ],
            )
            .map_err(self.err(format!("record dataset `{}` of job `{job_key}`", record.key)))?;
        Ok(())
    }

    /// Records a tuning trial of job `job_key`, or updates it (same level and number) as its state changes; the
    /// trial keeps its id, so its epochs stay attached.
    pub fn put_tuning_trial(&self, job_key: &str, record: &TuningTrialRecord) -> Result<TrialId, StoreError> {
        let experiment = self.running_job(job_key, "record a tuning trial of")?;
        self.tx
            .query_row(
                &format!(
                    "INSERT INTO tuning_trials (experiment_id, job_key, level, number, params, state, epochs,
                         pruned_at, objective, error, seconds, finished, training_path)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11,
                         CASE WHEN ?6 = 'running' THEN NULL ELSE {NOW} END, ?12)
                     ON CONFLICT (experiment_id, level, number) DO UPDATE SET job_key = excluded.job_key,
                         params = excluded.params, state = excluded.state, epochs = excluded.epochs,
                         pruned_at = excluded.pruned_at, objective = excluded.objective, error = excluded.error,
                         seconds = excluded.seconds, finished = excluded.finished,
                         training_path = coalesce(excluded.training_path, training_path)
                     RETURNING id"
                ),
                params![
                    experiment,
                    job_key,
                    record.level,
                    record.number,
                    record.params.to_string(),
                    record.state,
                    record.epochs,
                    record.pruned_at,
                    record.objective,
                    record.error,
                    record.seconds,
                    record.training_path
                ],
                |row| row.get(0),
            )
            .map_err(
                self.err(format!(
                    "record tuning trial {} of level `{}` (job `{job_key}`)",
                    record.number, record.level
                )),
            )
    }

    /// Begins or resumes the study of `level` in running tune job `job_key`, and returns the trials this job
    /// recorded in an earlier, interrupted attempt (with their learning curves) for the study to resume from.
    ///
    /// An experiment holds one study per level: trials of `level` recorded by another tune job (the study of an
    /// older spec) are deleted, and that job, if done, is marked `interrupted`, since its results are gone.
    pub fn resume_study(&self, job_key: &str, level: &str) -> Result<Vec<RecordedTrial>, StoreError> {
        let experiment = self.running_job(job_key, "resume a study of")?;
        let action = format!("resume the study of level `{level}` in job `{job_key}`");
        self.tx
            .execute(
                &format!(
                    "UPDATE jobs SET state = 'interrupted', finished = {NOW},
                         error = 'its tuning trials of level ' || ?2 || ' were replaced by job ' || ?3
                     WHERE state = 'done' AND key IN (SELECT job_key FROM tuning_trials
                         WHERE experiment_id = ?1 AND level = ?2 AND job_key != ?3)"
                ),
                params![experiment, level, job_key],
            )
            .map_err(self.err(action.clone()))?;
        self.tx
            .execute(
                "DELETE FROM tuning_trials WHERE experiment_id = ?1 AND level = ?2 AND job_key != ?3",
                params![experiment, level, job_key],
            )
            .map_err(self.err(action.clone()))?;
        read_trials(&self.tx, self.file, "job_key = ?1 AND level = ?2", params![job_key, level], &action)
    }

    /// Records (or rewrites) epochs of a tuning trial; an epoch already recorded is replaced.
    pub fn put_tuning_epochs(&self, trial: TrialId, epochs: &[EpochRow]) -> Result<(), StoreError> {
        let job: String = self
            .tx
            .query_row("SELECT job_key FROM tuning_trials WHERE id = ?1", [trial], |row| row.get(0))
            .map_err(self.err(format!("record epochs of tuning trial {trial}")))?;
        self.running_job(&job, "record tuning epochs of")?;
        self.put_epochs("tuning_epochs", "trial_id", trial.0, epochs, || format!("tuning trial {trial}"))
    }

    /// Records (or rewrites) what a tuning trial reported to its scheduler, by step.
    pub fn put_tuning_reports(&self, trial: TrialId, reports: &[TuningReport]) -> Result<(), StoreError> {
        let what = format!("record the reports of tuning trial {trial}");
        let job: String = self
            .tx
            .query_row("SELECT job_key FROM tuning_trials WHERE id = ?1", [trial], |row| row.get(0))
            .map_err(self.err(what.clone()))?;
        self.running_job(&job, "record tuning reports of")?;
        let mut stmt = self
            .tx
            .prepare_cached(
                "INSERT INTO tuning_reports (trial_id, step, value) VALUES (?1, ?2, ?3)
                 ON CONFLICT (trial_id, step) DO UPDATE SET value = excluded.value",
            )
            .map_err(self.err(what.clone()))?;
        for r in reports {
            stmt.execute(params![trial, r.step, r.value]).map_err(self.err(what.clone()))?;
        }
        Ok(())
    }

    /// Chooses `trial`'s hyperparameters for the models of `level` trained with `source` (a uniform choice is
    /// recorded once per level it is used for), replacing an earlier choice.
    pub fn choose_trial(
        &self,
        job_key: &str,
        level: &str,
        source: HparamSource,
        trial: TrialId,
    ) -> Result<(), StoreError> {
        let experiment = self.running_job(job_key, "record a tuning choice of")?;
        self.tx
            .execute(
                "INSERT INTO tuning_choices (experiment_id, level, source, trial_id, job_key)
                 VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (experiment_id, level, source) DO UPDATE SET trial_id = excluded.trial_id,
                     job_key = excluded.job_key",
                params![experiment, level, source, trial, job_key],
            )
            .map_err(self.err(format!("record the {source} choice for level `{level}` (job `{job_key}`)")))?;
        Ok(())
    }

    /// Records the model trained by job `job_key`; recording it again replaces it, epochs included.
    pub fn put_model(&self, job_key: &str, record: &ModelRecord) -> Result<(), StoreError> {
        let experiment = self.running_job(job_key, "record the model of")?;
        let action = format!("record the model of job `{job_key}`");
        let id: i64 = self
            .tx
            .query_row(
                &format!(
                    "INSERT INTO models (experiment_id, job_key, level, hparam_source, hparams, seed, dataset_key,
                         epochs, best_validation_loss, best_epoch, checkpoint_path, checkpoint_sha256, state, error,
                         seconds, training_path)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16)
                     ON CONFLICT (job_key) DO UPDATE SET level = excluded.level,
                         hparam_source = excluded.hparam_source, hparams = excluded.hparams, seed = excluded.seed,
                         dataset_key = excluded.dataset_key, epochs = excluded.epochs,
                         best_validation_loss = excluded.best_validation_loss, best_epoch = excluded.best_epoch,
                         checkpoint_path = excluded.checkpoint_path, checkpoint_sha256 = excluded.checkpoint_sha256,
                         state = excluded.state, error = excluded.error, seconds = excluded.seconds,
                         training_path = excluded.training_path, created = {NOW}
                     RETURNING id"
                ),
                params![
                    experiment,
                    job_key,
                    record.level,
                    record.hparam_source,
                    record.hparams.to_string(),
                    record.seed,
                    record.dataset_key,
                    record.epochs,
                    record.best_validation_loss,
                    record.best_epoch,
                    record.checkpoint_path,
                    record.checkpoint_sha256,
                    record.state,
                    record.error,
                    record.seconds,
                    record.training_path
                ],
                |row| row.get(0),
            )
            .map_err(self.err(action.clone()))?;
        self.tx.execute("DELETE FROM training_epochs WHERE model_id = ?1", [id]).map_err(self.err(action))?;
        Ok(())
    }

    /// Records epochs of the model of train job `job_key` (after `put_model`); an epoch already recorded is replaced.
    pub fn put_training_epochs(&self, job_key: &str, epochs: &[EpochRow]) -> Result<(), StoreError> {
        self.running_job(job_key, "record training epochs of")?;
        let model = self.model_id(job_key, &format!("record training epochs of job `{job_key}`"))?;
        self.put_epochs("training_epochs", "model_id", model, epochs, || format!("the model of job `{job_key}`"))
    }

    fn put_epochs(
        &self,
        table: &str,
        owner_column: &str,
        owner: i64,
        epochs: &[EpochRow],
        what: impl Fn() -> String,
    ) -> Result<(), StoreError> {
        let mut stmt = self
            .tx
            .prepare_cached(&format!(
                "INSERT INTO {table} ({owner_column}, epoch, train_loss, validation_loss, lr, seconds)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)
                 ON CONFLICT ({owner_column}, epoch) DO UPDATE SET train_loss = excluded.train_loss,
                     validation_loss = excluded.validation_loss, lr = excluded.lr, seconds = excluded.seconds"
            ))
            .map_err(self.err(format!("record epochs of {}", what())))?;
        for e in epochs {
            stmt.execute(params![owner, e.epoch, e.train_loss, e.validation_loss, e.lr, e.seconds])
                .map_err(self.err(format!("record epoch {} of {}", e.epoch, what())))?;
        }
        Ok(())
    }

    /// Records an open-loop validation result of job `job_key`, replacing one at the same model and horizon.
    pub fn put_open_loop(&self, job_key: &str, record: &OpenLoopRecord) -> Result<(), StoreError> {
        self.running_job(job_key, "record open-loop results of")?;
        let action = format!("record the {}-step open-loop error of job `{job_key}`", record.horizon_steps);
        let model = self.model_id(&record.model_job, &action)?;
        self.tx
            .execute(
                "INSERT INTO open_loop (model_id, job_key, horizon_steps, iae_per_state, total_iae)
                 VALUES (?1, ?2, ?3, ?4, ?5)
                 ON CONFLICT (model_id, horizon_steps) DO UPDATE SET job_key = excluded.job_key,
                     iae_per_state = excluded.iae_per_state, total_iae = excluded.total_iae",
                params![model, job_key, record.horizon_steps, floats_to_json(&record.iae_per_state), record.total_iae],
            )
            .map_err(self.err(action))?;
        Ok(())
    }

    /// Records the control trial of job `job_key`; recording it again replaces it.
    pub fn put_control_trial(&self, job_key: &str, record: &ControlTrialRecord) -> Result<(), StoreError> {
        let experiment = self.running_job(job_key, "record the control trial of")?;
        let action = format!("record the {} control trial of job `{job_key}`", record.controller);
        let model = match &record.model_job {
            Some(model_job) => Some(self.model_id(model_job, &action)?),
            None => None,
        };
        let solve = record.solve;
        self.tx
            .execute(
                &format!(
                    "INSERT INTO control_trials (experiment_id, job_key, controller, model_id, steps, dt,
                         iae_per_state, total_iae, iae_time_normalized, solve_mean, solve_p50, solve_p99, solve_max,
                         on_time_fraction, state, error, settings, seconds, state_names)
                     VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12, ?13, ?14, ?15, ?16, ?17, ?18, ?19)
                     ON CONFLICT (job_key) DO UPDATE SET controller = excluded.controller,
                         model_id = excluded.model_id, steps = excluded.steps, dt = excluded.dt,
                         state_names = excluded.state_names, iae_per_state = excluded.iae_per_state, total_iae = excluded.total_iae,
                         iae_time_normalized = excluded.iae_time_normalized, solve_mean = excluded.solve_mean,
                         solve_p50 = excluded.solve_p50, solve_p99 = excluded.solve_p99,
                         solve_max = excluded.solve_max, on_time_fraction = excluded.on_time_fraction,
                         state = excluded.state, error = excluded.error, settings = excluded.settings,
                         seconds = excluded.seconds, created = {NOW}"
                ),
                params![
                    experiment,
                    job_key,
                    record.controller,
                    model,
                    record.steps,
                    record.dt,
                    record.iae_per_state.as_deref().map(floats_to_json),
                    record.total_iae,
                    record.iae_time_normalized,
                    solve.map(|s| s.mean),
                    solve.map(|s| s.p50),
                    solve.map(|s| s.p99),
                    solve.map(|s| s.max),
                    record.on_time_fraction,
                    record.state,
                    record.error,
                    record.settings.to_string(),
                    record.seconds,
                    serde_json::Value::from(record.states.clone()).to_string()
                ],
            )
            .map_err(self.err(action))?;
        Ok(())
    }

    /// Stores a trajectory of job `job_key` (a control trial, a validation) under its name, replacing one of the
    /// same name.
    pub fn put_trajectory(&self, job_key: &str, trajectory: &TrajectoryTable) -> Result<(), StoreError> {
        const ACTION: &str = "store";
        self.running_job(job_key, "store a trajectory of")?;
        let bad = |reason: String| StoreError::Trajectory {
            file: self.file.to_path_buf(),
            action: ACTION,
            job: job_key.to_string(),
            name: trajectory.name.clone(),
            reason,
        };
        let cols = trajectory.columns.len();
        if cols == 0 {
            return Err(bad("it has no columns".into()));
        }
        if !trajectory.data.len().is_multiple_of(cols) {
            return Err(bad(format!("{} values do not fill rows of {cols} columns", trajectory.data.len())));
        }
        let blob: Vec<u8> = trajectory.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let names = serde_json::Value::from(trajectory.columns.clone()).to_string();
        self.tx
            .execute(
                "INSERT INTO trajectories (job_key, name, row_count, col_count, column_names, data)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6)
                 ON CONFLICT (job_key, name) DO UPDATE SET row_count = excluded.row_count,
                     col_count = excluded.col_count, column_names = excluded.column_names, data = excluded.data",
                params![job_key, trajectory.name, trajectory.rows() as i64, cols as i64, names, blob],
            )
            .map_err(self.err(format!("store trajectory `{}` of job `{job_key}`", trajectory.name)))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::database::tests::TempDir;
    use super::super::database::Store;
    use super::super::records::{ControllerKind, ModelState, NewRun, OutcomeState, SolveTimes, TrialState};
    use super::*;

    fn new_run_like() -> NewRun {
        NewRun {
            experiment: "e".into(),
            description: None,
            spec: "name: e\n".into(),
            spec_hash: "h".into(),
            git_revision: None,
            moldy_version: "0.1.0".into(),
            libtorch_version: Some("2.7.0".into()),
            device: "cpu".into(),
            host: "h".into(),
            cpu: None,
            kernels: None,
        }
    }

    fn open(dir: &TempDir) -> (Store, RunId) {
        let mut store = Store::open(dir.db()).unwrap();
        let run = store.begin_run(&new_run_like()).unwrap();
        (store, run)
    }

    fn model(seed: i64) -> ModelRecord {
        ModelRecord {
            level: "loss=mse".into(),
            hparam_source: HparamSource::Tuned,
            hparams: json!({"lr": 0.001, "hidden": [64, 64]}),
            seed,
            dataset_key: None,
            epochs: 3,
            best_validation_loss: Some(0.0125),
            best_epoch: Some(2),
            checkpoint_path: Some("models/k/model.safetensors".into()),
            checkpoint_sha256: Some("ff".into()),
            state: ModelState::Ok,
            error: None,
            seconds: Some(12.5),
            training_path: Some("avx2 kernel".into()),
        }
    }

    fn epoch(epoch: i64, train_loss: f64) -> EpochRow {
        EpochRow { epoch, train_loss, validation_loss: Some(train_loss * 2.0), lr: 1e-3, seconds: 0.5 }
    }

    fn trial(controller: ControllerKind, model_job: Option<&str>, total: Option<f64>) -> ControlTrialRecord {
        ControlTrialRecord {
            controller,
            model_job: model_job.map(String::from),
            steps: 500,
            dt: 0.02,
            states: vec!["u".into(), "v".into()],
            iae_per_state: total.map(|t| vec![t / 2.0, t / 2.0]),
            total_iae: total,
            iae_time_normalized: total.map(|t| t * 0.02),
            solve: Some(SolveTimes { mean: 0.004, p50: 0.0035, p99: 0.012, max: 0.03 }),
            on_time_fraction: Some(0.998),
            state: if total.is_some() { OutcomeState::Ok } else { OutcomeState::Failed },
            error: total.is_none().then(|| "solver diverged".to_string()),
            settings: json!({"horizon": 20}),
            seconds: Some(10.0),
        }
    }

    fn count(store: &Store, sql: &str) -> i64 {
        store.conn().query_row(sql, [], |row| row.get(0)).unwrap()
    }

    #[test]
    fn re_recording_a_jobs_rows_leaves_no_duplicates() {
        let dir = TempDir::new("rerecord");
        let (mut store, run) = open(&dir);
        store.begin_job("train", JobKind::Train, run).unwrap();
        store
            .transaction(|tx| {
                tx.put_model("train", &model(1))?;
                tx.put_training_epochs("train", &[epoch(0, 0.3), epoch(1, 0.2), epoch(2, 0.1)])
            })
            .unwrap();
        // The same job recorded again (a retried write), with a shorter history this time.
        store
            .transaction(|tx| {
                tx.put_model("train", &ModelRecord { epochs: 2, ..model(1) })?;
                tx.put_training_epochs("train", &[epoch(0, 0.5), epoch(1, 0.4)])?;
                tx.finish_job("train", 3.0)
            })
            .unwrap();
        assert_eq!(count(&store, "SELECT count(*) FROM models"), 1);
        assert_eq!(count(&store, "SELECT count(*) FROM training_epochs"), 2);
        assert_eq!(store.model("train").unwrap().unwrap().epochs, 2);
        assert_eq!(store.training_epochs("train").unwrap(), [epoch(0, 0.5), epoch(1, 0.4)]);

        store.begin_job("ctl", JobKind::Control, run).unwrap();
        let traj = TrajectoryTable { name: "states".into(), columns: vec!["t".into(), "u".into()], data: vec![0.0; 8] };
        for total in [5.0, 6.0] {
            store
                .transaction(|tx| {
                    tx.put_control_trial("ctl", &trial(ControllerKind::Nempc, Some("train"), Some(total)))?;
                    tx.put_trajectory("ctl", &traj)
                })
                .unwrap();
        }
        assert_eq!(count(&store, "SELECT count(*) FROM control_trials"), 1);
        assert_eq!(count(&store, "SELECT count(*) FROM trajectories"), 1);
        assert_eq!(store.control_trial("ctl").unwrap().unwrap().total_iae, Some(6.0));

        // A tuning trial rewritten as it progresses keeps one row and its id; its epochs are upserted.
        store.begin_job("tune", JobKind::Tune, run).unwrap();
        let mut t = TuningTrialRecord {
            level: "loss=mse".into(),
            number: 0,
            params: json!({"lr": 0.01}),
            state: TrialState::Running,
            epochs: 0,
            pruned_at: None,
            objective: None,
            error: None,
            seconds: None,
            training_path: None,
        };
        let id = store.transaction(|tx| tx.put_tuning_trial("tune", &t)).unwrap();
        store.transaction(|tx| tx.put_tuning_epochs(id, &[epoch(0, 0.9), epoch(1, 0.8)])).unwrap();
        t = TuningTrialRecord {
            state: TrialState::Pruned,
            epochs: 2,
            pruned_at: Some(1),
            objective: Some(1.6),
            training_path: Some("avx2 kernel".into()),
            ..t
        };
        let again = store
            .transaction(|tx| {
                tx.put_tuning_epochs(id, &[epoch(1, 0.7)])?;
                tx.put_tuning_trial("tune", &t)
            })
            .unwrap();
        assert_eq!(again, id);
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_trials"), 1);
        assert_eq!(store.tuning_epochs(id).unwrap(), [epoch(0, 0.9), epoch(1, 0.7)]);
        let finished: Option<String> =
            store.conn().query_row("SELECT finished FROM tuning_trials WHERE id = ?1", [id], |row| row.get(0)).unwrap();
        assert!(finished.is_some(), "a pruned trial has ended");
        // Written again without a path (as before it trains), the trial keeps the path that trained it.
        let pathless = TuningTrialRecord { training_path: None, ..t.clone() };
        store.transaction(|tx| tx.put_tuning_trial("tune", &pathless)).unwrap();
        let path: Option<String> = store
            .conn()
            .query_row("SELECT training_path FROM tuning_trials WHERE id = ?1", [id], |row| row.get(0))
            .unwrap();
        assert_eq!(path.as_deref(), Some("avx2 kernel"));
        // Reports (an IAE objective at the rungs) are upserted by step and read back with the trial; NaN reads None.
        let report = |step, value| TuningReport { step, value };
        store.transaction(|tx| tx.put_tuning_reports(id, &[report(1, Some(3.0)), report(3, Some(2.5))])).unwrap();
        store.transaction(|tx| tx.put_tuning_reports(id, &[report(3, Some(2.0)), report(9, Some(f64::NAN))])).unwrap();
        let read = store.tuning_trials("e", "loss=mse").unwrap();
        assert_eq!(read[0].reports, [report(1, Some(3.0)), report(3, Some(2.0)), report(9, None)]);

        // A redo after a failure keeps the trials (the study resumes from them) but not the rest of what the
        // failed attempt wrote; `clear_job_rows` removes everything.
        store.transaction(|tx| tx.choose_trial("tune", "loss=mse", HparamSource::Tuned, id)).unwrap();
        store.fail_job("tune", "killed").unwrap();
        store.begin_job("tune", JobKind::Tune, run).unwrap();
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_trials"), 1);
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_choices"), 0);
        store.transaction(|tx| tx.clear_job_rows("tune")).unwrap();
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_trials"), 0);
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_epochs"), 0);
        assert_eq!(count(&store, "SELECT count(*) FROM tuning_reports"), 0);
    }

    #[test]
    fn a_study_resumes_its_own_trials_and_replaces_an_older_specs() {
        let dir = TempDir::new("resume");
        let (mut store, run) = open(&dir);
        let t = |number: i64, state: TrialState| TuningTrialRecord {
            level: "loss=mse".into(),
            number,
            params: json!({"lr": number}),
            state,
            epochs: 1,
            pruned_at: None,
            objective: (state == TrialState::Complete).then_some(0.5),
            error: None,
            seconds: None,
            training_path: None,
        };
        // The study of an older spec, done.
        store.begin_job("old", JobKind::Tune, run).unwrap();
        store
            .transaction(|tx| {
                tx.resume_study("old", "loss=mse")?;
                tx.put_tuning_trial("old", &t(0, TrialState::Complete))?;
                tx.put_tuning_trial("old", &t(1, TrialState::Complete))?;
                tx.finish_job("old", 1.0)
            })
            .unwrap();
        // The current spec's study, interrupted after two trials.
        store.begin_job("new", JobKind::Tune, run).unwrap();
        let first = store.transaction(|tx| tx.resume_study("new", "loss=mse")).unwrap();
        assert!(first.is_empty());
        assert_eq!(store.job_state("old").unwrap(), Some(JobState::Interrupted), "its trials are gone");
        let id = store
            .transaction(|tx| {
                tx.put_tuning_trial("new", &t(0, TrialState::Complete))?;
                let id = tx.put_tuning_trial("new", &t(1, TrialState::Running))?;
                tx.put_tuning_epochs(id, &[epoch(0, 0.4)])?;
                Ok::<_, StoreError>(id)
            })
            .unwrap();
        assert_eq!(store.mark_interrupted(run).unwrap(), 1);

        let run2 = store.begin_run(&NewRun { experiment: "e".into(), ..new_run_like() }).unwrap();
        store.begin_job("new", JobKind::Tune, run2).unwrap();
        let resumed = store.transaction(|tx| tx.resume_study("new", "loss=mse")).unwrap();
        assert_eq!(resumed.iter().map(|r| r.record.number).collect::<Vec<_>>(), [0, 1]);
        assert_eq!(resumed[1].id, id);
        assert_eq!(resumed[1].record, t(1, TrialState::Running));
        assert_eq!(resumed[1].epochs, [epoch(0, 0.4)]);
        assert_eq!(store.tuning_trials("e", "loss=mse").unwrap(), resumed);
    }

    #[test]
    fn a_reset_job_loses_its_results_and_the_control_trials_of_its_models() {
        let dir = TempDir::new("reset");
        let (mut store, run) = open(&dir);
        // A train job with one model, a control job of two trials on it, and an unrelated baseline.
        for (key, kind) in [
            ("train/a", JobKind::Train),
            ("train/a/seed-00", JobKind::Train),
            ("control/c", JobKind::Control),
            ("control/c/model-00", JobKind::Control),
            ("control/c/model-01", JobKind::Control),
            ("baseline/pid/p", JobKind::Baseline),
        ] {
            store.begin_job(key, kind, run).unwrap();
        }
        store
            .transaction(|tx| {
                tx.put_model("train/a/seed-00", &model(1))?;
                tx.put_training_epochs("train/a/seed-00", &[epoch(0, 0.3)])?;
                tx.put_control_trial(
                    "control/c/model-00",
                    &trial(ControllerKind::Nempc, Some("train/a/seed-00"), Some(5.0)),
                )?;
                tx.put_control_trial(
                    "control/c/model-01",
                    &trial(ControllerKind::Nempc, Some("train/a/seed-00"), Some(6.0)),
                )?;
                tx.put_control_trial("baseline/pid/p", &trial(ControllerKind::Pid, None, Some(9.0)))?;
                for key in ["train/a", "train/a/seed-00", "control/c", "control/c/model-00", "control/c/model-01"] {
                    tx.finish_job(key, 1.0)?;
                }
                tx.finish_job("baseline/pid/p", 1.0)
            })
            .unwrap();

        assert_eq!(store.reset_job("train/a").unwrap(), 5);
        for key in ["train/a", "train/a/seed-00", "control/c", "control/c/model-00", "control/c/model-01"] {
            assert_eq!(store.job_state(key).unwrap(), Some(JobState::Pending), "{key}");
        }
        assert_eq!(store.job_state("baseline/pid/p").unwrap(), Some(JobState::Done));
        assert_eq!(count(&store, "SELECT count(*) FROM models"), 0);
        assert_eq!(count(&store, "SELECT count(*) FROM training_epochs"), 0);
        assert_eq!(count(&store, "SELECT count(*) FROM control_trials"), 1, "the baseline's trial stays");
        // A reset job begins again like a pending one, and `train/ab` is not in the family of `train/a`.
        store.begin_job("train/ab", JobKind::Train, run).unwrap();
        store.begin_job("train/a", JobKind::Train, run).unwrap();
        assert_eq!(store.reset_job("train/a").unwrap(), 2);
        assert_eq!(store.job_state("train/ab").unwrap(), Some(JobState::Running));
        assert_eq!(store.reset_job("nothing/here").unwrap(), 0);
    }

    #[test]
    fn every_kind_of_result_round_trips() {
        let dir = TempDir::new("roundtrip");
        let (mut store, run) = open(&dir);
        let dataset = DatasetRecord {
            key: "ds1".into(),
            path: "datasets/ds1".into(),
            manifest_sha256: "ab".repeat(32),
            train_rows: 9000,
            validation_rows: 1000,
            source: "generate:random".into(),
        };
        store.begin_job("ds1", JobKind::Dataset, run).unwrap();
        store.transaction(|tx| tx.put_dataset("ds1", &dataset).and_then(|()| tx.finish_job("ds1", 1.0))).unwrap();
        assert_eq!(store.dataset("ds1").unwrap(), Some(dataset));
        assert_eq!(store.dataset("nope").unwrap(), None);

        let record = ModelRecord { dataset_key: Some("ds1".into()), ..model(7) };
        let diverged = EpochRow { epoch: 3, train_loss: f64::NAN, validation_loss: None, lr: 1e-4, seconds: 0.25 };
        store.begin_job("m", JobKind::Train, run).unwrap();
        store
            .transaction(|tx| {
                tx.put_model("m", &record)?;
                tx.put_training_epochs("m", &[epoch(0, 0.3), diverged])?;
                tx.finish_job("m", 2.0)
            })
            .unwrap();
        assert_eq!(store.model("m").unwrap(), Some(record));
        let epochs = store.training_epochs("m").unwrap();
        assert_eq!(epochs[0], epoch(0, 0.3));
        assert!(epochs[1].train_loss.is_nan() && epochs[1].validation_loss.is_none());

        store.begin_job("tune", JobKind::Tune, run).unwrap();
        let t = TuningTrialRecord {
            level: "loss=mse".into(),
            number: 4,
            params: json!({"lr": 0.003, "layers": 3}),
            state: TrialState::Complete,
            epochs: 30,
            pruned_at: None,
            objective: Some(0.02),
            error: None,
            seconds: Some(40.0),
            training_path: Some("libtorch".into()),
        };
        store
            .transaction(|tx| {
                let id = tx.put_tuning_trial("tune", &t)?;
                tx.choose_trial("tune", "loss=mse", HparamSource::Tuned, id)?;
                tx.finish_job("tune", 41.0)
            })
            .unwrap();
        let trials = store.tuning_trials("e", "loss=mse").unwrap();
        assert_eq!(trials.len(), 1);
        assert_eq!(trials[0].record, t);
        assert!(trials[0].epochs.is_empty());
        assert_eq!(store.chosen_params("e", "loss=mse", HparamSource::Tuned).unwrap(), Some(t.params.clone()));
        assert_eq!(store.chosen_params("e", "loss=mse", HparamSource::Uniform).unwrap(), None);

        let open_loop = OpenLoopRecord {
            model_job: "m".into(),
            horizon_steps: 50,
            iae_per_state: vec![0.5, 1.25],
            total_iae: 1.75,
        };
        let control = trial(ControllerKind::Nempc, Some("m"), Some(12.0));
        let traj = TrajectoryTable {
            name: "closed loop".into(),
            columns: vec!["t".into(), "u".into(), "v".into()],
            data: vec![0.0, 0.1, -0.2, 0.02, 0.15, f32::MIN_POSITIVE],
        };
        store.begin_job("val", JobKind::Validate, run).unwrap();
        store.begin_job("ctl", JobKind::Control, run).unwrap();
        store
            .transaction(|tx| {
                tx.put_open_loop("val", &open_loop)?;
                tx.put_control_trial("ctl", &control)?;
                tx.put_trajectory("ctl", &traj)?;
                tx.finish_job("val", 1.0)?;
                tx.finish_job("ctl", 1.0)
            })
            .unwrap();
        assert_eq!(store.open_loop("m").unwrap(), [open_loop]);
        assert_eq!(store.control_trial("ctl").unwrap(), Some(control));
        assert_eq!(store.trajectory("ctl", "closed loop").unwrap(), Some(traj.clone()));
        assert_eq!(store.trajectory("ctl", "other").unwrap(), None);
        assert_eq!(store.trajectory_names("ctl").unwrap(), ["closed loop"]);
        let stored: i64 =
            store.conn().query_row("SELECT length(data) FROM trajectories", [], |row| row.get(0)).unwrap();
        assert_eq!(stored, 24, "six little-endian f32");
    }

    #[test]
    fn results_are_recorded_only_for_running_jobs_and_constraints_hold() {
        let dir = TempDir::new("constraints");
        let (mut store, run) = open(&dir);
        let err = store.transaction(|tx| tx.put_model("ghost", &model(1))).unwrap_err();
        assert!(err.to_string().starts_with("record the model of job `ghost` in database"), "{err}");
        assert!(err.to_string().ends_with("the job is not recorded, not running"), "{err}");

        store.begin_job("done", JobKind::Train, run).unwrap();
        store.transaction(|tx| tx.put_model("done", &model(1)).and_then(|()| tx.finish_job("done", 1.0))).unwrap();
        assert!(matches!(
            store.transaction(|tx| tx.put_model("done", &model(1))),
            Err(StoreError::NotRunning { found, .. }) if found == "done"
        ));

        store.begin_job("c", JobKind::Control, run).unwrap();
        // NEMPC needs a model that exists; a baseline must not name one; an `ok` trial needs its IAE.
        let err =
            store.transaction(|tx| tx.put_control_trial("c", &trial(ControllerKind::Nempc, Some("x"), Some(1.0))));
        assert!(matches!(err, Err(StoreError::NoSuchModel { .. })));
        let err = store.transaction(|tx| tx.put_control_trial("c", &trial(ControllerKind::Nempc, None, Some(1.0))));
        assert!(matches!(err, Err(StoreError::Sql { .. })), "{err:?}");
        let err =
            store.transaction(|tx| tx.put_control_trial("c", &trial(ControllerKind::Pid, Some("done"), Some(1.0))));
        // The message says what failed; SQLite's reason is its source.
        let err = err.unwrap_err();
        assert!(!err.to_string().contains("CHECK"), "{err}");
        assert!(
            crate::util::chain(&err).contains("in database ")
                && crate::util::chain(&err).contains("CHECK constraint failed")
        );
        let no_iae = ControlTrialRecord { state: OutcomeState::Ok, ..trial(ControllerKind::Pid, None, None) };
        assert!(store.transaction(|tx| tx.put_control_trial("c", &no_iae)).is_err());
        store.transaction(|tx| tx.put_control_trial("c", &trial(ControllerKind::Pid, None, None))).unwrap();

        let ragged = TrajectoryTable { name: "r".into(), columns: vec!["a".into(), "b".into()], data: vec![1.0; 3] };
        let err = store.transaction(|tx| tx.put_trajectory("c", &ragged)).unwrap_err();
        assert!(err.to_string().contains("3 values do not fill rows of 2 columns"), "{err}");
        let empty = TrajectoryTable { name: "e".into(), columns: vec![], data: vec![] };
        assert!(matches!(store.transaction(|tx| tx.put_trajectory("c", &empty)), Err(StoreError::Trajectory { .. })));
    }
}
