//! Reads of what a run left under `dir/out`: rows of the results database (through `moldy query`, or read in this
//! process), and the files beside it.

use std::path::Path;

use super::{moldy_in, Scratch};

/// Rows of a read-only SQL query, as CSV lines without the header.
pub fn sql(dir: &Path, query: &str) -> Vec<String> {
    let run = moldy_in(dir, &["query", "--results", "out", "--format", "csv", "sql", query]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    run.stdout.lines().skip(1).map(|l| l.trim().to_string()).collect()
}

/// Rows of `query` on the results database under `dir/out`, read in this process (a `moldy query` costs a
/// libtorch start), each row's columns joined by `,`.
pub fn db(dir: &Path, query: &str) -> Vec<String> {
    use rusqlite::types::Value;
    let conn =
        rusqlite::Connection::open_with_flags(dir.join("out/moldy.sqlite"), rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY)
            .unwrap();
    let mut stmt = conn.prepare(query).unwrap();
    let n = stmt.column_count();
    let rows = stmt.query_map([], |row| {
        let cells: Vec<String> = (0..n)
            .map(|i| match row.get::<_, Value>(i).unwrap() {
                Value::Null => String::new(),
                Value::Integer(v) => v.to_string(),
                Value::Real(v) => v.to_string(),
                Value::Text(v) => v,
                Value::Blob(v) => format!("{} bytes", v.len()),
            })
            .collect();
        Ok(cells.join(","))
    });
    rows.unwrap().map(Result::unwrap).collect()
}

/// Attempts per job kind, e.g. `["baseline,2", "control,2", …]`.
pub fn attempts(dir: &Path) -> Vec<String> {
    db(dir, "SELECT kind, max(attempts) FROM jobs GROUP BY kind ORDER BY kind")
}

/// The files of `dir/out` but the database, relative to `dir`, sorted.
pub fn results_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = Scratch::files_under(&dir.join("out"))
        .into_iter()
        .filter(|p| !p.to_string_lossy().contains("moldy.sqlite"))
        .map(|p| p.strip_prefix(dir).unwrap().display().to_string())
        .collect();
    names.sort();
    names
}
