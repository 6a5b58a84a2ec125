//! `Store`: one connection to the results database, opened for writing (WAL, migrated to this build's schema) or
//! read-only for queries, plus `Store::transaction`, the only way results are written.
//!
//! A `Store` is one SQLite connection: open one per thread (opening an up-to-date database costs a few pragmas).
//! WAL lets any number of readers run beside the one writer; writers queue on the write lock for up to
//! `BUSY_TIMEOUT`, which is why every write transaction is IMMEDIATE (see `transaction`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use rusqlite::{Connection, OpenFlags, TransactionBehavior};

use super::error::{Sqlite, StoreError};
use super::schema::{self, APPLICATION_ID, SCHEMA_VERSION};
use super::transaction::Tx;

/// How long a statement waits for another connection's lock before failing with SQLITE_BUSY. Jobs commit small
/// transactions, so a wait this long means something is stuck rather than busy.
const BUSY_TIMEOUT: Duration = Duration::from_secs(30);

pub struct Store {
    conn: Connection,
    file: PathBuf,
    read_only: bool,
}

impl Store {
    /// The database's name inside a results directory (`results/moldy.sqlite` by default).
    pub const FILE_NAME: &'static str = "moldy.sqlite";

    /// Opens `file` for reading and writing, creating it (and its directory) if needed and migrating it to this
    /// build's schema. A database written by a newer moldy is refused before anything in it is changed.
    pub fn open(file: impl AsRef<Path>) -> Result<Store, StoreError> {
        let file = file.as_ref().to_path_buf();
        check_kind(&file)?;
        if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir { dir: dir.to_path_buf(), source })?;
        }
        let open_failed = |source| StoreError::Open { file: file.clone(), source: Sqlite(source) };
        let mut conn = Connection::open(&file).map_err(open_failed)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(open_failed)?;
        // Identity and version first: switching to WAL rewrites the header, and a refused file must stay as it was.
        let version = check_identity(&conn, &file)?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { file, found: version, supported: SCHEMA_VERSION });
        }
        let mode =
            retry_busy(|| conn.pragma_update_and_check(None, "journal_mode", "wal", |row| row.get::<_, String>(0)))
                .map_err(open_failed)?;
        if !mode.eq_ignore_ascii_case("wal") {
            return Err(StoreError::NotMoldy {
                file,
                reason: format!("SQLite kept journal mode `{mode}` instead of WAL; is it on a network file system?"),
            });
        }
        // NORMAL is durable enough under WAL: a power cut can lose the last commits (those jobs are redone), never
        // corrupt the file. Foreign keys are per connection and off by default in SQLite.
        conn.pragma_update(None, "synchronous", "NORMAL").map_err(open_failed)?;
        conn.pragma_update(None, "foreign_keys", true).map_err(open_failed)?;
        schema::migrate(&mut conn, &file)?;
        Ok(Store { conn, file, read_only: false })
    }

    /// Refuses `file` before a run writes anything when it exists and is not a moldy database this build can
    /// use (another kind of file, or a newer moldy's); an absent file is fine (`open` creates it).
    pub fn check_existing(file: impl AsRef<Path>) -> Result<(), StoreError> {
        let file = file.as_ref();
        if !check_kind(file)? {
            return Ok(());
        }
        let open_failed = |source| StoreError::Open { file: file.to_path_buf(), source: Sqlite(source) };
        let flags = OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX;
        let conn = Connection::open_with_flags(file, flags).map_err(open_failed)?;
        conn.busy_timeout(BUSY_TIMEOUT).map_err(open_failed)?;
        let version = check_identity(&conn, file)?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { file: file.to_path_buf(), found: version, supported: SCHEMA_VERSION });
        }
        Ok(())
    }

    /// Opens an existing database for queries only. It works while a `moldy run` writes (WAL readers see the last
    /// commit), never creates or migrates anything, and every write through it fails.
    pub fn open_read_only(file: impl AsRef<Path>) -> Result<Store, StoreError> {
        let file = file.as_ref().to_path_buf();
        if !check_kind(&file)? {
            return Err(StoreError::Missing { file });
        }
        let open_failed = |source| StoreError::Open { file: file.clone(), source: Sqlite(source) };
        // A reader leaves the results directory as it found it. SQLite's read-only connections to a WAL database
        // create its `-wal` and `-shm` files and leave them behind; a connection that may write, but is made
        // query-only before its first statement, is the last to close when no run is writing, and then removes
        // them, as a run does. Where the file cannot be opened for writing (permissions, a read-only mount) it is
        // read with the read-only flag, which leaves the side files where it can create them at all.
        let query_only = |flags: OpenFlags| -> rusqlite::Result<Connection> {
            let conn = Connection::open_with_flags(&file, flags | OpenFlags::SQLITE_OPEN_NO_MUTEX)?;
            // The guard that makes this connection a reader: every write through it, attached files' included, fails.
            conn.pragma_update(None, "query_only", true)?;
            conn.busy_timeout(BUSY_TIMEOUT)?;
            Ok(conn)
        };
        let conn = query_only(OpenFlags::SQLITE_OPEN_READ_WRITE)
            .or_else(|_| query_only(OpenFlags::SQLITE_OPEN_READ_ONLY))
            .map_err(open_failed)?;
        let version = check_identity(&conn, &file)?;
        if version > SCHEMA_VERSION {
            return Err(StoreError::TooNew { file, found: version, supported: SCHEMA_VERSION });
        }
        if version == 0 {
            // No moldy has written to it: schema versions start at 1.
            return Err(StoreError::Empty { file });
        }
        if version < SCHEMA_VERSION {
            return Err(StoreError::TooOld { file, found: version, supported: SCHEMA_VERSION });
        }
        Ok(Store { conn, file, read_only: true })
    }

    pub fn file(&self) -> &Path {
        &self.file
    }

    pub fn is_read_only(&self) -> bool {
        self.read_only
    }

    /// Runs `f` in one IMMEDIATE transaction and commits it if `f` returns `Ok`; an `Err` rolls everything back.
    ///
    /// IMMEDIATE takes the write lock at BEGIN, so a transaction that reads and then writes waits its turn (up to
    /// the busy timeout) instead of failing with SQLITE_BUSY_SNAPSHOT when another writer commits in between, which
    /// is what a DEFERRED one does.
    pub fn transaction<T, E>(&mut self, f: impl FnOnce(&Tx<'_>) -> Result<T, E>) -> Result<T, E>
    where
        E: From<StoreError>,
    {
        const ACTION: &str = "begin a transaction";
        if self.read_only {
            return Err(StoreError::ReadOnly { file: self.file.clone(), action: ACTION }.into());
        }
        let tx = self
            .conn
            .transaction_with_behavior(TransactionBehavior::Immediate)
            .map_err(StoreError::sql(&self.file, ACTION))?;
        let tx = Tx::new(tx, &self.file);
        let value = f(&tx)?;
        tx.commit()?;
        Ok(value)
    }

    /// The connection, for the reads of the sibling modules (queries, lookups, the job lifecycle).
    pub(super) fn conn(&self) -> &Connection {
        &self.conn
    }
}

/// Whether `file` exists, refusing a path that exists and is not a regular file (a directory, a FIFO, a device):
/// SQLite would fail on it with an I/O error, or block on a FIFO, and the user's path is at fault.
fn check_kind(file: &Path) -> Result<bool, StoreError> {
    let Ok(meta) = std::fs::metadata(file) else { return Ok(false) };
    if meta.is_file() {
        return Ok(true);
    }
    let what = if meta.is_dir() { "a directory" } else { "not a regular file" };
    Err(StoreError::NotAFile { file: file.to_path_buf(), what })
}

/// Checks that `file` is empty or a moldy database and returns its schema version (0 for a new file).
fn check_identity(conn: &Connection, file: &Path) -> Result<i64, StoreError> {
    // One statement is one read snapshot: another process may be committing the first migration right now, and
    // reading the id, version and tables separately could see half of it.
    let (application_id, version, objects): (i64, i64, i64) = retry_busy(|| {
        conn.query_row(
            "SELECT (SELECT application_id FROM pragma_application_id), (SELECT user_version FROM pragma_user_version), \
             (SELECT count(*) FROM sqlite_schema)",
            [],
            |row| Ok((row.get(0)?, row.get(1)?, row.get(2)?)),
        )
    })
    .map_err(|source| match source.sqlite_error_code() {
        // A file that is not SQLite at all is the user's input, not a failure of the run.
        Some(rusqlite::ErrorCode::NotADatabase) => StoreError::NotMoldy {
            file: file.to_path_buf(),
            reason: "it is not an SQLite database at all (another kind of file, or a damaged one)".into(),
        },
        _ => StoreError::Open { file: file.to_path_buf(), source: Sqlite(source) },
    })?;
    let not_moldy = |reason: String| StoreError::NotMoldy { file: file.to_path_buf(), reason };
    if application_id == 0 {
        if objects > 0 || version != 0 {
            return Err(not_moldy(format!("it holds {objects} tables and indexes but not moldy's application id")));
        }
    } else if application_id != APPLICATION_ID {
        return Err(not_moldy(format!("its application id is {application_id:#x}, not moldy's {APPLICATION_ID:#x}")));
    }
    Ok(version)
}

/// Runs `f` again while SQLite answers BUSY, up to the busy timeout. Switching the journal mode while another
/// connection opens the same new file reports BUSY at once, without consulting the busy handler.
fn retry_busy<T>(mut f: impl FnMut() -> rusqlite::Result<T>) -> rusqlite::Result<T> {
    let start = std::time::Instant::now();
    loop {
        match f() {
            Err(rusqlite::Error::SqliteFailure(e, _))
                if e.code == rusqlite::ErrorCode::DatabaseBusy && start.elapsed() < BUSY_TIMEOUT =>
            {
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            other => return other,
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    pub(crate) use crate::test_dir::TempDir;

    impl TempDir {
        pub fn db(&self) -> PathBuf {
            self.0.join(Store::FILE_NAME)
        }
    }

    /// A run of `experiment` with spec hash `spec_hash`, its other fields plain, for tests that only need runs.
    pub(crate) fn plain_run(experiment: &str, spec_hash: &str) -> super::super::records::NewRun {
        super::super::records::NewRun {
            experiment: experiment.into(),
            description: None,
            spec: String::new(),
            spec_hash: spec_hash.into(),
            git_revision: None,
            moldy_version: "0.1.0".into(),
            libtorch_version: None,
            device: "cpu".into(),
            host: "h".into(),
            cpu: None,
            kernels: None,
        }
    }

    fn pragma_i64(store: &Store, name: &str) -> i64 {
        store.conn.pragma_query_value(None, name, |row| row.get(0)).unwrap()
    }

    #[test]
    fn opens_an_empty_file_into_the_current_schema_in_wal_mode() {
        let dir = TempDir::new("fresh");
        let file = dir.0.join("nested/deeper").join(Store::FILE_NAME);
        let store = Store::open(&file).unwrap();
        assert!(file.is_file());
        assert_eq!(pragma_i64(&store, "user_version"), SCHEMA_VERSION);
        assert_eq!(pragma_i64(&store, "foreign_keys"), 1);
        assert_eq!(pragma_i64(&store, "busy_timeout"), 30_000);
        let mode: String = store.conn.pragma_query_value(None, "journal_mode", |row| row.get(0)).unwrap();
        assert_eq!(mode, "wal");
        let mut tables: Vec<String> = store
            .conn
            .prepare("SELECT name FROM sqlite_schema WHERE type = 'table' ORDER BY name")
            .unwrap()
            .query_map([], |row| row.get(0))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        tables.sort();
        for table in [
            "control_trials",
            "datasets",
            "experiments",
            "jobs",
            "models",
            "open_loop",
            "runs",
            "training_epochs",
            "trajectories",
            "tuning_choices",
            "tuning_epochs",
            "tuning_trials",
        ] {
            assert!(tables.iter().any(|t| t == table), "missing table {table} in {tables:?}");
        }
        drop(store);
        // Reopening an up-to-date database changes nothing and keeps the version.
        let store = Store::open(&file).unwrap();
        assert_eq!(pragma_i64(&store, "user_version"), SCHEMA_VERSION);
        assert_eq!(pragma_i64(&store, "application_id"), APPLICATION_ID);
    }

    #[test]
    fn many_connections_opening_a_new_file_at_once_migrate_it_once() {
        let dir = TempDir::new("open-race");
        let barrier = std::sync::Arc::new(std::sync::Barrier::new(4));
        let openers: Vec<_> = (0..4)
            .map(|_| {
                let (file, barrier) = (dir.db(), barrier.clone());
                std::thread::spawn(move || {
                    barrier.wait();
                    Store::open(&file).map(|store| pragma_i64(&store, "user_version"))
                })
            })
            .collect();
        for opener in openers {
            assert_eq!(opener.join().unwrap().unwrap(), SCHEMA_VERSION);
        }
    }

    #[test]
    fn a_newer_schema_is_refused_and_the_file_left_byte_identical() {
        let dir = TempDir::new("newer");
        let file = dir.db();
        {
            let conn = Connection::open(&file).unwrap();
            conn.pragma_update(None, "journal_mode", "delete").unwrap();
            conn.pragma_update(None, "application_id", APPLICATION_ID).unwrap();
            conn.pragma_update(None, "user_version", SCHEMA_VERSION + 1).unwrap();
            conn.execute_batch("CREATE TABLE future (x INTEGER); INSERT INTO future VALUES (42);").unwrap();
        }
        let before = std::fs::read(&file).unwrap();
        let err = Store::open(&file).err().expect("a newer schema must be refused");
        let message = err.to_string();
        assert!(
            matches!(err, StoreError::TooNew { found, supported, .. } if found == SCHEMA_VERSION + 1 && supported == SCHEMA_VERSION)
        );
        assert!(message.contains(&file.display().to_string()), "{message}");
        assert!(
            message.ends_with(&format!(
                "has schema version {}, newer than this moldy's {SCHEMA_VERSION}; upgrade moldy",
                SCHEMA_VERSION + 1
            )),
            "{message}"
        );
        assert!(matches!(Store::open_read_only(&file), Err(StoreError::TooNew { .. })));
        assert_eq!(std::fs::read(&file).unwrap(), before, "the refused database was modified");
        let leftovers: Vec<_> = std::fs::read_dir(&dir.0).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(leftovers.len(), 1, "refusing left files behind: {leftovers:?}");
    }

    #[test]
    fn a_foreign_sqlite_file_is_not_taken_over() {
        let dir = TempDir::new("foreign");
        let file = dir.db();
        Connection::open(&file).unwrap().execute_batch("CREATE TABLE jobs (whatever TEXT);").unwrap();
        let err = Store::open(&file).err().unwrap();
        assert!(matches!(err, StoreError::NotMoldy { .. }), "{err}");
        assert!(err.to_string().contains("not a moldy results database"), "{err}");
    }

    #[test]
    fn read_only_open_needs_an_existing_current_database() {
        let dir = TempDir::new("ro-missing");
        let err = Store::open_read_only(dir.db()).err().unwrap();
        assert!(matches!(err, StoreError::Missing { .. }), "{err}");
        assert!(!dir.db().exists(), "a read-only open created the file");

        // A zero-byte file, as `touch` leaves it, holds no results: bad input, not an old schema.
        std::fs::write(dir.db(), b"").unwrap();
        let err = Store::open_read_only(dir.db()).err().unwrap();
        assert!(matches!(err, StoreError::Empty { .. }) && err.is_bad_input(), "{err}");
        assert_eq!(std::fs::metadata(dir.db()).unwrap().len(), 0, "a reader wrote to it");

        // An older database is not migrated by a reader.
        let conn = Connection::open(dir.db()).unwrap();
        conn.pragma_update(None, "application_id", APPLICATION_ID).unwrap();
        conn.pragma_update(None, "user_version", SCHEMA_VERSION - 1).unwrap();
        drop(conn);
        let err = Store::open_read_only(dir.db()).err().unwrap();
        assert!(matches!(err, StoreError::TooOld { found, .. } if found == SCHEMA_VERSION - 1), "{err}");
    }

    /// Every file in `dir` with its bytes and modification time.
    fn listing(dir: &Path) -> Vec<(std::ffi::OsString, Vec<u8>, std::time::SystemTime)> {
        let mut v: Vec<_> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                (e.file_name(), std::fs::read(e.path()).unwrap(), e.metadata().unwrap().modified().unwrap())
            })
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_reader_leaves_the_results_directory_as_it_found_it() {
        let dir = TempDir::new("ro-side-files");
        let mut store = Store::open(dir.db()).unwrap();
        store.begin_run(&plain_run("e", "h")).unwrap();
        drop(store);
        let before = listing(&dir.0);
        assert_eq!(before.len(), 1, "a closed writer leaves the database alone: {before:?}");
        let reader = Store::open_read_only(dir.db()).unwrap();
        assert_eq!(reader.runs(None).unwrap().rows.len(), 1);
        assert!(reader.conn().execute("DELETE FROM runs", []).is_err(), "a reader cannot write");
        drop(reader);
        assert_eq!(listing(&dir.0), before, "the files, their bytes and times are as they were");

        // Beside an open writer, the reader leaves the writer's side files to it.
        let writer = Store::open(dir.db()).unwrap();
        let reader = Store::open_read_only(dir.db()).unwrap();
        drop(reader);
        assert!(dir.0.join("moldy.sqlite-wal").exists(), "the writer's log is still there");
        drop(writer);
        assert_eq!(listing(&dir.0).len(), 1);
    }

    #[test]
    fn a_directory_or_fifo_named_as_the_database_is_bad_input() {
        let dir = TempDir::new("db-kind");
        let sub = dir.0.join("sub");
        std::fs::create_dir(&sub).unwrap();
        for err in [Store::open(&sub).err().unwrap(), Store::open_read_only(&sub).err().unwrap()] {
            assert!(matches!(err, StoreError::NotAFile { what: "a directory", .. }) && err.is_bad_input(), "{err}");
        }
        assert!(Store::check_existing(&sub).unwrap_err().is_bad_input());
        assert_eq!(std::fs::read_dir(&sub).unwrap().count(), 0, "nothing created inside the directory");
        let fifo = dir.0.join("fifo");
        if std::process::Command::new("mkfifo").arg(&fifo).status().is_ok_and(|s| s.success()) {
            // Opening a FIFO would block until a writer comes: the kind is checked without opening it.
            let err = Store::open_read_only(&fifo).err().unwrap();
            assert!(matches!(err, StoreError::NotAFile { what: "not a regular file", .. }), "{err}");
        } else {
            eprintln!("SKIPPED the FIFO case: `mkfifo` did not run here");
        }
    }

    #[test]
    fn a_failing_transaction_rolls_back_and_a_read_only_store_refuses_one() {
        let dir = TempDir::new("rollback");
        let mut store = Store::open(dir.db()).unwrap();
        let result: Result<(), StoreError> = store.transaction(|tx| {
            tx.raw_conn()
                .execute("INSERT INTO experiments (name) VALUES ('kept?')", [])
                .map_err(StoreError::sql(Path::new("t"), "insert"))?;
            Err(StoreError::Query { file: PathBuf::from("t"), reason: "deliberate".into() })
        });
        assert!(result.is_err());
        let n: i64 = store.conn.query_row("SELECT count(*) FROM experiments", [], |row| row.get(0)).unwrap();
        assert_eq!(n, 0, "the insert of a failed transaction was committed");

        let mut reader = Store::open_read_only(dir.db()).unwrap();
        let err = reader.transaction(|_| Ok::<_, StoreError>(())).unwrap_err();
        assert!(matches!(err, StoreError::ReadOnly { .. }), "{err}");
    }
}
