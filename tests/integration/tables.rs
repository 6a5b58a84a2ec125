//! `moldy query`'s text tables read back whole when piped or redirected: every cell of every row is one value of the
//! same query's `--format json`, unbroken and on its row's one line, so `grep` and `awk` never meet half a word.

use crate::common::{moldy_in, Scratch};

/// A results database from a real small run: one level with an underscore in its name, tuned (two trials of two
/// epochs) and uniform, one seed each, a short control task; the cheap settings of `commands.rs`.
fn small_run(dir: &Scratch) {
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let mut args = vec!["run", spec, "--device", "cpu", "--results", "out"];
    for set in [
        "study.levels=[smooth_l1]",
        "study.sources=[tuned, uniform]",
        "tune.trials=2",
        "tune.max_epochs=2",
        "train.seeds=1",
        "train.epochs=2",
        "data.samples=600",
        "control.duration=0.4",
        "figures=[]",
    ] {
        args.extend(["--set", set]);
    }
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
}

/// The text table's parts: its header line, the `[start, end)` character columns its rule marks, and its row lines.
struct Text {
    header: Vec<char>,
    columns: Vec<(usize, usize)>,
    rows: Vec<Vec<char>>,
}

fn parse(text: &str) -> Text {
    let lines: Vec<Vec<char>> = text.lines().map(|l| l.chars().collect()).collect();
    let rule = lines
        .iter()
        .position(|l| l.contains(&'-') && l.iter().all(|c| matches!(c, '-' | ' ')))
        .unwrap_or_else(|| panic!("no rule line:\n{text}"));
    assert!(rule >= 1, "no header above the rule:\n{text}");
    let mut columns = vec![];
    let mut start = None;
    for (i, c) in lines[rule].iter().chain([&' ']).enumerate() {
        match (c, start) {
            ('-', None) => start = Some(i),
            (' ', Some(a)) => {
                columns.push((a, i));
                start = None;
            }
            _ => {}
        }
    }
    let rows = lines[rule + 1..].iter().filter(|l| l.iter().collect::<String>() != "(no rows)").cloned().collect();
    Text { header: lines[rule - 1].clone(), columns, rows }
}

/// What `line` holds in `column`, trimmed; and checks that the gap before it is blank (no cell spills over).
fn cell(line: &[char], column: (usize, usize), gap_from: usize) -> String {
    let at = |i: usize| line.get(i).copied().unwrap_or(' ');
    let gap: String = (gap_from..column.0).map(at).collect();
    assert!(
        gap.trim().is_empty(),
        "a cell spills into the gap before column {column:?}: {:?}",
        line.iter().collect::<String>()
    );
    (column.0..column.1).map(at).collect::<String>().trim().to_string()
}

/// Whether the table's `shown` text is the JSON `value` as the table shows it: text whole (a line break as a space),
/// an integer exactly, a float to the precision its digits show, no value as `none`.
fn shows(shown: &str, value: &serde_json::Value) -> bool {
    use serde_json::Value;
    match value {
        Value::Null => shown == "none",
        // An aligned column cannot show a value's leading or trailing spaces.
        Value::String(s) => shown == s.replace('\n', " ").trim(),
        Value::Number(n) if n.is_i64() || n.is_u64() => shown == n.to_string(),
        Value::Number(n) => {
            let v = n.as_f64().unwrap();
            let (mantissa, exponent) = shown.split_once('e').unwrap_or((shown, "0"));
            let (Ok(m), Ok(e)) = (mantissa.parse::<f64>(), exponent.parse::<i32>()) else { return false };
            let decimals = mantissa.split_once('.').map_or(0, |(_, d)| d.len()) as i32;
            // Half a unit of the last digit shown, and a little for the decimal text's own rounding.
            let tolerance = 0.5 * 10f64.powi(e - decimals) * (1.0 + 1e-9) + 1e-12 * v.abs();
            (m * 10f64.powi(e) - v).abs() <= tolerance
        }
        other => panic!("a table cell is never {other}"),
    }
}

/// Checks `query`'s piped text table against its `--format json` rows: one line per row, and in each column the
/// whole value.
fn check_query(dir: &Scratch, query: &[&str]) -> usize {
    let args = |format: &'static str| [&["query", "--results", "out", "--format", format], query].concat();
    let json = moldy_in(&dir.0, &args("json"));
    assert_eq!(json.code, 0, "{query:?}: {}", json.stderr);
    let rows: Vec<serde_json::Map<String, serde_json::Value>> =
        serde_json::from_str(&json.stdout).unwrap_or_else(|e| panic!("{query:?}: {e}\n{}", json.stdout));
    let table = moldy_in(&dir.0, &args("table"));
    assert_eq!(table.code, 0, "{query:?}: {}", table.stderr);
    let text = parse(&table.stdout);
    let shown = &table.stdout;
    assert_eq!(text.rows.len(), rows.len(), "{query:?}: one line per row, nothing wrapped:\n{shown}");
    // Each header sits whole over its column, and names one key of the JSON rows (whose map is ordered by name).
    let gap = |k: usize| if k == 0 { 0 } else { text.columns[k - 1].1 };
    let headers: Vec<String> = (0..text.columns.len()).map(|k| cell(&text.header, text.columns[k], gap(k))).collect();
    for row in &rows {
        let mut keys: Vec<&String> = row.keys().collect();
        let mut named: Vec<&String> = headers.iter().collect();
        keys.sort();
        named.sort();
        assert_eq!(keys, named, "{query:?}: the headers are not the JSON keys:\n{shown}");
    }
    for (line, row) in text.rows.iter().zip(&rows) {
        for (k, name) in headers.iter().enumerate() {
            let got = cell(line, text.columns[k], gap(k));
            let value = &row[name];
            assert!(shows(&got, value), "{query:?}, column `{name}`: {got:?} is not {value} whole:\n{shown}");
        }
        assert!(line.len() <= text.columns.last().unwrap().1, "{query:?}: text past the last column:\n{shown}");
    }
    rows.len()
}

#[test]
fn piped_query_tables_keep_every_value_whole() {
    let dir = Scratch::new();
    small_run(&dir);
    let mut rows = 0;
    for query in [
        &["iae"][..],
        &["compare"],
        &["runs"],
        &["models"],
        &["tuning"],
        &["status"],
        &["sql", "SELECT * FROM runs"],
        &["sql", "SELECT name, description, created FROM experiments"],
    ] {
        rows += check_query(&dir, query);
    }
    assert!(rows >= 10, "the run recorded too little to read back ({rows} rows)");
    // The cells the old 80-column wrap broke are there, each as one word.
    let models = moldy_in(&dir.0, &["query", "--results", "out", "models"]).stdout;
    assert!(models.split_whitespace().any(|w| w == "loss=smooth_l1"), "{models}");
    // Redirected to a file, the table is the same whole one.
    let file = dir.0.join("models.txt");
    let status = crate::common::moldy_command(&dir.0, &["query", "--results", "out", "models"])
        .stdout(std::fs::File::create(&file).unwrap())
        .status()
        .unwrap();
    assert!(status.success());
    assert_eq!(std::fs::read_to_string(&file).unwrap(), models);
}
