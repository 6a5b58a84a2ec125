//! The dashboard in a real browser: headless Chromium (over WebDriver) loads `moldy serve`'s pages over the database
//! of a real tiny study. What it renders is held to `moldy query`'s JSON, cell by cell, with each number shown as
//! that value's rounding; the console stays free of errors; and an open page follows a second run as it writes,
//! reloaded by its own script. The screenshots it takes are kept under `target/tmp/dashboard-screenshots/`.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::common::{
    get, moldy_command, moldy_within, query_json, same_rows, skipped, start_serve, tiny_study, Browser, Killed, Scratch,
};

const TEST: &str = "browser::the_dashboard_in_chromium_shows_moldy_querys_numbers_and_follows_a_run";

/// Every table of the page as the browser laid it out: id, headers, and per cell its full value, its text, whether
/// it is a number, and whether it takes room on the screen.
const TABLES: &str = r#"
return Array.from(document.querySelectorAll('table')).map(function (t) {
  return {
    id: t.id,
    headers: Array.from(t.querySelectorAll('thead th')).map(function (h) { return h.textContent; }),
    rows: Array.from(t.querySelectorAll('tbody tr')).map(function (tr) {
      return Array.from(tr.querySelectorAll('td')).map(function (td) {
        var box = td.getBoundingClientRect();
        return { value: td.getAttribute('data-value'), text: td.textContent,
                 number: td.classList.contains('n'), shown: box.width > 0 && box.height > 0 };
      });
    })
  };
});
"#;

/// One table read off the rendered page.
struct Rendered {
    headers: Vec<String>,
    cells: Vec<Vec<serde_json::Value>>,
}

fn tables(browser: &Browser) -> Vec<(String, Rendered)> {
    let all = browser.eval(TABLES);
    all.as_array()
        .expect("a list of tables")
        .iter()
        .map(|t| {
            let headers = t["headers"].as_array().unwrap().iter().map(|h| h.as_str().unwrap().to_string()).collect();
            let cells = t["rows"].as_array().unwrap().iter().map(|r| r.as_array().unwrap().clone()).collect();
            (t["id"].as_str().unwrap().to_string(), Rendered { headers, cells })
        })
        .collect()
}

/// Whether `text` is `value` rounded as shown: within half a unit of its last digit (a whole number's trailing
/// zeros count as rounded away).
fn shows_rounded(text: &str, value: &str) -> bool {
    let (Ok(shown), Ok(full)) = (text.parse::<f64>(), value.parse::<f64>()) else {
        return false;
    };
    let (mantissa, exponent) = match text.split_once(['e', 'E']) {
        Some((m, e)) => (m, e.parse::<i32>().unwrap_or(0)),
        None => (text, 0),
    };
    let unit = match mantissa.split_once('.') {
        Some((_, decimals)) => -(decimals.len() as i32),
        None => mantissa.len() as i32 - mantissa.trim_end_matches('0').len() as i32,
    };
    (shown - full).abs() <= 0.5 * 10f64.powi(exponent + unit) * (1.0 + 1e-9)
}

/// Checks table `id` as rendered against the JSON array `json`: the full values are the JSON's, every cell takes
/// room on the screen, a number shows its value's rounding, a text its value, and a cell with no value says so.
fn check_table(rendered: &[(String, Rendered)], id: &str, json: &str) {
    let (_, table) = rendered.iter().find(|(i, _)| i == id).unwrap_or_else(|| panic!("no table {id} rendered"));
    let values: Vec<Vec<Option<String>>> =
        table.cells.iter().map(|row| row.iter().map(|c| c["value"].as_str().map(str::to_string)).collect()).collect();
    same_rows(id, &table.headers, &values, json);
    for (r, row) in table.cells.iter().enumerate() {
        for (c, cell) in row.iter().enumerate() {
            let at = format!("table {id} row {r} column {}: {cell}", table.headers[c]);
            let text = cell["text"].as_str().unwrap();
            assert_eq!(cell["shown"], true, "{at}: not laid out on the screen");
            match cell["value"].as_str() {
                None => assert_eq!(text, "none", "{at}"),
                Some(value) if cell["number"] == true => assert!(shows_rounded(text, value), "{at}"),
                Some(value) => assert!(text == value, "{at}"),
            }
        }
    }
}

/// Checks that the page fits the window's width: wide tables and figures scroll or scale inside it.
fn fits_the_width(browser: &Browser, page: &str) {
    let widths = browser.eval("return [document.documentElement.scrollWidth, document.documentElement.clientWidth];");
    assert!(widths[0].as_f64() <= widths[1].as_f64(), "{page} is wider than the window: {widths}");
}

/// The errors in the browser's console since the last look, as lines.
fn console_errors(browser: &Browser) -> Vec<String> {
    browser.console().iter().filter(|e| e.is_error()).map(|e| format!("{} {}", e.source, e.message)).collect()
}

fn screenshots() -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots")
}

/// The experiment and state of every row of the rendered runs table, and whether the page still carries the mark
/// the test left on it (it does not once the page reloaded itself).
const RUNS: &str = r#"
var table = document.getElementById('runs');
var heads = table ? Array.from(table.querySelectorAll('thead th')).map(function (h) { return h.textContent; }) : [];
var e = heads.indexOf('experiment'), s = heads.indexOf('state');
var rows = table ? Array.from(table.querySelectorAll('tbody tr')).map(function (tr) {
  var td = tr.querySelectorAll('td');
  return [td[e].textContent, td[s].textContent];
}) : [];
return { marked: window.moldyTestMark === true, rows: rows };
"#;

#[test]
fn the_dashboard_in_chromium_shows_moldy_querys_numbers_and_follows_a_run() {
    let browser = match Browser::start() {
        Ok(browser) => browser,
        Err(reason) => return skipped(TEST, &reason),
    };
    let dir = Scratch::new();
    let study = moldy_within(&dir.0, &tiny_study(&[]), &[], Duration::from_secs(600));
    assert_eq!(study.code, 0, "{}\n{}", study.stdout, study.stderr);
    let (_server, addr) = start_serve(&dir.0, &["--results", "out"]);
    let shots = screenshots();
    let _ = std::fs::remove_dir_all(&shots);

    // The index: experiments, runs and provenance, as rendered.
    browser.goto(&format!("http://{addr}/"));
    let index = tables(&browser);
    check_table(&index, "runs", &query_json(&dir.0, &["runs"]));
    check_table(&index, "provenance", &get(addr, "/api/provenance").body);
    check_table(&index, "experiments", &get(addr, "/api/experiments").body);
    assert_eq!(console_errors(&browser), Vec::<String>::new(), "the index's console");
    fits_the_width(&browser, "the index");
    browser.screenshot(&shots.join("index.png"));

    // An experiment's page: every table is the CLI's.
    browser.goto(&format!("http://{addr}/experiment/quickstart"));
    let page = tables(&browser);
    for id in ["iae", "compare", "models", "tuning", "status"] {
        check_table(&page, id, &query_json(&dir.0, &[id, "--experiment", "quickstart"]));
    }
    check_table(&page, "trials", &get(addr, "/api/trials?experiment=quickstart").body);
    assert_eq!(console_errors(&browser), Vec::<String>::new(), "the experiment page's console");
    fits_the_width(&browser, "the experiment page");
    browser.screenshot(&shots.join("experiment.png"));

    // The figures page: every figure drawn is an SVG the browser parsed and laid out with room.
    browser.goto(&format!("http://{addr}/experiment/quickstart/figures"));
    let figures = browser.eval(
        "return Array.from(document.querySelectorAll('div.figure')).map(function (d) {
           var svg = d.querySelector('svg'); var box = svg ? svg.getBoundingClientRect() : null;
           return { id: d.id, svg: !!svg, width: box ? box.width : 0, height: box ? box.height : 0,
                    marks: svg ? svg.querySelectorAll('path, polyline, rect, circle, line').length : 0 };
         });",
    );
    let figures = figures.as_array().unwrap();
    assert!(figures.len() >= 3, "the tiny study draws several figures: {figures:?}");
    for f in figures {
        assert!(f["svg"] == true && f["width"].as_f64() > Some(100.0) && f["height"].as_f64() > Some(100.0), "{f}");
        assert!(f["marks"].as_u64() > Some(10), "an SVG with almost nothing drawn: {f}");
    }
    assert_eq!(console_errors(&browser), Vec::<String>::new(), "the figures page's console");
    fits_the_width(&browser, "the figures page");
    browser.screenshot(&shots.join("figures.png"));

    // A JSON endpoint opened in the browser is the CLI's JSON, and asks for nothing the server lacks (an icon).
    browser.goto(&format!("http://{addr}/api/iae?experiment=quickstart"));
    let shown = browser.eval("return document.body.innerText;");
    let shown: serde_json::Value = serde_json::from_str(shown.as_str().unwrap()).unwrap();
    let cli: serde_json::Value =
        serde_json::from_str(&query_json(&dir.0, &["iae", "--experiment", "quickstart"])).unwrap();
    assert_eq!(shown, cli);
    assert_eq!(console_errors(&browser), Vec::<String>::new(), "a JSON endpoint's console");

    // An open index follows a second run while it writes: the page reloads itself (the test's mark is gone) and
    // shows the new experiment while the run still goes, then its end.
    browser.goto(&format!("http://{addr}/"));
    assert_eq!(browser.eval("window.moldyTestMark = true; return true;"), true);
    // Another seed and longer work, so that nothing is reused and the run writes for a while.
    let longer = [
        "--set",
        "name=quick_two",
        "--set",
        "seed=2",
        "--set",
        "data.samples=20000",
        "--set",
        "train.epochs=40",
        "--set",
        "control.duration=60",
    ];
    let mut run = Killed(moldy_command(&dir.0, &tiny_study(&longer)).spawn().unwrap());
    let started = Instant::now();
    // What the page showed of the new run while its process lived, and when it first did.
    let (mut while_running, mut first_seen, mut finished, mut exit) = (Vec::new(), None, false, None);
    while started.elapsed() < Duration::from_secs(600) && !finished {
        std::thread::sleep(Duration::from_millis(250));
        if exit.is_none() {
            exit = run.0.try_wait().unwrap().map(|s| s.code());
        }
        let now = browser.eval(RUNS);
        let rows = now["rows"].as_array().cloned().unwrap_or_default();
        let state = rows.iter().find(|r| r[0] == "quick_two").map(|r| r[1].as_str().unwrap().to_string());
        if let (Some(state), None, false) = (&state, exit, now["marked"] == true) {
            first_seen.get_or_insert(started.elapsed());
            if !while_running.contains(state) {
                while_running.push(state.clone());
            }
        }
        finished = exit.is_some() && state.as_deref() == Some("finished");
    }
    assert_eq!(exit, Some(Some(0)), "the second run");
    let after = first_seen.expect("the open page never showed the second run while it wrote");
    // (It may show `finished` too, in the moment between the run's last write and its process's exit.)
    assert!(while_running.iter().any(|s| s == "running"), "states shown while the run wrote: {while_running:?}");
    assert!(finished, "the page never showed the second run finished");
    eprintln!("the open page showed quick_two {while_running:?} from {:.1} s after it started", after.as_secs_f64());
    assert_eq!(console_errors(&browser), Vec::<String>::new(), "the console while the page followed the run");
    browser.screenshot(&shots.join("index-after-second-run.png"));
    eprintln!("screenshots in {}", shots.display());
}

#[test]
fn a_rounded_number_is_within_half_its_last_digit() {
    assert!(shows_rounded("0.123", "0.1234"));
    assert!(shows_rounded("0.124", "0.1235"));
    assert!(!shows_rounded("0.124", "0.1234"));
    assert!(shows_rounded("1.2e-5", "0.0000123"));
    assert!(!shows_rounded("1.2e-5", "0.000013"));
    assert!(shows_rounded("1200", "1234"));
    assert!(!shows_rounded("1300", "1234"));
    assert!(shows_rounded("17", "17"));
    assert!(!shows_rounded("none", "17"));
}
