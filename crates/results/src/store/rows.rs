//! Row decoders shared by the store's reads and its transactions: epochs and tuning trials come back the same way
//! whether a query or a read-then-write transaction asks. Columns are read by name, never by position: the names
//! are looked up once per statement (`positions`), not once per row.

use std::collections::HashMap;
use std::path::Path;

use rusqlite::{Connection, Row, Statement, ToSql};

use super::error::StoreError;
use super::records::{EpochRow, RecordedTrial, TrialId, TuningReport, TuningTrialRecord};

pub(super) const TUNING_EPOCHS: &str =
    "SELECT epoch, train_loss, validation_loss, lr, seconds FROM tuning_epochs WHERE trial_id = ?1 ORDER BY epoch";

/// Where each of `names` is among `stmt`'s columns: found once per statement, where `row.get(name)` would search
/// the names again on every row.
fn positions<const N: usize>(stmt: &Statement<'_>, names: [&str; N]) -> rusqlite::Result<[usize; N]> {
    let mut at = [0; N];
    for (slot, name) in at.iter_mut().zip(names) {
        *slot = stmt.column_index(name)?;
    }
    Ok(at)
}

pub(super) fn decode_json(file: &Path, table: &'static str, text: &str) -> Result<serde_json::Value, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Decode {
        file: file.to_path_buf(),
        table,
        reason: format!("`{text}` is not JSON: {e}"),
    })
}

/// Where an epoch row's columns are among a statement's: found once per statement.
struct EpochColumns([usize; 5]);

impl EpochColumns {
    fn of(stmt: &Statement<'_>) -> rusqlite::Result<Self> {
        positions(stmt, ["epoch", "train_loss", "validation_loss", "lr", "seconds"]).map(EpochColumns)
    }

    fn read(&self, row: &Row<'_>) -> rusqlite::Result<EpochRow> {
        let [epoch, train_loss, validation_loss, lr, seconds] = self.0;
        Ok(EpochRow {
            epoch: row.get(epoch)?,
            // NaN was stored as NULL; a training loss is always recorded, so NULL can only mean NaN.
            train_loss: row.get::<_, Option<f64>>(train_loss)?.unwrap_or(f64::NAN),
            validation_loss: row.get(validation_loss)?,
            lr: row.get(lr)?,
            seconds: row.get(seconds)?,
        })
    }
}

pub(super) fn read_epochs(
    conn: &Connection,
    file: &Path,
    sql: &str,
    params: &[&dyn ToSql],
    action: &str,
) -> Result<Vec<EpochRow>, StoreError> {
    let mut stmt = conn.prepare_cached(sql).map_err(StoreError::sql(file, action))?;
    let columns = EpochColumns::of(&stmt).map_err(StoreError::sql(file, action))?;
    let rows = stmt.query_map(params, |row| columns.read(row)).map_err(StoreError::sql(file, action))?;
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
            "SELECT id, level, number, params, state, epochs, pruned_at, objective, error, seconds, training_path
             FROM tuning_trials WHERE {filter} ORDER BY level, number"
        ))
        .map_err(StoreError::sql(file, action))?;
    let names = [
        "id",
        "level",
        "number",
        "params",
        "state",
        "epochs",
        "pruned_at",
        "objective",
        "error",
        "seconds",
        "training_path",
    ];
    let [id, level, number, params_at, state, epochs, pruned_at, objective, error, seconds, training_path] =
        positions(&stmt, names).map_err(StoreError::sql(file, action))?;
    let rows = stmt
        .query_map(params, |row| {
            let record = TuningTrialRecord {
                level: row.get(level)?,
                number: row.get(number)?,
                params: serde_json::Value::Null,
                state: row.get(state)?,
                epochs: row.get(epochs)?,
                pruned_at: row.get(pruned_at)?,
                objective: row.get(objective)?,
                error: row.get(error)?,
                seconds: row.get(seconds)?,
                training_path: row.get(training_path)?,
            };
            Ok((row.get::<_, TrialId>(id)?, record, row.get::<_, String>(params_at)?))
        })
        .map_err(StoreError::sql(file, action))?;
    let rows: Vec<_> = rows.collect::<Result<_, _>>().map_err(StoreError::sql(file, action))?;
    // Every matching trial's epochs and reports in one query each (not two per trial: a study has thousands).
    let of_trials = format!("trial_id IN (SELECT id FROM tuning_trials WHERE {filter})");
    let mut stmt = conn
        .prepare(&format!(
            "SELECT trial_id, epoch, train_loss, validation_loss, lr, seconds FROM tuning_epochs WHERE {of_trials}
             ORDER BY trial_id, epoch"
        ))
        .map_err(StoreError::sql(file, action))?;
    let trial = stmt.column_index("trial_id").map_err(StoreError::sql(file, action))?;
    let columns = EpochColumns::of(&stmt).map_err(StoreError::sql(file, action))?;
    let mut epochs: HashMap<TrialId, Vec<EpochRow>> = HashMap::new();
    let read = stmt.query_map(params, |row| Ok((row.get::<_, TrialId>(trial)?, columns.read(row)?)));
    for row in read.map_err(StoreError::sql(file, action))? {
        let (id, epoch) = row.map_err(StoreError::sql(file, action))?;
        epochs.entry(id).or_default().push(epoch);
    }
    let mut stmt = conn
        .prepare(&format!("SELECT trial_id, step, value FROM tuning_reports WHERE {of_trials} ORDER BY trial_id, step"))
        .map_err(StoreError::sql(file, action))?;
    let [trial, step, value] =
        positions(&stmt, ["trial_id", "step", "value"]).map_err(StoreError::sql(file, action))?;
    let mut reports: HashMap<TrialId, Vec<TuningReport>> = HashMap::new();
    let read = stmt.query_map(params, |row| {
        Ok((row.get::<_, TrialId>(trial)?, TuningReport { step: row.get(step)?, value: row.get(value)? }))
    });
    for row in read.map_err(StoreError::sql(file, action))? {
        let (id, report) = row.map_err(StoreError::sql(file, action))?;
        reports.entry(id).or_default().push(report);
    }
    let mut trials = Vec::with_capacity(rows.len());
    for (id, mut record, params) in rows {
        record.params = decode_json(file, "tuning_trials", &params)?;
        let (epochs, reports) = (epochs.remove(&id).unwrap_or_default(), reports.remove(&id).unwrap_or_default());
        trials.push(RecordedTrial { id, record, epochs, reports });
    }
    Ok(trials)
}
