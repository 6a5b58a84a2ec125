//! Row decoders shared by the store's reads and its transactions: epochs and tuning trials come back the same way
//! whether a query or a read-then-write transaction asks. Columns are read by name, never by position: the names
//! are looked up once per statement (`positions`), not once per row.

use std::path::Path;

use rusqlite::{Connection, Statement, ToSql};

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

pub(super) fn read_epochs(
    conn: &Connection,
    file: &Path,
    sql: &str,
    params: &[&dyn ToSql],
    action: &str,
) -> Result<Vec<EpochRow>, StoreError> {
    let mut stmt = conn.prepare_cached(sql).map_err(StoreError::sql(file, action))?;
    let [epoch, train_loss, validation_loss, lr, seconds] =
        positions(&stmt, ["epoch", "train_loss", "validation_loss", "lr", "seconds"])
            .map_err(StoreError::sql(file, action))?;
    let rows = stmt
        .query_map(params, |row| {
            Ok(EpochRow {
                epoch: row.get(epoch)?,
                // NaN was stored as NULL; a training loss is always recorded, so NULL can only mean NaN.
                train_loss: row.get::<_, Option<f64>>(train_loss)?.unwrap_or(f64::NAN),
                validation_loss: row.get(validation_loss)?,
                lr: row.get(lr)?,
                seconds: row.get(seconds)?,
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
    let mut trials = vec![];
    for row in rows {
        let (id, mut record, params) = row.map_err(StoreError::sql(file, action))?;
        record.params = decode_json(file, "tuning_trials", &params)?;
        let epochs = read_epochs(conn, file, TUNING_EPOCHS, rusqlite::params![id], action)?;
        let mut stmt = conn
            .prepare_cached("SELECT step, value FROM tuning_reports WHERE trial_id = ?1 ORDER BY step")
            .map_err(StoreError::sql(file, action))?;
        let [step, value] = positions(&stmt, ["step", "value"]).map_err(StoreError::sql(file, action))?;
        let reports = stmt
            .query_map([id], |row| Ok(TuningReport { step: row.get(step)?, value: row.get(value)? }))
            .map_err(StoreError::sql(file, action))?
            .collect::<Result<_, _>>()
            .map_err(StoreError::sql(file, action))?;
        trials.push(RecordedTrial { id, record, epochs, reports });
    }
    Ok(trials)
}
