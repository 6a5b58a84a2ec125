//! `moldy serve` for the dashboard's tests: the real server started in a test's directory, and the JSON of
//! `moldy query` that its pages and endpoints are held to.

use std::io::BufRead;
use std::net::SocketAddr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use super::{moldy_command, moldy_within, Killed};

/// `moldy serve` started in `dir` with `args`, and the address it printed.
pub fn start_serve(dir: &Path, args: &[&str]) -> (Killed, SocketAddr) {
    start_serve_by(moldy_command(dir, &[]), args)
}

/// `command` (a `moldy` in its directory) started as `moldy serve` with `args`, and the address it printed.
pub fn start_serve_by(mut command: Command, args: &[&str]) -> (Killed, SocketAddr) {
    let mut all = vec!["serve", "--bind", "127.0.0.1:0"];
    all.extend_from_slice(args);
    let mut child = Killed(command.args(&all).stdout(Stdio::piped()).stderr(Stdio::null()).spawn().unwrap());
    let stdout = std::io::BufReader::new(child.0.stdout.take().unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in stdout.lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let line = rx.recv_timeout(Duration::from_secs(60)).expect("moldy serve prints its address within 60 s");
    let addr = line
        .split("at http://")
        .nth(1)
        .and_then(|rest| rest.trim_end_matches('/').parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    assert!(line.starts_with("serving ") && line.contains("moldy.sqlite"), "{line}");
    (child, addr)
}

/// `moldy query args… --format json` over the results in `dir/out`.
pub fn query_json(dir: &Path, args: &[&str]) -> String {
    let mut all = vec!["query"];
    all.extend_from_slice(args);
    all.extend(["--results", "out", "--format", "json"]);
    let run = moldy_within(dir, &all, &[], Duration::from_secs(60));
    assert_eq!(run.code, 0, "moldy {all:?}: {}", run.stderr);
    run.stdout
}

/// Checks that table `id`, read off a page as its `headers` and each row's cells' full values (`None` for a cell
/// with no value), holds exactly the rows of the JSON array `json`, value for value.
pub fn same_rows(id: &str, headers: &[String], html: &[Vec<Option<String>>], json: &str) {
    let rows: Vec<serde_json::Map<String, serde_json::Value>> = serde_json::from_str(json).unwrap();
    assert_eq!(html.len(), rows.len(), "table {id}: rows on the page and in the JSON");
    assert!(!rows.is_empty(), "table {id} is empty: the check would prove nothing");
    for (r, (cells, row)) in html.iter().zip(&rows).enumerate() {
        assert_eq!(cells.len(), row.len(), "table {id} row {r}");
        assert_eq!(headers.len(), row.len(), "table {id}: headers");
        for (cell, key) in cells.iter().zip(headers) {
            let value = row.get(key).unwrap_or_else(|| panic!("table {id}: column {key} is not in the JSON"));
            let same = match (cell, value) {
                (None, serde_json::Value::Null) => true,
                (Some(c), serde_json::Value::String(s)) => c == s,
                (Some(c), serde_json::Value::Number(n)) => c.parse::<f64>().ok() == n.as_f64(),
                _ => false,
            };
            assert!(same, "table {id} row {r} column {key}: page {cell:?}, JSON {value}");
        }
    }
}
