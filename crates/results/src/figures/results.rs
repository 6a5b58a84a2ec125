//! What the figures read from the results database: one experiment's models, control trials, tuning studies,
//! open-loop results and trajectories. Rows are listed with `Store::sql` (one read-only SELECT against the schema in
//! `docs/results-schema.md`) and then loaded through the store's typed lookups, so the figures decode nothing twice.

use std::cell::OnceCell;
use std::collections::BTreeMap;

use super::error::FigureError;
use super::signals::column_index;
use crate::store::{Cell, ControlTrialRecord, ModelRecord, OpenLoopRecord, Store, TrajectoryTable, TuningCurve};

/// The trajectories the figures read, by name (`trajectories.name`), and the columns they expect. Columns are
/// signal names as the plant names them (`"u"`, `"p0_cmd"`), optionally with a unit in brackets (`"u [rad]"`);
/// `time` (or `t`) is time in s from the start. Other columns are ignored.
pub mod trajectory {
    /// Control or baseline job: one row per control step with `time`, each state of interest (as in the trial's
    /// `state_names`), its desired value `<state>_ref`, each input of the plant (the commands), and
    /// `solve_seconds`, the controller's solve time for the step (a value ≤ 0, as on the last row, is skipped).
    pub const TRACKING: &str = "tracking";
    /// Train (or validate) job of a model: the true states of the open-loop test, `time` and every state.
    pub const OPEN_LOOP_TRUTH: &str = "open_loop_truth";
    /// Train (or validate) job of a model: the model's rollout from the first true state under the recorded
    /// commands, same columns as the truth. A job that validates several models names each rollout with
    /// `open_loop_prediction_of(model's train job)`.
    pub const OPEN_LOOP_PREDICTION: &str = "open_loop_prediction";
    /// The time column; `t` is accepted too.
    pub const TIME: &str = "time";
    /// The solve-time column of `TRACKING`, s.
    pub const SOLVE_SECONDS: &str = "solve_seconds";
    /// Appended to a state's name for its desired value in `TRACKING`.
    pub const REFERENCE_SUFFIX: &str = "_ref";

    /// `open_loop_prediction:<model_job>`: the rollout of one of the models a job validated.
    pub fn open_loop_prediction_of(model_job: &str) -> String {
        format!("{OPEN_LOOP_PREDICTION}:{model_job}")
    }

    /// The column of `state`'s desired value: `u_ref` for `u`.
    pub fn reference_of(state: &str) -> String {
        format!("{}{REFERENCE_SUFFIX}", super::super::signals::parse_column(state).0)
    }
}

/// A trained model and its train job.
#[derive(Debug, Clone)]
pub(crate) struct Model {
    pub job: String,
    pub record: ModelRecord,
}

/// A control trial, its job and (for a planner on learned models: NEMPC, MPPI, CEM) the model it used.
#[derive(Debug, Clone)]
pub(crate) struct ControlTrial {
    pub job: String,
    pub record: ControlTrialRecord,
    pub model: Option<Model>,
}

impl ControlTrial {
    /// The trial's total IAE when it ran to the end.
    pub(crate) fn ok_iae(&self) -> Option<f64> {
        use crate::store::OutcomeState;
        match (self.record.state, self.record.total_iae) {
            (OutcomeState::Ok, Some(v)) if v.is_finite() => Some(v),
            _ => None,
        }
    }
}

/// One experiment's results, read lazily and kept for every figure drawn from them.
pub(crate) struct Results<'a> {
    store: &'a Store,
    pub experiment: String,
    models: OnceCell<Vec<Model>>,
    trials: OnceCell<Vec<ControlTrial>>,
}

impl<'a> Results<'a> {
    /// The results of `experiment`; fails with the store's "no such experiment (recorded: …)" if it has none.
    pub(crate) fn new(store: &'a Store, experiment: &str) -> Result<Self, FigureError> {
        store.runs(Some(experiment))?;
        Ok(Results { store, experiment: experiment.to_string(), models: OnceCell::new(), trials: OnceCell::new() })
    }

    /// The experiment's name as an SQL string literal.
    fn name_literal(&self) -> String {
        format!("'{}'", self.experiment.replace('\'', "''"))
    }

    /// The text cells of `sql`'s rows (NULL as `None`).
    fn rows(&self, sql: &str) -> Result<Vec<Vec<Option<String>>>, FigureError> {
        let table = self.store.sql(sql)?;
        table
            .rows
            .into_iter()
            .map(|row| {
                row.into_iter()
                    .map(|cell| match cell {
                        Cell::Text(s) => Ok(Some(s)),
                        Cell::Null => Ok(None),
                        other => Err(self.bad(format!("expected text, found {other:?} in `{sql}`"))),
                    })
                    .collect()
            })
            .collect()
    }

    fn bad(&self, reason: String) -> FigureError {
        FigureError::Results { experiment: self.experiment.clone(), reason }
    }

    /// Whether the experiment's models were validated on recordings (held-out sessions) rather than a simulator.
    pub(crate) fn recorded(&self) -> Result<bool, FigureError> {
        let rows = self.rows(&format!(
            "SELECT d.source FROM datasets d JOIN jobs j ON j.key = d.job_key JOIN experiments e ON e.id = j.experiment_id
             WHERE e.name = {} AND d.source LIKE 'recordings:%' LIMIT 1",
            self.name_literal()
        ))?;
        Ok(!rows.is_empty())
    }

    /// A model as a legend names it: `mse, tuned, seed-03 of 20` (its number among its configuration's models, as
    /// its checkpoint `seed-03.safetensors` is numbered), not its 64-bit seed.
    pub(crate) fn member_label(&self, model: &Model) -> Result<String, FigureError> {
        let r = &model.record;
        let mut jobs: Vec<&str> = self
            .models()?
            .iter()
            .filter(|m| m.record.level == r.level && m.record.hparam_source == r.hparam_source)
            .map(|m| m.job.as_str())
            .collect();
        jobs.sort_unstable();
        let index = jobs.iter().position(|j| *j == model.job).unwrap_or(0);
        Ok(format!("{}, {}, seed-{index:02} of {}", super::style::metric_key(&r.level), r.hparam_source, jobs.len()))
    }

    /// The experiment's models, by level, source, seed.
    pub(crate) fn models(&self) -> Result<&[Model], FigureError> {
        if let Some(models) = self.models.get() {
            return Ok(models);
        }
        let rows = self.rows(&format!(
            "SELECT m.job_key FROM models m JOIN experiments e ON e.id = m.experiment_id
             WHERE e.name = {} ORDER BY m.level, m.hparam_source, m.seed, m.job_key",
            self.name_literal()
        ))?;
        let mut models = vec![];
        for job in rows.into_iter().filter_map(|row| row.into_iter().next().flatten()) {
            let record = self.store.model(&job)?.ok_or_else(|| self.bad(format!("model of job `{job}` vanished")))?;
            models.push(Model { job, record });
        }
        Ok(self.models.get_or_init(|| models))
    }

    /// The experiment's control trials (the planners with a model, PID, the analytical planners) of its latest
    /// settings, by job.
    pub(crate) fn trials(&self) -> Result<&[ControlTrial], FigureError> {
        if let Some(trials) = self.trials.get() {
            return Ok(trials);
        }
        let by_job: BTreeMap<&str, &Model> = self.models()?.iter().map(|m| (m.job.as_str(), m)).collect();
        let rows = self.rows(&format!(
            "SELECT c.job_key FROM current_control_trials c JOIN experiments e ON e.id = c.experiment_id
             WHERE e.name = {} ORDER BY c.job_key",
            self.name_literal()
        ))?;
        let mut trials = vec![];
        for job in rows.into_iter().filter_map(|row| row.into_iter().next().flatten()) {
            let record = self
                .store
                .control_trial(&job)?
                .ok_or_else(|| self.bad(format!("control trial of job `{job}` vanished")))?;
            let model = match record.model_job.as_deref() {
                Some(model_job) => match by_job.get(model_job) {
                    Some(model) => Some((*model).clone()),
                    // A model of another experiment (trials are recorded per experiment, models too).
                    None => self.store.model(model_job)?.map(|record| Model { job: model_job.to_string(), record }),
                },
                None => None,
            };
            trials.push(ControlTrial { job, record, model });
        }
        Ok(self.trials.get_or_init(|| trials))
    }

    /// The levels that have a tuning study.
    pub(crate) fn tuning_levels(&self) -> Result<Vec<String>, FigureError> {
        let rows = self.rows(&format!(
            "SELECT DISTINCT t.level FROM tuning_trials t JOIN experiments e ON e.id = t.experiment_id
             WHERE e.name = {} ORDER BY t.level",
            self.name_literal()
        ))?;
        Ok(rows.into_iter().filter_map(|row| row.into_iter().next().flatten()).collect())
    }

    pub(crate) fn tuning_curves(&self, level: &str) -> Result<Vec<TuningCurve>, FigureError> {
        Ok(self.store.tuning_curves(&self.experiment, level)?)
    }

    pub(crate) fn training_epochs(&self, model_job: &str) -> Result<Vec<crate::store::EpochRow>, FigureError> {
        Ok(self.store.training_epochs(model_job)?)
    }

    pub(crate) fn open_loop(&self, model_job: &str) -> Result<Vec<OpenLoopRecord>, FigureError> {
        Ok(self.store.open_loop(model_job)?)
    }

    /// (validate job, model's train job) for every model with an open-loop result.
    pub(crate) fn open_loop_jobs(&self) -> Result<Vec<(String, String)>, FigureError> {
        let rows = self.rows(&format!(
            "SELECT DISTINCT o.job_key, m.job_key FROM open_loop o JOIN models m ON m.id = o.model_id
             JOIN experiments e ON e.id = m.experiment_id WHERE e.name = {} ORDER BY m.job_key, o.job_key",
            self.name_literal()
        ))?;
        Ok(rows
            .into_iter()
            .filter_map(|row| match row.as_slice() {
                [Some(validate), Some(model)] => Some((validate.clone(), model.clone())),
                _ => None,
            })
            .collect())
    }

    pub(crate) fn trajectory(&self, job: &str, name: &str) -> Result<Option<TrajectoryTable>, FigureError> {
        Ok(self.store.trajectory(job, name)?)
    }
}

/// The values of column `name` of `trajectory`, as f64.
pub(crate) fn column(trajectory: &TrajectoryTable, name: &str) -> Option<Vec<f64>> {
    let index = column_index(&trajectory.columns, name)?;
    let width = trajectory.columns.len();
    Some(trajectory.data.iter().skip(index).step_by(width).map(|&v| f64::from(v)).collect())
}

/// Whether `column` is the time column (`time` or `t`).
pub(crate) fn is_time(column: &str) -> bool {
    matches!(super::signals::parse_column(column).0, trajectory::TIME | "t")
}

/// The time column of `trajectory`, or row numbers × `dt` when it has none.
pub(crate) fn time(trajectory: &TrajectoryTable, dt: f64) -> Vec<f64> {
    match trajectory.columns.iter().find(|c| is_time(c)) {
        Some(name) => column(trajectory, name).unwrap_or_default(),
        None => (0..trajectory.rows()).map(|i| i as f64 * dt).collect(),
    }
}

/// The signal columns of `trajectory` (every column but time), in order.
pub(crate) fn signal_columns(trajectory: &TrajectoryTable) -> Vec<String> {
    trajectory.columns.iter().filter(|c| !is_time(c)).cloned().collect()
}

/// (t, value) pairs of column `name`, or `None` when the trajectory lacks it.
pub(crate) fn series(trajectory: &TrajectoryTable, name: &str, dt: f64) -> Option<Vec<(f64, f64)>> {
    let values = column(trajectory, name)?;
    Some(time(trajectory, dt).into_iter().zip(values).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_are_read_by_name_and_time_defaults_to_steps() {
        let t = TrajectoryTable {
            name: "x".into(),
            columns: vec!["time".into(), "u [rad]".into(), "v".into()],
            data: vec![0.0, 1.0, 2.0, 0.5, 3.0, 4.0],
        };
        assert_eq!(column(&t, "u"), Some(vec![1.0, 3.0]));
        assert_eq!(column(&t, "w"), None);
        assert_eq!(time(&t, 0.1), vec![0.0, 0.5]);
        assert_eq!(signal_columns(&t), ["u [rad]", "v"]);
        let short = TrajectoryTable { columns: vec!["t".into(), "u".into()], ..t.clone() };
        assert_eq!(time(&short, 0.1), vec![0.0, 2.0, 3.0]);
        assert_eq!(trajectory::reference_of("u [rad]"), "u_ref");
        let no_time = TrajectoryTable { name: "y".into(), columns: vec!["v".into()], data: vec![1.0, 2.0, 3.0] };
        assert_eq!(series(&no_time, "v", 0.5), Some(vec![(0.0, 1.0), (0.5, 2.0), (1.0, 3.0)]));
        assert_eq!(trajectory::open_loop_prediction_of("train-1"), "open_loop_prediction:train-1");
    }
}
