//! The schema as a list of versioned migrations (SQL text), and the code that brings a database up to date: each
//! migration runs in its own transaction and bumps `PRAGMA user_version`, so a crash leaves a whole version or none.
//!
//! Never edit a migration that has shipped; add the next one. `docs/results-schema.md` documents every column.

use std::path::Path;

use rusqlite::{Connection, TransactionBehavior};

use super::error::{Sqlite, StoreError};

/// Marks the file as a moldy database (`PRAGMA application_id`, bytes 68–71 of the header): "MOLD".
pub(super) const APPLICATION_ID: i64 = 0x4d4f_4c44;

/// One step of the schema's history: running `sql` on version `version - 1` gives version `version`.
struct Migration {
    version: i64,
    sql: &'static str,
}

/// The schema version this build writes and understands.
pub const SCHEMA_VERSION: i64 = MIGRATIONS[MIGRATIONS.len() - 1].version;

// Timestamps are UTC text, ISO 8601 with milliseconds (`2026-04-14T09:30:00.123Z`): sortable, readable in `moldy query
// sql`, and made by SQLite's clock so that no date library is needed. Tables are STRICT so that a wrongly typed value
// is an error instead of a silently converted one.
const MIGRATIONS: &[Migration] = &[
    Migration {
        version: 1,
        sql: r#"
PRAGMA application_id = 1297042500;

CREATE TABLE experiments (
    id          INTEGER PRIMARY KEY,
    name        TEXT NOT NULL UNIQUE,
    description TEXT,
    created     TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;

CREATE TABLE runs (
    id               INTEGER PRIMARY KEY,
    experiment_id    INTEGER NOT NULL REFERENCES experiments(id),
    spec             TEXT NOT NULL,
    spec_hash        TEXT NOT NULL,
    state            TEXT NOT NULL DEFAULT 'running'
                     CHECK (state IN ('running', 'finished', 'failed', 'interrupted')),
    error            TEXT,
    started          TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    finished         TEXT,
    git_revision     TEXT,
    moldy_version    TEXT NOT NULL,
    libtorch_version TEXT,
    device           TEXT NOT NULL,
    host             TEXT NOT NULL,
    pid              INTEGER NOT NULL
) STRICT;
CREATE INDEX runs_by_experiment ON runs(experiment_id);

CREATE TABLE jobs (
    key           TEXT PRIMARY KEY,
    experiment_id INTEGER NOT NULL REFERENCES experiments(id),
    kind          TEXT NOT NULL,
    state         TEXT NOT NULL CHECK (state IN ('pending', 'running', 'done', 'failed', 'interrupted')),
    error         TEXT,
    attempts      INTEGER NOT NULL DEFAULT 0,
    created       TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    started       TEXT,
    finished      TEXT,
    seconds       REAL,
    run_id        INTEGER REFERENCES runs(id)
) STRICT;
CREATE INDEX jobs_by_experiment ON jobs(experiment_id, kind);
CREATE INDEX jobs_by_run ON jobs(run_id, state);
CREATE INDEX jobs_by_state ON jobs(state);

CREATE TABLE datasets (
    key             TEXT PRIMARY KEY,
    job_key         TEXT REFERENCES jobs(key),
    path            TEXT NOT NULL,
    manifest_sha256 TEXT NOT NULL,
    train_rows      INTEGER NOT NULL CHECK (train_rows >= 0),
    validation_rows INTEGER NOT NULL CHECK (validation_rows >= 0),
    source          TEXT NOT NULL,
    created         TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;
CREATE INDEX datasets_by_job ON datasets(job_key);

CREATE TABLE tuning_trials (
    id            INTEGER PRIMARY KEY,
    experiment_id INTEGER NOT NULL REFERENCES experiments(id),
    job_key       TEXT NOT NULL REFERENCES jobs(key),
    level         TEXT NOT NULL,
    number        INTEGER NOT NULL CHECK (number >= 0),
    params        TEXT NOT NULL CHECK (json_valid(params)),
    state         TEXT NOT NULL CHECK (state IN ('running', 'complete', 'pruned', 'failed')),
    epochs        INTEGER NOT NULL DEFAULT 0 CHECK (epochs >= 0),
    pruned_at     INTEGER,
    objective     REAL,
    error         TEXT,
    started       TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    finished      TEXT,
    seconds       REAL,
    UNIQUE (experiment_id, level, number),
    CHECK (state = 'pruned' OR pruned_at IS NULL)
) STRICT;
CREATE INDEX tuning_trials_by_job ON tuning_trials(job_key);

CREATE TABLE tuning_epochs (
    trial_id        INTEGER NOT NULL REFERENCES tuning_trials(id) ON DELETE CASCADE,
    epoch           INTEGER NOT NULL CHECK (epoch >= 0),
    train_loss      REAL,
    validation_loss REAL,
    lr              REAL NOT NULL,
    seconds         REAL NOT NULL,
    PRIMARY KEY (trial_id, epoch)
) STRICT;

CREATE TABLE tuning_choices (
    experiment_id INTEGER NOT NULL REFERENCES experiments(id),
    level         TEXT NOT NULL,
    source        TEXT NOT NULL CHECK (source IN ('tuned', 'uniform')),
    trial_id      INTEGER NOT NULL REFERENCES tuning_trials(id) ON DELETE CASCADE,
    job_key       TEXT NOT NULL REFERENCES jobs(key),
    PRIMARY KEY (experiment_id, level, source)
) STRICT;
CREATE INDEX tuning_choices_by_trial ON tuning_choices(trial_id);
CREATE INDEX tuning_choices_by_job ON tuning_choices(job_key);

CREATE TABLE models (
    id                   INTEGER PRIMARY KEY,
    experiment_id        INTEGER NOT NULL REFERENCES experiments(id),
    job_key              TEXT NOT NULL UNIQUE REFERENCES jobs(key),
    level                TEXT NOT NULL,
    hparam_source        TEXT NOT NULL CHECK (hparam_source IN ('tuned', 'uniform')),
    hparams              TEXT NOT NULL CHECK (json_valid(hparams)),
    seed                 INTEGER NOT NULL,
    dataset_key          TEXT REFERENCES datasets(key),
    epochs               INTEGER NOT NULL CHECK (epochs >= 0),
    best_validation_loss REAL,
    best_epoch           INTEGER,
    checkpoint_path      TEXT,
    checkpoint_sha256    TEXT,
    state                TEXT NOT NULL CHECK (state IN ('ok', 'diverged')),
    error                TEXT,
    seconds              REAL,
    created              TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;
CREATE INDEX models_by_experiment ON models(experiment_id, level, hparam_source);
CREATE INDEX models_by_dataset ON models(dataset_key);

CREATE TABLE training_epochs (
    model_id        INTEGER NOT NULL REFERENCES models(id) ON DELETE CASCADE,
    epoch           INTEGER NOT NULL CHECK (epoch >= 0),
    train_loss      REAL,
    validation_loss REAL,
    lr              REAL NOT NULL,
    seconds         REAL NOT NULL,
    PRIMARY KEY (model_id, epoch)
) STRICT;

CREATE TABLE open_loop (
    id            INTEGER PRIMARY KEY,
    model_id      INTEGER NOT NULL REFERENCES models(id) ON DELETE CASCADE,
    job_key       TEXT NOT NULL REFERENCES jobs(key),
    horizon_steps INTEGER NOT NULL CHECK (horizon_steps > 0),
    iae_per_state TEXT NOT NULL CHECK (json_valid(iae_per_state)),
    total_iae     REAL,
    UNIQUE (model_id, horizon_steps)
) STRICT;
CREATE INDEX open_loop_by_job ON open_loop(job_key);

CREATE TABLE control_trials (
    id                  INTEGER PRIMARY KEY,
    experiment_id       INTEGER NOT NULL REFERENCES experiments(id),
    job_key             TEXT NOT NULL UNIQUE REFERENCES jobs(key),
    controller          TEXT NOT NULL CHECK (controller IN ('nempc', 'pid', 'analytical')),
    model_id            INTEGER REFERENCES models(id),
    steps               INTEGER NOT NULL CHECK (steps >= 0),
    dt                  REAL NOT NULL CHECK (dt > 0),
    state_names         TEXT NOT NULL CHECK (json_valid(state_names)),
    iae_per_state       TEXT CHECK (iae_per_state IS NULL OR json_valid(iae_per_state)),
    total_iae           REAL,
    iae_time_normalized REAL,
    solve_mean          REAL,
    solve_p50           REAL,
    solve_p99           REAL,
    solve_max           REAL,
    on_time_fraction    REAL CHECK (on_time_fraction BETWEEN 0 AND 1),
    state               TEXT NOT NULL CHECK (state IN ('ok', 'failed')),
    error               TEXT,
    settings            TEXT NOT NULL CHECK (json_valid(settings)),
    seconds             REAL,
    created             TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    CHECK ((controller = 'nempc') = (model_id IS NOT NULL)),
    CHECK (state = 'failed' OR total_iae IS NOT NULL)
) STRICT;
CREATE INDEX control_trials_by_experiment ON control_trials(experiment_id, controller);
CREATE INDEX control_trials_by_model ON control_trials(model_id);

CREATE TABLE trajectories (
    id           INTEGER PRIMARY KEY,
    job_key      TEXT NOT NULL REFERENCES jobs(key),
    name         TEXT NOT NULL,
    row_count    INTEGER NOT NULL CHECK (row_count >= 0),
    col_count    INTEGER NOT NULL CHECK (col_count > 0),
    column_names TEXT NOT NULL CHECK (json_valid(column_names) AND json_array_length(column_names) = col_count),
    data         BLOB NOT NULL CHECK (length(data) = row_count * col_count * 4),
    UNIQUE (job_key, name)
) STRICT;
"#,
    },
    // Version 2: the values a tuning trial reported to its scheduler, when its objective is not its validation loss
    // (an open-loop or control IAE evaluated at the ASHA rungs).
    Migration {
        version: 2,
        sql: r#"
CREATE TABLE tuning_reports (
    trial_id INTEGER NOT NULL REFERENCES tuning_trials(id) ON DELETE CASCADE,
    step     INTEGER NOT NULL CHECK (step >= 1),
    value    REAL,
    PRIMARY KEY (trial_id, step)
) STRICT;
"#,
    },
    // Version 3: the control trials of each experiment's latest settings. A changed spec (another control
    // duration, reference or model) records new control jobs beside the old ones; the comparisons read, per
    // controller, level and hyperparameter source, only the trials of the latest run that controlled it.
    Migration {
        version: 3,
        sql: r#"
CREATE VIEW current_control_trials AS
SELECT c.* FROM control_trials c
JOIN jobs j ON j.key = c.job_key
LEFT JOIN models m ON m.id = c.model_id
WHERE j.run_id IS (
    SELECT max(j2.run_id) FROM control_trials c2
    JOIN jobs j2 ON j2.key = c2.job_key
    LEFT JOIN models m2 ON m2.id = c2.model_id
    WHERE c2.experiment_id = c.experiment_id AND c2.controller = c.controller
      AND m2.level IS m.level AND m2.hparam_source IS m.hparam_source
);
"#,
    },
    // Version 4: stages a run could not run on its experiment, and why (a declared robot has no simulator to
    // control), so that `moldy status` says why a stage has no jobs.
    Migration {
        version: 4,
        sql: r#"
CREATE TABLE skipped_stages (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    stage  TEXT NOT NULL,
    reason TEXT NOT NULL,
    PRIMARY KEY (run_id, stage)
) STRICT;
"#,
    },
    // Version 5: which CPU and which kernel path a run used, since results differ between CPUs (the kernels
    // round differently).
    Migration {
        version: 5,
        sql: r#"
ALTER TABLE runs ADD COLUMN cpu TEXT;
ALTER TABLE runs ADD COLUMN kernels TEXT;
"#,
    },
    // Version 6: live trials (`moldy live`, jobs of kind `live`) are all current, each its own replicate, and
    // never hide nor are hidden by the simulated trials of the same configuration.
    Migration {
        version: 6,
        sql: r#"
DROP VIEW current_control_trials;
CREATE VIEW current_control_trials AS
SELECT c.* FROM control_trials c
JOIN jobs j ON j.key = c.job_key
LEFT JOIN models m ON m.id = c.model_id
WHERE j.kind = 'live' OR j.run_id IS (
    SELECT max(j2.run_id) FROM control_trials c2
    JOIN jobs j2 ON j2.key = c2.job_key
    LEFT JOIN models m2 ON m2.id = c2.model_id
    WHERE c2.experiment_id = c.experiment_id AND c2.controller = c.controller
      AND m2.level IS m.level AND m2.hparam_source IS m.hparam_source AND j2.kind != 'live'
);
"#,
    },
    // Version 7: the Slurm executor's submissions, so that a restarted coordinator re-attaches to its jobs.
    Migration {
        version: 7,
        sql: r#"
CREATE TABLE slurm_jobs (
    work_key  TEXT NOT NULL,
    attempt   INTEGER NOT NULL CHECK (attempt >= 1),
    job_key   TEXT NOT NULL,
    run_id    INTEGER NOT NULL REFERENCES runs(id),
    slurm_id  TEXT NOT NULL,
    kind      TEXT NOT NULL,
    dir       TEXT NOT NULL,
    state     TEXT NOT NULL,
    reason    TEXT,
    ingested  INTEGER NOT NULL DEFAULT 0 CHECK (ingested IN (0, 1)),
    submitted TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    updated   TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    PRIMARY KEY (work_key, attempt)
) STRICT;
CREATE INDEX slurm_jobs_by_run ON slurm_jobs(run_id);
"#,
    },
    // Version 8: which path trained each model and tuning trial (`avx2 kernel`, `libtorch`, `libtorch (cuda:0)`),
    // since libtorch on a CPU, where moldy's kernels do not cover a network, trains several times slower. NULL:
    // recorded by an older moldy.
    Migration {
        version: 8,
        sql: r#"
ALTER TABLE models ADD COLUMN training_path TEXT;
ALTER TABLE tuning_trials ADD COLUMN training_path TEXT;
"#,
    },
    // Version 9: MPPI and CEM beside NEMPC, each on the learned models and on the plant's own equations
    // (`analytical` stays NEMPC's baseline). SQLite cannot alter a CHECK, so the table is rebuilt: the view that
    // reads it goes first (a rename checks every view), then the rows move with their ids, and the indexes and the
    // view return as versions 1 and 6 made them. No table references `control_trials`, so dropping the old one
    // breaks no foreign key; the test checks that with `PRAGMA foreign_key_check`.
    Migration {
        version: 9,
        sql: r#"
DROP VIEW current_control_trials;

CREATE TABLE control_trials_v9 (
    id                  INTEGER PRIMARY KEY,
    experiment_id       INTEGER NOT NULL REFERENCES experiments(id),
    job_key             TEXT NOT NULL UNIQUE REFERENCES jobs(key),
    controller          TEXT NOT NULL CHECK (controller IN ('nempc', 'mppi', 'cem', 'pid', 'analytical',
                                                           'analytical_mppi', 'analytical_cem')),
    model_id            INTEGER REFERENCES models(id),
    steps               INTEGER NOT NULL CHECK (steps >= 0),
    dt                  REAL NOT NULL CHECK (dt > 0),
    state_names         TEXT NOT NULL CHECK (json_valid(state_names)),
    iae_per_state       TEXT CHECK (iae_per_state IS NULL OR json_valid(iae_per_state)),
    total_iae           REAL,
    iae_time_normalized REAL,
    solve_mean          REAL,
    solve_p50           REAL,
    solve_p99           REAL,
    solve_max           REAL,
    on_time_fraction    REAL CHECK (on_time_fraction BETWEEN 0 AND 1),
    state               TEXT NOT NULL CHECK (state IN ('ok', 'failed')),
    error               TEXT,
    settings            TEXT NOT NULL CHECK (json_valid(settings)),
    seconds             REAL,
    created             TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    CHECK ((controller IN ('nempc', 'mppi', 'cem')) = (model_id IS NOT NULL)),
    CHECK (state = 'failed' OR total_iae IS NOT NULL)
) STRICT;

INSERT INTO control_trials_v9 (id, experiment_id, job_key, controller, model_id, steps, dt, state_names,
    iae_per_state, total_iae, iae_time_normalized, solve_mean, solve_p50, solve_p99, solve_max, on_time_fraction,
    state, error, settings, seconds, created)
SELECT id, experiment_id, job_key, controller, model_id, steps, dt, state_names,
    iae_per_state, total_iae, iae_time_normalized, solve_mean, solve_p50, solve_p99, solve_max, on_time_fraction,
    state, error, settings, seconds, created
FROM control_trials;

DROP TABLE control_trials;
ALTER TABLE control_trials_v9 RENAME TO control_trials;
CREATE INDEX control_trials_by_experiment ON control_trials(experiment_id, controller);
CREATE INDEX control_trials_by_model ON control_trials(model_id);

CREATE VIEW current_control_trials AS
SELECT c.* FROM control_trials c
JOIN jobs j ON j.key = c.job_key
LEFT JOIN models m ON m.id = c.model_id
WHERE j.kind = 'live' OR j.run_id IS (
    SELECT max(j2.run_id) FROM control_trials c2
    JOIN jobs j2 ON j2.key = c2.job_key
    LEFT JOIN models m2 ON m2.id = c2.model_id
    WHERE c2.experiment_id = c.experiment_id AND c2.controller = c.controller
      AND m2.level IS m.level AND m2.hparam_source IS m.hparam_source AND j2.kind != 'live'
);
"#,
    },
    // Version 10: the same view, the same rows, in linear time. Version 6's view ran its subquery once per trial
    // over every trial of the controller (quadratic: 40 ms for the paper's 240 trials, read by every `moldy query
    // iae`, `compare` and dashboard page); a window over each configuration's trials finds the latest run once.
    Migration {
        version: 10,
        sql: r#"
DROP VIEW current_control_trials;
CREATE VIEW current_control_trials AS
SELECT id, experiment_id, job_key, controller, model_id, steps, dt, state_names, iae_per_state, total_iae,
    iae_time_normalized, solve_mean, solve_p50, solve_p99, solve_max, on_time_fraction, state, error, settings,
    seconds, created
FROM (
    SELECT c.*, j.kind AS job_kind, j.run_id AS job_run,
        max(CASE WHEN j.kind != 'live' THEN j.run_id END)
            OVER (PARTITION BY c.experiment_id, c.controller, m.level, m.hparam_source) AS latest_run
    FROM control_trials c
    JOIN jobs j ON j.key = c.job_key
    LEFT JOIN models m ON m.id = c.model_id
)
WHERE job_kind = 'live' OR job_run IS latest_run;
"#,
    },
];

/// Brings the database up to `SCHEMA_VERSION`. A no-op without any lock when it is already there, so that the many
/// opens of a running pipeline do not queue for the write lock.
pub(super) fn migrate(conn: &mut Connection, file: &Path) -> Result<(), StoreError> {
    apply(conn, file, MIGRATIONS)
}

fn apply(conn: &mut Connection, file: &Path, migrations: &[Migration]) -> Result<(), StoreError> {
    let latest = migrations.last().map_or(0, |m| m.version);
    let version = |conn: &Connection| -> rusqlite::Result<i64> {
        conn.pragma_query_value(None, "user_version", |row| row.get(0))
    };
    let current =
        version(conn).map_err(|source| StoreError::Open { file: file.to_path_buf(), source: Sqlite(source) })?;
    if current == latest {
        return Ok(());
    }
    for migration in migrations {
        let failed = |source| StoreError::Migrate {
            file: file.to_path_buf(),
            version: migration.version,
            source: Sqlite(source),
        };
        // Immediate: the version is read and then written, and another process may be migrating the same file.
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate).map_err(failed)?;
        let current = version(&tx).map_err(failed)?;
        if current > latest {
            return Err(StoreError::TooNew { file: file.to_path_buf(), found: current, supported: latest });
        }
        if current >= migration.version {
            continue;
        }
        tx.execute_batch(migration.sql).map_err(failed)?;
        tx.pragma_update(None, "user_version", migration.version).map_err(failed)?;
        tx.commit().map_err(failed)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn user_version(conn: &Connection) -> i64 {
        conn.pragma_query_value(None, "user_version", |row| row.get(0)).unwrap()
    }

    #[test]
    fn versions_count_up_from_one() {
        for (i, m) in MIGRATIONS.iter().enumerate() {
            assert_eq!(m.version, i as i64 + 1);
        }
        let id: i64 = {
            let mut conn = Connection::open_in_memory().unwrap();
            migrate(&mut conn, Path::new(":memory:")).unwrap();
            conn.pragma_query_value(None, "application_id", |row| row.get(0)).unwrap()
        };
        assert_eq!(id, APPLICATION_ID);
    }

    #[test]
    fn a_database_an_older_moldy_wrote_opens_and_its_models_read_without_a_training_path() {
        use super::super::database::tests::TempDir;
        use super::super::{Cell, Store};
        let dir = TempDir::new("schema-7");
        let mut conn = Connection::open(dir.db()).unwrap();
        apply(&mut conn, &dir.db(), &MIGRATIONS[..7]).unwrap();
        assert_eq!(user_version(&conn), 7);
        conn.execute_batch(
            "INSERT INTO experiments (id, name) VALUES (1, 'e');
             INSERT INTO jobs (key, experiment_id, kind, state) VALUES ('train/seed-00', 1, 'train', 'done');
             INSERT INTO models (experiment_id, job_key, level, hparam_source, hparams, seed, epochs, state)
                 VALUES (1, 'train/seed-00', 'default', 'uniform', '{}', 3, 5, 'ok');",
        )
        .unwrap();
        drop(conn);
        let store = Store::open(dir.db()).unwrap();
        assert_eq!(user_version(store.conn()), SCHEMA_VERSION);
        let model = store.model("train/seed-00").unwrap().unwrap();
        assert_eq!((model.seed, model.epochs, model.training_path), (3, 5, None));
        let table = store.models("e").unwrap();
        assert_eq!(table.headers.last().map(String::as_str), Some("trained on"));
        assert_eq!(table.rows.len(), 1);
        assert_eq!(table.rows[0][10], Cell::Null, "an older moldy did not record the path");
    }

    /// Every row of `sql`, each value as SQLite holds it.
    fn rows(conn: &Connection, sql: &str) -> Vec<Vec<rusqlite::types::Value>> {
        let mut stmt = conn.prepare(sql).unwrap();
        let n = stmt.column_count();
        let rows = stmt.query_map([], |row| (0..n).map(|i| row.get(i)).collect::<rusqlite::Result<Vec<_>>>());
        rows.unwrap().collect::<rusqlite::Result<_>>().unwrap()
    }

    #[test]
    fn version_9_keeps_every_control_trial_and_the_view_and_accepts_mppi_and_cem() {
        use super::super::database::tests::TempDir;
        use super::super::Store;
        let dir = TempDir::new("schema-8");
        let mut conn = Connection::open(dir.db()).unwrap();
        conn.pragma_update(None, "foreign_keys", true).unwrap();
        apply(&mut conn, &dir.db(), &MIGRATIONS[..8]).unwrap();
        assert_eq!(user_version(&conn), 8);
        // Two runs: run 2 controlled model 1 again, so run 1's NEMPC trial of that configuration is no longer
        // current; PID and analytical only ran in run 1 and stay current; a live trial is always current.
        conn.execute_batch(
            "INSERT INTO experiments (id, name) VALUES (1, 'e');
             INSERT INTO runs (id, experiment_id, spec, spec_hash, moldy_version, device, host, pid)
                 VALUES (1, 1, 's', 'h1', '0.1.0', 'cpu', 'h', 1), (2, 1, 's', 'h2', '0.1.0', 'cpu', 'h', 1);
             INSERT INTO jobs (key, experiment_id, kind, state, run_id) VALUES
                 ('train/a', 1, 'train', 'done', 1), ('control/old', 1, 'control', 'done', 1),
                 ('control/new', 1, 'control', 'done', 2), ('baseline/pid', 1, 'baseline', 'done', 1),
                 ('baseline/analytical', 1, 'baseline', 'done', 1), ('live/nempc/1', 1, 'live', 'done', 2),
                 ('control/mppi', 1, 'control', 'done', 1), ('baseline/analytical_cem', 1, 'baseline', 'done', 1),
                 ('control/bare', 1, 'control', 'done', 1), ('control/foo', 1, 'control', 'done', 1);
             INSERT INTO models (id, experiment_id, job_key, level, hparam_source, hparams, seed, epochs, state)
                 VALUES (1, 1, 'train/a', 'loss=mse', 'tuned', '{}', 3, 5, 'ok');
             INSERT INTO control_trials (id, experiment_id, job_key, controller, model_id, steps, dt, state_names,
                     iae_per_state, total_iae, solve_p50, state, error, settings, created) VALUES
                 (4, 1, 'control/old', 'nempc', 1, 10, 0.02, '[\"u\"]', '[3.0]', 3.0, 0.001, 'ok', NULL, '{}',
                  '2026-01-01T00:00:00.000Z'),
                 (7, 1, 'control/new', 'nempc', 1, 10, 0.02, '[\"u\"]', '[2.5]', 2.5, NULL, 'ok', NULL, '{}',
                  '2026-01-02T00:00:00.000Z'),
                 (8, 1, 'baseline/pid', 'pid', NULL, 10, 0.02, '[\"u\"]', NULL, NULL, NULL, 'failed', 'diverged',
                  '{\"kp\": 1}', '2026-01-01T00:00:01.000Z'),
                 (9, 1, 'baseline/analytical', 'analytical', NULL, 10, 0.02, '[]', NULL, 1.5, NULL, 'ok', NULL, '{}',
                  '2026-01-01T00:00:02.000Z'),
                 (12, 1, 'live/nempc/1', 'nempc', 1, 10, 0.02, '[]', NULL, 9.0, NULL, 'ok', NULL, '{}',
                  '2026-01-03T00:00:00.000Z');",
        )
        .unwrap();
        let all = "SELECT * FROM control_trials ORDER BY id";
        let current = "SELECT * FROM current_control_trials ORDER BY id";
        let view_sql = "SELECT sql FROM sqlite_schema WHERE name = 'current_control_trials'";
        let indexes =
            "SELECT name, tbl_name, sql FROM sqlite_schema WHERE type = 'index' AND tbl_name = 'control_trials'
                       ORDER BY name";
        let (rows_8, current_8, view_8, indexes_8) =
            (rows(&conn, all), rows(&conn, current), rows(&conn, view_sql), rows(&conn, indexes));
        assert_eq!(rows_8.len(), 5);
        assert_eq!(current_8.iter().map(|r| r[0].clone()).collect::<Vec<_>>(), [7, 8, 9, 12].map(Into::into));
        assert_eq!(indexes_8.len(), 3, "two and the UNIQUE job key's: {indexes_8:?}");
        drop(conn);

        let mut conn = Connection::open(dir.db()).unwrap();
        conn.pragma_update(None, "foreign_keys", true).unwrap();
        apply(&mut conn, &dir.db(), &MIGRATIONS[..9]).unwrap();
        let conn = &mut conn;
        assert_eq!(user_version(conn), 9);
        assert_eq!(rows(conn, all), rows_8, "every row, id and value kept");
        assert_eq!(rows(conn, current), current_8, "the view reads the same trials");
        assert_eq!(rows(conn, view_sql), view_8, "the view is the one version 6 made");
        assert_eq!(rows(conn, indexes), indexes_8);
        assert!(rows(conn, "PRAGMA foreign_key_check").is_empty());
        assert!(rows(conn, "SELECT name FROM sqlite_schema WHERE name LIKE '%_v9'").is_empty());

        let insert = |key: &str, controller: &str, model: Option<i64>| {
            conn.execute(
                "INSERT INTO control_trials (experiment_id, job_key, controller, model_id, steps, dt, state_names,
                     total_iae, state, settings) VALUES (1, ?1, ?2, ?3, 10, 0.02, '[]', 4.0, 'ok', '{}')",
                rusqlite::params![key, controller, model],
            )
        };
        insert("control/mppi", "mppi", Some(1)).unwrap();
        insert("baseline/analytical_cem", "analytical_cem", None).unwrap();
        let refused = |e: rusqlite::Error| e.to_string();
        assert!(refused(insert("control/bare", "mppi", None).unwrap_err()).contains("CHECK constraint failed"));
        assert!(refused(insert("control/foo", "foo", None).unwrap_err()).contains("CHECK constraint failed"));
        assert!(refused(insert("control/foo", "cem", Some(99)).unwrap_err()).contains("FOREIGN KEY"));
        // Run 1's MPPI trial of model 1 is current beside run 2's NEMPC trial: the view sets each controller apart.
        let ids: Vec<i64> = rows(conn, current)
            .iter()
            .map(|r| if let rusqlite::types::Value::Integer(i) = r[0] { i } else { 0 })
            .collect();
        assert_eq!(ids, [7, 8, 9, 12, 13, 14]);
        assert!(rows(conn, "PRAGMA foreign_key_check").is_empty());

        // Version 10's view reads the same rows, every column in the table's order.
        let current_9 = rows(conn, current);
        apply(conn, &dir.db(), MIGRATIONS).unwrap();
        assert_eq!(user_version(conn), 10);
        assert_eq!(rows(conn, current), current_9);
        let names = |sql: &str| -> Vec<String> {
            let stmt = conn.prepare(sql).unwrap();
            stmt.column_names().into_iter().map(String::from).collect()
        };
        assert_eq!(names(current), names(all));
        drop(Store::open(dir.db()).unwrap());
    }

    #[test]
    fn migrates_step_by_step_and_a_failing_step_changes_nothing() {
        let steps = [
            Migration { version: 1, sql: "CREATE TABLE a (x INTEGER) STRICT;" },
            Migration { version: 2, sql: "ALTER TABLE a ADD COLUMN y TEXT;" },
            Migration { version: 3, sql: "CREATE TABLE b (z INTEGER); INSERT INTO nowhere VALUES (1);" },
        ];
        let mut conn = Connection::open_in_memory().unwrap();
        apply(&mut conn, Path::new("t"), &steps[..1]).unwrap();
        assert_eq!(user_version(&conn), 1);
        conn.execute("INSERT INTO a (x) VALUES (7)", []).unwrap();

        apply(&mut conn, Path::new("t"), &steps[..2]).unwrap();
        assert_eq!(user_version(&conn), 2);
        let (x, y): (i64, Option<String>) =
            conn.query_row("SELECT x, y FROM a", [], |r| Ok((r.get(0)?, r.get(1)?))).unwrap();
        assert_eq!((x, y), (7, None));

        let err = apply(&mut conn, Path::new("t"), &steps).unwrap_err();
        assert!(matches!(err, StoreError::Migrate { version: 3, .. }), "{err}");
        assert_eq!(err.to_string(), "migrate database t to schema version 3");
        assert_eq!(crate::util::chain(&err), "migrate database t to schema version 3: no such table: nowhere");
        // The failed step was rolled back whole: no version bump, and the table it created first is gone too.
        assert_eq!(user_version(&conn), 2);
        let b: i64 = conn.query_row("SELECT count(*) FROM sqlite_schema WHERE name = 'b'", [], |r| r.get(0)).unwrap();
        assert_eq!(b, 0);
    }
}
