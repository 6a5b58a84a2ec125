//! The Slurm executor's submissions on `Store` (`slurm_jobs`): recorded when a job is submitted, updated as its
//! state changes, marked ingested once its result was checked and taken, and read back by a restarted coordinator
//! and by `moldy status`.

use rusqlite::{params, OptionalExtension};

use super::database::Store;
use super::error::StoreError;
use super::records::RunId;
use super::transaction::NOW;

/// A row of `slurm_jobs`: one submission of one piece of work.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlurmJobRow {
    pub work_key: String,
    pub attempt: i64,
    pub job_key: String,
    pub slurm_id: String,
    pub kind: String,
    pub dir: String,
    pub state: String,
    pub reason: Option<String>,
    pub ingested: bool,
}

const COLUMNS: &str = "work_key, attempt, job_key, slurm_id, kind, dir, state, reason, ingested";

fn row(r: &rusqlite::Row) -> rusqlite::Result<SlurmJobRow> {
    Ok(SlurmJobRow {
        work_key: r.get(0)?,
        attempt: r.get(1)?,
        job_key: r.get(2)?,
        slurm_id: r.get(3)?,
        kind: r.get(4)?,
        dir: r.get(5)?,
        state: r.get(6)?,
        reason: r.get(7)?,
        ingested: r.get::<_, i64>(8)? != 0,
    })
}

impl Store {
    /// Records a submission by run `run`.
    pub fn put_slurm_job(&mut self, run: RunId, job: &SlurmJobRow) -> Result<(), StoreError> {
        let file = self.file().to_path_buf();
        let action = format!("record Slurm job {} of `{}`", job.slurm_id, job.job_key);
        self.transaction(|tx| {
            tx.raw_conn()
                .execute(
                    &format!(
                        "INSERT INTO slurm_jobs ({COLUMNS}, run_id) VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10)"
                    ),
                    params![
                        job.work_key,
                        job.attempt,
                        job.job_key,
                        job.slurm_id,
                        job.kind,
                        job.dir,
                        job.state,
                        job.reason,
                        job.ingested as i64,
                        run
                    ],
                )
                .map_err(StoreError::sql(&file, &action))?;
            Ok(())
        })
    }

    /// Records the state Slurm now reports for a submission.
    pub fn update_slurm_job(
        &mut self,
        work_key: &str,
        attempt: i64,
        state: &str,
        reason: Option<&str>,
    ) -> Result<(), StoreError> {
        self.set_slurm_job(work_key, attempt, "state = ?3, reason = ?4", params![work_key, attempt, state, reason])
    }

    /// Marks a submission's result taken: a later run with the same work submits it afresh.
    pub fn ingest_slurm_job(&mut self, work_key: &str, attempt: i64) -> Result<(), StoreError> {
        self.set_slurm_job(work_key, attempt, "ingested = 1", params![work_key, attempt])
    }

    /// Sets `assignments` on the row (`work_key`, `attempt`), which are `?1` and `?2` of `values`.
    fn set_slurm_job(
        &mut self,
        work_key: &str,
        attempt: i64,
        assignments: &str,
        values: &[&dyn rusqlite::ToSql],
    ) -> Result<(), StoreError> {
        let file = self.file().to_path_buf();
        let action = format!("update Slurm job {work_key} attempt {attempt}");
        let sql = format!(
            "UPDATE slurm_jobs SET {assignments}, updated = {NOW}
             WHERE work_key = ?1 AND attempt = ?2"
        );
        self.transaction(|tx| {
            tx.raw_conn().execute(&sql, values).map_err(StoreError::sql(&file, &action))?;
            Ok(())
        })
    }

    /// The latest submission of a piece of work.
    pub fn latest_slurm_job(&self, work_key: &str) -> Result<Option<SlurmJobRow>, StoreError> {
        self.conn()
            .query_row(
                &format!("SELECT {COLUMNS} FROM slurm_jobs WHERE work_key = ?1 ORDER BY attempt DESC LIMIT 1"),
                [work_key],
                row,
            )
            .optional()
            .map_err(StoreError::sql(self.file(), format!("read Slurm job {work_key}")))
    }

    /// Every submission of experiment `experiment`'s runs, oldest first.
    pub fn slurm_jobs(&self, experiment: &str) -> Result<Vec<SlurmJobRow>, StoreError> {
        let sql = format!(
            "SELECT {} FROM slurm_jobs s JOIN runs r ON r.id = s.run_id JOIN experiments e ON e.id = r.experiment_id
             WHERE e.name = ?1 ORDER BY s.submitted, s.work_key, s.attempt",
            COLUMNS.split(", ").map(|c| format!("s.{c}")).collect::<Vec<_>>().join(", ")
        );
        let action = format!("read the Slurm jobs of `{experiment}`");
        let mut stmt = self.conn().prepare(&sql).map_err(StoreError::sql(self.file(), &action))?;
        let rows = stmt.query_map([experiment], row).map_err(StoreError::sql(self.file(), &action))?;
        rows.collect::<Result<_, _>>().map_err(StoreError::sql(self.file(), &action))
    }
}
