//! Typed reads of recorded results, as methods of `Store`, for the stages that build on earlier ones (training
//! reads the chosen hyperparameters, validation and control the model's checkpoint, figures the trajectories).

use std::path::Path;

use rusqlite::{params, Connection, OptionalExtension, Row, ToSql};

use super::database::Store;
use super::error::StoreError;
use super::records::{
    floats_from_json, ControlTrialRecord, DatasetRecord, EpochRecord, HparamSource, ModelRecord, OpenLoopRecord,
    RecordedTrial, SolveTimes, Trajectory, TrialId, TuningReport, TuningTrialRecord,
};

impl Store {
    /// Dataset `key`, if recorded.
    pub fn dataset(&self, key: &str) -> Result<Option<DatasetRecord>, StoreError> {
        self.conn()
            .query_row(
                "SELECT key, path, manifest_sha256, train_rows, validation_rows, source FROM datasets WHERE key = ?1",
                [key],
                |row| {
                    Ok(DatasetRecord {
                        key: row.get(0)?,
                        path: row.get(1)?,
                        manifest_sha256: row.get(2)?,
                        train_rows: row.get(3)?,
                        validation_rows: row.get(4)?,
                        source: row.get(5)?,
                    })
                },
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read dataset `{key}`")))
    }

    /// The model recorded by train job `job_key`.
    pub fn model(&self, job_key: &str) -> Result<Option<ModelRecord>, StoreError> {
        let row = self
            .conn()
            .query_row(
                "SELECT level, hparam_source, hparams, seed, dataset_key, epochs, best_validation_loss, best_epoch,
                     checkpoint_path, checkpoint_sha256, state, error, seconds
                 FROM models WHERE job_key = ?1",
                [job_key],
                |row| {
                    let hparams: String = row.get(2)?;
                    let record = ModelRecord {
                        level: row.get(0)?,
                        hparam_source: row.get(1)?,
                        hparams: serde_json::Value::Null,
                        seed: row.get(3)?,
                        dataset_key: row.get(4)?,
                        epochs: row.get(5)?,
                        best_validation_loss: row.get(6)?,
                        best_epoch: row.get(7)?,
                        checkpoint_path: row.get(8)?,
                        checkpoint_sha256: row.get(9)?,
                        state: row.get(10)?,
                        error: row.get(11)?,
                        seconds: row.get(12)?,
                    };
                    Ok((record, hparams))
                },
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read the model of job `{job_key}`")))?;
        row.map(|(mut record, hparams)| {
            record.hparams = self.json("models", &hparams)?;
            Ok(record)
        })
        .transpose()
    }

    /// The epochs recorded for the model of train job `job_key`, in order.
    pub fn training_epochs(&self, job_key: &str) -> Result<Vec<EpochRecord>, StoreError> {
        read_epochs(
            self.conn(),
            self.file(),
            "SELECT e.epoch, e.train_loss, e.validation_loss, e.lr, e.seconds
             FROM training_epochs e JOIN models m ON m.id = e.model_id WHERE m.job_key = ?1 ORDER BY e.epoch",
            params![job_key],
            &format!("read the training epochs of job `{job_key}`"),
        )
    }

    /// The epochs recorded for tuning trial `trial`, in order.
    pub fn tuning_epochs(&self, trial: TrialId) -> Result<Vec<EpochRecord>, StoreError> {
        read_epochs(
            self.conn(),
            self.file(),
            TUNING_EPOCHS,
            params![trial],
            &format!("read the epochs of tuning trial {trial}"),
        )
    }

    /// The trials of `experiment`'s study at `level`, by number, with their learning curves.
    pub fn tuning_trials(&self, experiment: &str, level: &str) -> Result<Vec<RecordedTrial>, StoreError> {
        let id = self.experiment_id(experiment)?;
        read_trials(
            self.conn(),
            self.file(),
            "experiment_id = ?1 AND level = ?2",
            params![id, level],
            &format!("read the tuning trials of level `{level}` of experiment `{experiment}`"),
        )
    }

    /// The hyperparameters chosen for training `level` of `experiment` with `source` (`Tx::choose_trial`).
    pub fn chosen_params(
        &self,
        experiment: &str,
        level: &str,
        source: HparamSource,
    ) -> Result<Option<serde_json::Value>, StoreError> {
        let id = self.experiment_id(experiment)?;
        let params: Option<String> = self
            .conn()
            .query_row(
                "SELECT t.params FROM tuning_choices c JOIN tuning_trials t ON t.id = c.trial_id
                 WHERE c.experiment_id = ?1 AND c.level = ?2 AND c.source = ?3",
                params![id, level, source],
                |row| row.get(0),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read the {source} choice for level `{level}`")))?;
        params.map(|p| self.json("tuning_trials", &p)).transpose()
    }

    /// The open-loop results of the model of train job `model_job`, by horizon.
    pub fn open_loop(&self, model_job: &str) -> Result<Vec<OpenLoopRecord>, StoreError> {
        let action = format!("read the open-loop results of the model of job `{model_job}`");
        let mut stmt = self
            .conn()
            .prepare(
                "SELECT o.horizon_steps, o.iae_per_state, o.total_iae
                 FROM open_loop o JOIN models m ON m.id = o.model_id WHERE m.job_key = ?1 ORDER BY o.horizon_steps",
            )
            .map_err(StoreError::sql(self.file(), &action))?;
        let rows = stmt
            .query_map([model_job], |row| {
                Ok((row.get::<_, i64>(0)?, row.get::<_, String>(1)?, row.get::<_, Option<f64>>(2)?))
            })
            .map_err(StoreError::sql(self.file(), &action))?;
        let mut records = vec![];
        for row in rows {
            let (horizon_steps, iae, total) = row.map_err(StoreError::sql(self.file(), &action))?;
            records.push(OpenLoopRecord {
                model_job: model_job.to_string(),
                horizon_steps,
                iae_per_state: self.floats("open_loop", &iae)?,
                total_iae: total.unwrap_or(f64::NAN),
            });
        }
        Ok(records)
    }

    /// The control trial recorded by job `job_key`.
    pub fn control_trial(&self, job_key: &str) -> Result<Option<ControlTrialRecord>, StoreError> {
        let row = self
            .conn()
            .query_row(
                "SELECT c.controller, m.job_key, c.steps, c.dt, c.iae_per_state, c.total_iae, c.iae_time_normalized,
                     c.solve_mean, c.solve_p50, c.solve_p99, c.solve_max, c.on_time_fraction, c.state, c.error,
                     c.settings, c.seconds, c.state_names
                 FROM control_trials c LEFT JOIN models m ON m.id = c.model_id WHERE c.job_key = ?1",
                [job_key],
                |row| {
                    let json: (Option<String>, String, String) = (row.get(4)?, row.get(14)?, row.get(16)?);
                    Ok((decode_trial(row)?, json))
                },
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read the control trial of job `{job_key}`")))?;
        let Some((mut record, (iae, settings, states))) = row else { return Ok(None) };
        record.iae_per_state = iae.map(|iae| self.floats("control_trials", &iae)).transpose()?;
        record.settings = self.json("control_trials", &settings)?;
        record.states = serde_json::from_str(&states).map_err(|e| StoreError::Decode {
            file: self.file().to_path_buf(),
            table: "control_trials",
            reason: format!("state names `{states}`: {e}"),
        })?;
        Ok(Some(record))
    }

    /// Trajectory `name` of job `job_key`.
    pub fn trajectory(&self, job_key: &str, name: &str) -> Result<Option<Trajectory>, StoreError> {
        let row: Option<(i64, i64, String, Vec<u8>)> = self
            .conn()
            .query_row(
                "SELECT row_count, col_count, column_names, data FROM trajectories WHERE job_key = ?1 AND name = ?2",
                params![job_key, name],
                |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?, row.get(3)?)),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read trajectory `{name}` of job `{job_key}`")))?;
        let Some((rows, cols, names, blob)) = row else { return Ok(None) };
        let bad = |reason: String| StoreError::Trajectory {
            file: self.file().to_path_buf(),
            action: "read",
            job: job_key.to_string(),
            name: name.to_string(),
            reason,
        };
        let columns: Vec<String> =
            serde_json::from_str(&names).map_err(|e| bad(format!("column names `{names}`: {e}")))?;
        let expected = (rows * cols * 4) as usize;
        if columns.len() as i64 != cols || blob.len() != expected {
            return Err(bad(format!(
                "{} bytes and {} column names for {rows} rows of {cols} columns",
                blob.len(),
                columns.len()
            )));
        }
        let data = blob.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect();
        Ok(Some(Trajectory { name: name.to_string(), columns, data }))
    }

    /// The names of the trajectories of job `job_key`, sorted.
    pub fn trajectory_names(&self, job_key: &str) -> Result<Vec<String>, StoreError> {
        let action = format!("read the trajectories of job `{job_key}`");
        self.conn()
            .prepare("SELECT name FROM trajectories WHERE job_key = ?1 ORDER BY name")
            .and_then(|mut stmt| stmt.query_map([job_key], |row| row.get(0))?.collect())
            .map_err(StoreError::sql(self.file(), action))
    }

    fn json(&self, table: &'static str, text: &str) -> Result<serde_json::Value, StoreError> {
        decode_json(self.file(), table, text)
    }

    fn floats(&self, table: &'static str, text: &str) -> Result<Vec<f64>, StoreError> {
        floats_from_json(text).map_err(|reason| StoreError::Decode { file: self.file().to_path_buf(), table, reason })
    }
}

const TUNING_EPOCHS: &str =
    "SELECT epoch, train_loss, validation_loss, lr, seconds FROM tuning_epochs WHERE trial_id = ?1 ORDER BY epoch";

fn decode_json(file: &Path, table: &'static str, text: &str) -> Result<serde_json::Value, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Decode {
        file: file.to_path_buf(),
        table,
        reason: format!("`{text}` is not JSON: {e}"),
    })
}

fn read_epochs(
    conn: &Connection,
    file: &Path,
    sql: &str,
    params: &[&dyn ToSql],
    action: &str,
) -> Result<Vec<EpochRecord>, StoreError> {
    let mut stmt = conn.prepare_cached(sql).map_err(StoreError::sql(file, action))?;
    let rows = stmt
        .query_map(params, |row| {
            Ok(EpochRecord {
                epoch: row.get(0)?,
                // NaN was stored as NULL; a training loss is always recorded, so NULL can only mean NaN.
                train_loss: row.get::<_, Option<f64>>(1)?.unwrap_or(f64::NAN),
                validation_loss: row.get(2)?,
                lr: row.get(3)?,
                seconds: row.get(4)?,
            })
        })
        .map_err(StoreError::sql(file, action))?;
    rows.collect::<Result<_, _>>().map_err(StoreError::sql(file, action))
}

/// The tuning trials matching `filter` (a condition on `tuning_trials`), by level and number, with their epochs.
pub(super) fn read_trials(
    conn: &Connection,
    file: &Path,
    filter: &str,
    params: &[&dyn ToSql],
    action: &str,
) -> Result<Vec<RecordedTrial>, StoreError> {
    let mut stmt = conn
        .prepare(&format!(
            "SELECT id, level, number, params, state, epochs, pruned_at, objective, error, seconds
             FROM tuning_trials WHERE {filter} ORDER BY level, number"
        ))
        .map_err(StoreError::sql(file, action))?;
    let rows = stmt
        .query_map(params, |row| {
            let record = TuningTrialRecord {
                level: row.get(1)?,
                number: row.get(2)?,
                params: serde_json::Value::Null,
                state: row.get(4)?,
                epochs: row.get(5)?,
                pruned_at: row.get(6)?,
                objective: row.get(7)?,
                error: row.get(8)?,
                seconds: row.get(9)?,
            };
            Ok((row.get::<_, TrialId>(0)?, record, row.get::<_, String>(3)?))
        })
        .map_err(StoreError::sql(file, action))?;
    let mut trials = vec![];
    for row in rows {
        let (id, mut record, params) = row.map_err(StoreError::sql(file, action))?;
        record.params = decode_json(file, "tuning_trials", &params)?;
        let epochs = read_epochs(conn, file, TUNING_EPOCHS, rusqlite::params![id], action)?;
        let mut stmt = conn
            .prepare_cached("SELECT step, value FROM tuning_reports WHERE trial_id = ?1 ORDER BY step")
            .map_err(StoreError::sql(file, action))?;
        let reports = stmt
            .query_map([id], |row| Ok(TuningReport { step: row.get(0)?, value: row.get(1)? }))
            .map_err(StoreError::sql(file, action))?
            .collect::<Result<_, _>>()
            .map_err(StoreError::sql(file, action))?;
        trials.push(RecordedTrial { id, record, epochs, reports });
    }
    Ok(trials)
}

/// The plain columns of a control trial (JSON ones are decoded by the caller, outside the row callback).
fn decode_trial(row: &Row<'_>) -> rusqlite::Result<ControlTrialRecord> {
    let solve = match (row.get(7)?, row.get(8)?, row.get(9)?, row.get(10)?) {
        (Some(mean), Some(p50), Some(p99), Some(max)) => Some(SolveTimes { mean, p50, p99, max }),
        _ => None,
    };
    Ok(ControlTrialRecord {
        controller: row.get(0)?,
        model_job: row.get(1)?,
        steps: row.get(2)?,
        dt: row.get(3)?,
        states: vec![],
        iae_per_state: None,
        total_iae: row.get(5)?,
        iae_time_normalized: row.get(6)?,
        solve,
        on_time_fraction: row.get(11)?,
        state: row.get(12)?,
        error: row.get(13)?,
        settings: serde_json::Value::Null,
        seconds: row.get(15)?,
    })
}
