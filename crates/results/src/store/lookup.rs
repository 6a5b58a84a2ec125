//! Typed reads of recorded results, as methods of `Store`, for the stages that build on earlier ones (training
//! reads the chosen hyperparameters, validation and control the model's checkpoint, figures the trajectories).

use std::collections::HashMap;

use rusqlite::{params, OptionalExtension, Row};

use super::database::Store;
use super::error::StoreError;
use super::records::{
    floats_from_json, ControlTrialRecord, DatasetRecord, EpochRow, HparamSource, ModelRecord, OpenLoopRecord,
    RecordedTrial, SolveTimes, TrajectoryTable, TrialId, TuningCurve,
};
use super::rows::{decode_json, read_epochs, read_trials, TUNING_EPOCHS};

impl Store {
    /// Dataset `key`, if recorded.
    pub fn dataset(&self, key: &str) -> Result<Option<DatasetRecord>, StoreError> {
        self.conn()
            .query_row(
                "SELECT key, path, manifest_sha256, train_rows, validation_rows, source FROM datasets WHERE key = ?1",
                [key],
                |row| {
                    Ok(DatasetRecord {
                        key: row.get("key")?,
                        path: row.get("path")?,
                        manifest_sha256: row.get("manifest_sha256")?,
                        train_rows: row.get("train_rows")?,
                        validation_rows: row.get("validation_rows")?,
                        source: row.get("source")?,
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
                     checkpoint_path, checkpoint_sha256, state, error, seconds, training_path
                 FROM models WHERE job_key = ?1",
                [job_key],
                |row| {
                    let hparams: String = row.get("hparams")?;
                    let record = ModelRecord {
                        level: row.get("level")?,
                        hparam_source: row.get("hparam_source")?,
                        hparams: serde_json::Value::Null,
                        seed: row.get("seed")?,
                        dataset_key: row.get("dataset_key")?,
                        epochs: row.get("epochs")?,
                        best_validation_loss: row.get("best_validation_loss")?,
                        best_epoch: row.get("best_epoch")?,
                        checkpoint_path: row.get("checkpoint_path")?,
                        checkpoint_sha256: row.get("checkpoint_sha256")?,
                        state: row.get("state")?,
                        error: row.get("error")?,
                        seconds: row.get("seconds")?,
                        training_path: row.get("training_path")?,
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

    /// The checkpoints of the usable models of one configuration of `experiment` (its latest training), in seed
    /// order; `level` is the study level (`loss=mse`) or its value alone (`mse`).
    pub fn checkpoints_of(
        &self,
        experiment: &str,
        level: &str,
        source: super::HparamSource,
    ) -> Result<Vec<String>, StoreError> {
        let action = format!("read the models of experiment `{experiment}`");
        let mut stmt = self
            .conn()
            .prepare(
                "SELECT m.job_key, m.checkpoint_path FROM models m JOIN experiments e ON e.id = m.experiment_id
                 WHERE e.name = ?1 AND (m.level = ?2 OR m.level LIKE '%=' || ?2) AND m.hparam_source = ?3
                   AND m.state = 'ok'
                   AND m.checkpoint_path IS NOT NULL
                 ORDER BY m.id",
            )
            .map_err(StoreError::sql(self.file(), &action))?;
        let rows: Vec<(String, String)> = stmt
            .query_map(params![experiment, level, source], |row| Ok((row.get(0)?, row.get(1)?)))
            .map_err(StoreError::sql(self.file(), &action))?
            .collect::<Result<_, _>>()
            .map_err(StoreError::sql(self.file(), &action))?;
        // A model's job is `<train job>/seed-NN`: keep the members of the latest train job.
        let job = |key: &str| key.rsplit_once('/').map_or(key.to_string(), |(j, _)| j.to_string());
        let Some(latest) = rows.last().map(|(k, _)| job(k)) else { return Ok(Vec::new()) };
        let mut members: Vec<(String, String)> = rows.into_iter().filter(|(k, _)| job(k) == latest).collect();
        members.sort();
        Ok(members.into_iter().map(|(_, p)| p).collect())
    }

    /// The model live control runs for a configuration of `experiment`: of its latest training's usable models, the
    /// one with the lowest open-loop IAE (then the first seed), as (model job, checkpoint path).
    pub fn best_model_of(
        &self,
        experiment: &str,
        level: &str,
        source: super::HparamSource,
    ) -> Result<Option<(String, String)>, StoreError> {
        let checkpoints = self.checkpoints_of(experiment, level, source)?;
        let action = format!("read the open-loop IAE of experiment `{experiment}`'s models");
        let mut best: Option<(f64, String, String)> = None;
        for path in checkpoints {
            let row: Option<(String, Option<f64>)> = self
                .conn()
                .query_row(
                    "SELECT m.job_key, (SELECT min(o.total_iae) FROM open_loop o WHERE o.model_id = m.id)
                     FROM models m WHERE m.checkpoint_path = ?1 ORDER BY m.id DESC LIMIT 1",
                    [&path],
                    |row| Ok((row.get(0)?, row.get(1)?)),
                )
                .optional()
                .map_err(StoreError::sql(self.file(), &action))?;
            if let Some((job, iae)) = row {
                let iae = iae.unwrap_or(f64::INFINITY);
                if best.as_ref().is_none_or(|(b, _, _)| iae < *b) {
                    best = Some((iae, job, path));
                }
            }
        }
        Ok(best.map(|(_, job, path)| (job, path)))
    }

    /// The model job of `experiment` whose checkpoint has this sha256, if any (a checkpoint file given to `moldy live`).
    pub fn model_with_checkpoint(&self, experiment: &str, sha256: &str) -> Result<Option<String>, StoreError> {
        self.conn()
            .query_row(
                "SELECT m.job_key FROM models m JOIN experiments e ON e.id = m.experiment_id
                 WHERE e.name = ?1 AND m.checkpoint_sha256 = ?2 ORDER BY m.id DESC LIMIT 1",
                params![experiment, sha256],
                |row| row.get(0),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("look up a checkpoint in experiment `{experiment}`")))
    }

    /// The experiment of the most recently started run, which `moldy query` and the dashboard report when none is
    /// named; refused before any run.
    pub fn latest_experiment(&self) -> Result<String, StoreError> {
        let latest: Option<String> = self
            .conn()
            .query_row(
                "SELECT e.name FROM runs r JOIN experiments e ON e.id = r.experiment_id ORDER BY r.id DESC LIMIT 1",
                [],
                |row| row.get(0),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), "find the latest experiment".to_string()))?;
        latest.ok_or_else(|| StoreError::NoExperiment { file: self.file().to_path_buf() })
    }

    /// The settings (gains) of `experiment`'s latest simulated PID baseline, if it ran.
    pub fn pid_settings(&self, experiment: &str) -> Result<Option<serde_json::Value>, StoreError> {
        let text: Option<String> = self
            .conn()
            .query_row(
                "SELECT c.settings FROM current_control_trials c JOIN experiments e ON e.id = c.experiment_id
                 JOIN jobs j ON j.key = c.job_key
                 WHERE e.name = ?1 AND c.controller = 'pid' AND j.kind != 'live' ORDER BY c.id DESC LIMIT 1",
                [experiment],
                |row| row.get(0),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read the PID gains of experiment `{experiment}`")))?;
        text.map(|t| self.json("control_trials", &t)).transpose()
    }

    /// The epochs recorded for the model of train job `job_key`, in order.
    pub fn training_epochs(&self, job_key: &str) -> Result<Vec<EpochRow>, StoreError> {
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
    pub fn tuning_epochs(&self, trial: TrialId) -> Result<Vec<EpochRow>, StoreError> {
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

    /// The trials of `experiment`'s study at `level`, by number, as the tuning history draws them: two queries
    /// for the whole study, reading only the columns the figure shows (a study has thousands of trials).
    pub fn tuning_curves(&self, experiment: &str, level: &str) -> Result<Vec<TuningCurve>, StoreError> {
        let id = self.experiment_id(experiment)?;
        let action = format!("read the learning curves of level `{level}` of experiment `{experiment}`");
        let trials = "SELECT id FROM tuning_trials WHERE experiment_id = ?1 AND level = ?2";
        let mut curves: HashMap<i64, Vec<(i64, f64)>> = HashMap::new();
        let epochs = self.rows_of(
            &action,
            &format!(
                "SELECT trial_id, epoch, validation_loss FROM tuning_epochs WHERE trial_id IN ({trials})
                 AND validation_loss IS NOT NULL ORDER BY trial_id, epoch"
            ),
            params![id, level],
            |row| Ok((row.get::<_, i64>(0)?, (row.get(1)?, row.get(2)?))),
        )?;
        for (trial, point) in epochs {
            curves.entry(trial).or_default().push(point);
        }
        self.rows_of(
            &action,
            "SELECT id, number, state, epochs, pruned_at, objective FROM tuning_trials
             WHERE experiment_id = ?1 AND level = ?2 ORDER BY number",
            params![id, level],
            |row| {
                Ok(TuningCurve {
                    validation: curves.remove(&row.get::<_, i64>(0)?).unwrap_or_default(),
                    number: row.get(1)?,
                    state: row.get(2)?,
                    epochs: row.get(3)?,
                    pruned_at: row.get(4)?,
                    objective: row.get(5)?,
                })
            },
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
                |row| row.get("params"),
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
                Ok((
                    row.get::<_, i64>("horizon_steps")?,
                    row.get::<_, String>("iae_per_state")?,
                    row.get::<_, Option<f64>>("total_iae")?,
                ))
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
                    let json: (Option<String>, String, String) =
                        (row.get("iae_per_state")?, row.get("settings")?, row.get("state_names")?);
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
    pub fn trajectory(&self, job_key: &str, name: &str) -> Result<Option<TrajectoryTable>, StoreError> {
        let row: Option<(i64, i64, String, Vec<u8>)> = self
            .conn()
            .query_row(
                "SELECT row_count, col_count, column_names, data FROM trajectories WHERE job_key = ?1 AND name = ?2",
                params![job_key, name],
                |row| Ok((row.get("row_count")?, row.get("col_count")?, row.get("column_names")?, row.get("data")?)),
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
        Ok(Some(TrajectoryTable { name: name.to_string(), columns, data }))
    }

    /// The names of the trajectories of job `job_key`, sorted.
    pub fn trajectory_names(&self, job_key: &str) -> Result<Vec<String>, StoreError> {
        let action = format!("read the trajectories of job `{job_key}`");
        self.conn()
            .prepare("SELECT name FROM trajectories WHERE job_key = ?1 ORDER BY name")
            .and_then(|mut stmt| stmt.query_map([job_key], |row| row.get("name"))?.collect())
            .map_err(StoreError::sql(self.file(), action))
    }

    fn json(&self, table: &'static str, text: &str) -> Result<serde_json::Value, StoreError> {
        decode_json(self.file(), table, text)
    }

    fn floats(&self, table: &'static str, text: &str) -> Result<Vec<f64>, StoreError> {
        floats_from_json(text).map_err(|reason| StoreError::Decode { file: self.file().to_path_buf(), table, reason })
    }
}

/// The plain columns of a control trial (JSON ones are decoded by the caller, outside the row callback).
fn decode_trial(row: &Row<'_>) -> rusqlite::Result<ControlTrialRecord> {
    let solve = match (row.get("solve_mean")?, row.get("solve_p50")?, row.get("solve_p99")?, row.get("solve_max")?) {
        (Some(mean), Some(p50), Some(p99), Some(max)) => Some(SolveTimes { mean, p50, p99, max }),
        _ => None,
    };
    Ok(ControlTrialRecord {
        controller: row.get("controller")?,
        model_job: row.get("job_key")?,
        steps: row.get("steps")?,
        dt: row.get("dt")?,
        states: vec![],
        iae_per_state: None,
        total_iae: row.get("total_iae")?,
        iae_time_normalized: row.get("iae_time_normalized")?,
        solve,
        on_time_fraction: row.get("on_time_fraction")?,
        state: row.get("state")?,
        error: row.get("error")?,
        settings: serde_json::Value::Null,
        seconds: row.get("seconds")?,
    })
}

#[cfg(test)]
mod tests {
    use super::super::plain_run;
    use super::super::records::{JobKind, TrialState, TuningTrialRecord};
    use super::*;
    use crate::test_dir::TempDir;

    #[test]
    fn a_studys_curves_are_its_recorded_trials_validation_losses() {
        let dir = TempDir::new("curves");
        let mut store = Store::open(dir.0.join("moldy.sqlite")).unwrap();
        let run = store.begin_run(&plain_run("e", "h")).unwrap();
        store.begin_job("tune", JobKind::Tune, run).unwrap();
        let trial = |level: &str, number: i64, state: TrialState| TuningTrialRecord {
            level: level.into(),
            number,
            params: serde_json::json!({"n": number}),
            state,
            epochs: 3,
            pruned_at: (state == TrialState::Pruned).then_some(2),
            objective: (state != TrialState::Failed).then_some(0.1 * number as f64),
            error: None,
            seconds: None,
            training_path: None,
        };
        let epoch = |epoch: i64, validation_loss: Option<f64>| EpochRow {
            epoch,
            train_loss: 1.0,
            validation_loss,
            lr: 1e-3,
            seconds: 0.5,
        };
        store
            .transaction(|tx| {
                // Recorded out of order, a level beside, a NaN validation loss (stored NULL), a trial with none.
                let states = [TrialState::Complete, TrialState::Pruned, TrialState::Failed, TrialState::Running];
                for (n, state) in states.into_iter().enumerate().rev() {
                    let id = tx.put_tuning_trial("tune", &trial("a", n as i64, state))?;
                    let epochs: Vec<EpochRow> =
                        (0..n as i64).map(|e| epoch(e, (e != 1).then_some(1.0 / (e + n as i64 + 1) as f64))).collect();
                    tx.put_tuning_epochs(id, &epochs)?;
                }
                let other = tx.put_tuning_trial("tune", &trial("b", 0, TrialState::Complete))?;
                tx.put_tuning_epochs(other, &[epoch(0, Some(9.0))])
            })
            .unwrap();
        let curves = store.tuning_curves("e", "a").unwrap();
        // The full reader, trial by trial, is the reference.
        let full = store.tuning_trials("e", "a").unwrap();
        assert_eq!(curves.len(), 4);
        for (curve, trial) in curves.iter().zip(&full) {
            let r = &trial.record;
            assert_eq!(
                (curve.number, curve.state, curve.epochs, curve.pruned_at, curve.objective),
                (r.number, r.state, r.epochs, r.pruned_at, r.objective)
            );
            let expected: Vec<(i64, f64)> =
                trial.epochs.iter().filter_map(|e| e.validation_loss.map(|v| (e.epoch, v))).collect();
            assert_eq!(curve.validation, expected, "trial {}", curve.number);
        }
        assert_eq!(curves.iter().map(|c| c.number).collect::<Vec<_>>(), [0, 1, 2, 3]);
        assert_eq!(curves[3].validation, [(0, 0.25), (2, 1.0 / 6.0)], "epoch 1's NaN is left out");
        assert!(curves[0].validation.is_empty());
        assert_eq!(store.tuning_curves("e", "b").unwrap()[0].validation, [(0, 9.0)]);
        assert!(matches!(store.tuning_curves("nope", "a"), Err(StoreError::UnknownExperiment { .. })));
    }
}
