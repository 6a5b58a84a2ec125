//! Recorded timings on `Store`, for the dry run's estimate (`moldy run --dry-run`): how long an experiment's
//! trainings, tuning trials and control solves took, and the spec its latest run had.

use rusqlite::{params, OptionalExtension};

use super::database::Store;
use super::error::StoreError;

/// One done train job: the hyperparameters its models trained with (JSON text), the seconds the whole ensemble
/// took (each model records the ensemble's), its members' epochs summed, and its dataset's training rows.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainTiming {
    pub hparams: String,
    pub seconds: f64,
    pub epochs: i64,
    pub train_rows: i64,
}

/// A tuning trial that ended complete or pruned after at least one epoch: its epochs, and the seconds they took
/// (None when no epoch recorded any).
#[derive(Debug, Clone, PartialEq)]
pub struct TrialTiming {
    pub epochs: i64,
    pub seconds: Option<f64>,
}

/// A control trial's median solve seconds per step, and the settings it ran with (JSON text).
#[derive(Debug, Clone, PartialEq)]
pub struct SolveTiming {
    pub solve_p50: f64,
    pub settings: String,
}

impl Store {
    /// The id of experiment `name`, or None when the database has no such experiment.
    pub fn find_experiment(&self, name: &str) -> Result<Option<i64>, StoreError> {
        self.conn()
            .query_row("SELECT id FROM experiments WHERE name = ?1", [name], |row| row.get(0))
            .optional()
            .map_err(StoreError::sql(self.file(), format!("look up experiment `{name}`")))
    }

    /// The spec hash of experiment `experiment`'s latest run, if it has one.
    pub fn latest_spec_hash(&self, experiment: i64) -> Result<Option<String>, StoreError> {
        self.conn()
            .query_row(
                "SELECT spec_hash FROM runs WHERE experiment_id = ?1 ORDER BY id DESC LIMIT 1",
                [experiment],
                |row| row.get(0),
            )
            .optional()
            .map_err(StoreError::sql(self.file(), "read the latest run's spec hash"))
    }

    /// Every done train job of `experiment` whose models recorded their seconds, one row per job.
    pub fn train_timings(&self, experiment: i64) -> Result<Vec<TrainTiming>, StoreError> {
        // A model's job key is its train job's key and `/seed-NN`: grouping by what comes before gives the job.
        self.select_all(
            "SELECT max(m.hparams), max(m.seconds), sum(m.epochs), max(d.train_rows) FROM models m
             JOIN datasets d ON d.key = m.dataset_key JOIN jobs j ON j.key = m.job_key
             WHERE m.experiment_id = ?1 AND j.state = 'done' AND m.seconds IS NOT NULL
             GROUP BY substr(m.job_key, 1, instr(m.job_key, '/seed-'))
             ORDER BY min(m.id)",
            params![experiment],
            "read the recorded trainings' seconds",
            |row| {
                Ok(TrainTiming {
                    hparams: row.get(0)?,
                    seconds: row.get(1)?,
                    epochs: row.get(2)?,
                    train_rows: row.get(3)?,
                })
            },
        )
    }

    /// Every tuning trial of `experiment` that ended complete or pruned after at least one epoch.
    pub fn tuning_trial_timings(&self, experiment: i64) -> Result<Vec<TrialTiming>, StoreError> {
        self.select_all(
            "SELECT t.epochs, (SELECT sum(e.seconds) FROM tuning_epochs e WHERE e.trial_id = t.id) FROM tuning_trials t
             WHERE t.experiment_id = ?1 AND t.state IN ('complete', 'pruned') AND t.epochs > 0 ORDER BY t.id",
            params![experiment],
            "read the recorded tuning trials' seconds",
            |row| Ok(TrialTiming { epochs: row.get(0)?, seconds: row.get(1)? }),
        )
    }

    /// Every control trial of `experiment` by `controller` (`nempc`, `mppi`, `analytical`, …) that recorded its solve
    /// times.
    pub fn solve_timings(&self, experiment: i64, controller: &str) -> Result<Vec<SolveTiming>, StoreError> {
        self.select_all(
            "SELECT solve_p50, settings FROM control_trials
             WHERE experiment_id = ?1 AND controller = ?2 AND solve_p50 IS NOT NULL ORDER BY id",
            params![experiment, controller],
            &format!("read the recorded {controller} solve times"),
            |row| Ok(SolveTiming { solve_p50: row.get(0)?, settings: row.get(1)? }),
        )
    }

    /// Every row of `sql` with `params`, each read by `row`.
    fn select_all<T>(
        &self,
        sql: &str,
        params: impl rusqlite::Params,
        action: &str,
        row: impl FnMut(&rusqlite::Row) -> rusqlite::Result<T>,
    ) -> Result<Vec<T>, StoreError> {
        self.conn()
            .prepare(sql)
            .and_then(|mut stmt| stmt.query_map(params, row)?.collect())
            .map_err(StoreError::sql(self.file(), action))
    }
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::super::database::tests::{plain_run, TempDir};
    use super::super::records::{
        ControlTrialRecord, ControllerKind, DatasetRecord, EpochRow, HparamSource, JobKind, ModelRecord, ModelState,
        OutcomeState, RunId, SolveTimes, TrialState, TuningTrialRecord,
    };
    use super::*;

    fn run(store: &mut Store, experiment: &str, spec_hash: &str) -> RunId {
        store.begin_run(&plain_run(experiment, spec_hash)).unwrap()
    }

    fn model(seed: i64, epochs: i64, seconds: Option<f64>) -> ModelRecord {
        ModelRecord {
            level: "loss=mse".into(),
            hparam_source: HparamSource::Tuned,
            hparams: json!({"hidden_nodes": 16}),
            seed,
            dataset_key: Some("d1".into()),
            epochs,
            best_validation_loss: Some(0.1),
            best_epoch: Some(epochs - 1),
            checkpoint_path: None,
            checkpoint_sha256: None,
            state: ModelState::Ok,
            error: None,
            seconds,
            training_path: None,
        }
    }

    /// Records train job `train`'s models (`(seed, epochs, seconds)`), their jobs done unless `finish` is false.
    fn train(store: &mut Store, run: RunId, train: &str, models: &[(i64, i64, Option<f64>)], finish: bool) {
        for &(seed, epochs, seconds) in models {
            let key = format!("{train}/seed-{seed:02}");
            store.begin_job(&key, JobKind::Train, run).unwrap();
            store
                .transaction(|tx| {
                    tx.put_model(&key, &model(seed, epochs, seconds))?;
                    if finish {
                        tx.finish_job(&key, 1.0)?;
                    }
                    Ok::<_, StoreError>(())
                })
                .unwrap();
        }
    }

    fn trial(number: i64, state: TrialState, epochs: &[f64]) -> (TuningTrialRecord, Vec<EpochRow>) {
        let record = TuningTrialRecord {
            level: "loss=mse".into(),
            number,
            params: json!({}),
            state,
            epochs: epochs.len() as i64,
            pruned_at: None,
            objective: None,
            error: None,
            seconds: None,
            training_path: None,
        };
        let rows = (0..epochs.len())
            .map(|k| EpochRow {
                epoch: k as i64,
                train_loss: 1.0,
                validation_loss: Some(1.0),
                lr: 1e-3,
                seconds: epochs[k],
            })
            .collect();
        (record, rows)
    }

    fn control(controller: ControllerKind, p50: Option<f64>, settings: serde_json::Value) -> ControlTrialRecord {
        ControlTrialRecord {
            // A NEMPC trial controls with a recorded model.
            model_job: (controller == ControllerKind::Nempc).then(|| "train/a/seed-00".to_string()),
            controller,
            steps: 50,
            dt: 0.02,
            states: vec![],
            iae_per_state: None,
            total_iae: Some(1.0),
            iae_time_normalized: None,
            solve: p50.map(|p50| SolveTimes { mean: p50, p50, p99: p50, max: p50 }),
            on_time_fraction: None,
            state: OutcomeState::Ok,
            error: None,
            settings,
            seconds: None,
        }
    }

    #[test]
    fn the_timings_are_the_done_work_of_the_experiment_asked_for() {
        let dir = TempDir::new("timings");
        let mut store = Store::open(dir.db()).unwrap();
        let r1 = run(&mut store, "e", "first");
        store.begin_job("dataset/d1", JobKind::Dataset, r1).unwrap();
        let dataset = DatasetRecord {
            key: "d1".into(),
            path: "datasets/d1".into(),
            manifest_sha256: "0".repeat(64),
            train_rows: 800,
            validation_rows: 200,
            source: "generate:random".into(),
        };
        store.transaction(|tx| tx.put_dataset("dataset/d1", &dataset)).unwrap();
        // Two jobs of two models each, which record their ensemble's seconds; one job whose models recorded none;
        // one whose models are still running.
        train(&mut store, r1, "train/a", &[(0, 10, Some(6.0)), (1, 10, Some(6.0))], true);
        train(&mut store, r1, "train/b", &[(0, 4, Some(2.5)), (1, 5, Some(2.5))], true);
        train(&mut store, r1, "train/c", &[(0, 10, None)], true);
        train(&mut store, r1, "train/d", &[(0, 10, Some(9.0))], false);
        store.begin_job("tune/t", JobKind::Tune, r1).unwrap();
        for (number, state, epochs) in [
            (0, TrialState::Complete, &[0.5, 0.5, 1.0][..]),
            (1, TrialState::Pruned, &[0.25][..]),
            (2, TrialState::Running, &[0.75][..]),
            (3, TrialState::Failed, &[0.75][..]),
        ] {
            let (record, rows) = trial(number, state, epochs);
            store
                .transaction(|tx| {
                    let id = tx.put_tuning_trial("tune/t", &record)?;
                    tx.put_tuning_epochs(id, &rows)
                })
                .unwrap();
        }
        let settings = json!({"population": 50, "lockstep_trials": 2});
        for (key, controller, p50) in [
            ("control/1", ControllerKind::Nempc, Some(0.004)),
            ("control/2", ControllerKind::Nempc, None),
            ("control/3", ControllerKind::Analytical, Some(0.001)),
        ] {
            store.begin_job(key, JobKind::Control, r1).unwrap();
            store.transaction(|tx| tx.put_control_trial(key, &control(controller, p50, settings.clone()))).unwrap();
        }
        // Another experiment's work stays out; the latest run of `e` is its second.
        let other = run(&mut store, "other", "x");
        train(&mut store, other, "train/o", &[(0, 10, Some(100.0))], true);
        run(&mut store, "e", "second");

        let e = store.find_experiment("e").unwrap().unwrap();
        assert_eq!(store.find_experiment("nosuch").unwrap(), None);
        assert_eq!(store.latest_spec_hash(e).unwrap().as_deref(), Some("second"));
        let hparams = json!({"hidden_nodes": 16}).to_string();
        let timing = |seconds, epochs| TrainTiming { hparams: hparams.clone(), seconds, epochs, train_rows: 800 };
        assert_eq!(store.train_timings(e).unwrap(), [timing(6.0, 20), timing(2.5, 9)]);
        assert_eq!(
            store.tuning_trial_timings(e).unwrap(),
            [TrialTiming { epochs: 3, seconds: Some(2.0) }, TrialTiming { epochs: 1, seconds: Some(0.25) }]
        );
        let nempc = store.solve_timings(e, "nempc").unwrap();
        assert_eq!(nempc.len(), 1);
        assert_eq!(nempc[0].solve_p50, 0.004);
        let recorded: serde_json::Value = serde_json::from_str(&nempc[0].settings).unwrap();
        assert_eq!(recorded, settings);
        assert_eq!(store.solve_timings(e, "analytical").unwrap()[0].solve_p50, 0.001);
        assert!(store.solve_timings(e, "pid").unwrap().is_empty());
    }
}
