//! `moldy serve`: the real binary over the database of a real tiny study, asked with a plain HTTP/1.1 client. Every
//! JSON endpoint is `moldy query … --format json` byte for byte, the numbers of the pages are that JSON's, the
//! figures are the SVGs `moldy run` drew, bad targets answer 404 or 400, nothing is written to the results
//! directory, and the refresh token changes when a second run writes. One study serves every check.

use std::time::{Duration, Instant};

use crate::common::{
    exchange, get, moldy_within, parse_answer, query_json, same_rows, send_signal, start_serve, start_serve_by,
    tiny_study, Answer, Scratch,
};

/// The HTML table with id `id`: its headers, and per row each cell's full value (`None` for a cell with no value).
fn html_table(page: &str, id: &str) -> (Vec<String>, Vec<Vec<Option<String>>>) {
    let start = page.find(&format!("<table id=\"{id}\">")).unwrap_or_else(|| panic!("no table {id}:\n{page}"));
    let table = &page[start..start + page[start..].find("</table>").unwrap()];
    let head = &table[table.find("<thead>").unwrap()..table.find("</thead>").unwrap()];
    let headers = head.split("<th>").skip(1).map(|h| unescape(h.split("</th>").next().unwrap())).collect();
    let body = &table[table.find("<tbody>").unwrap()..];
    let rows = body
        .split("<tr>")
        .skip(1)
        .map(|row| {
            row.split("<td").skip(1).map(|cell| attribute(cell.split('>').next().unwrap(), "data-value")).collect()
        })
        .collect();
    (headers, rows)
}

fn unescape(text: &str) -> String {
    text.replace("&lt;", "<").replace("&gt;", ">").replace("&quot;", "\"").replace("&#39;", "'").replace("&amp;", "&")
}

fn attribute(tag: &str, name: &str) -> Option<String> {
    let at = tag.find(&format!("{name}=\""))? + name.len() + 2;
    let value = &tag[at..at + tag[at..].find('"')?];
    Some(
        value
            .replace("&lt;", "<")
            .replace("&gt;", ">")
            .replace("&quot;", "\"")
            .replace("&#39;", "'")
            .replace("&amp;", "&"),
    )
}

/// Checks that the HTML table `id` of `page` holds exactly the rows of the JSON array `json`, value for value.
fn same_cells(page: &str, id: &str, json: &str) {
    let (headers, html) = html_table(page, id);
    same_rows(id, &headers, &html, json);
}

#[test]
fn serve_shows_what_moldy_query_prints_and_follows_a_run() {
    let dir = Scratch::new();
    let study = moldy_within(&dir.0, &tiny_study(&[]), &[], Duration::from_secs(600));
    assert_eq!(study.code, 0, "{}\n{}", study.stdout, study.stderr);
    let results = dir.0.join("out");
    let before = Scratch::files_under(&results)
        .into_iter()
        .map(|p| {
            let bytes = std::fs::read(&p).unwrap();
            (p, bytes)
        })
        .collect::<Vec<_>>();
    let (mut server, addr) = start_serve(&dir.0, &["--results", "out"]);
    // `moldy serve` became the dashboard's own binary, which maps no libtorch (its memory is the dashboard's).
    assert_eq!(program_of(server.0.id()), ("moldy-dashboard".to_string(), false), "the serving process");

    // Every JSON endpoint is the CLI's JSON, byte for byte, named or by default (the latest experiment).
    for what in ["iae", "compare", "models", "tuning", "status", "runs"] {
        let cli = query_json(&dir.0, &[what, "--experiment", "quickstart"]);
        let api = get(addr, &format!("/api/{what}?experiment=quickstart"));
        assert_eq!(api.status, 200, "/api/{what}: {}", api.body);
        assert_eq!(api.header("content-type"), Some("application/json"));
        assert_eq!(api.body, cli, "/api/{what}");
        assert_eq!(get(addr, &format!("/api/{what}")).body, query_json(&dir.0, &[what]), "/api/{what} by default");
    }
    assert_eq!(get(addr, "/api/runs").body, query_json(&dir.0, &["runs"]));
    let experiments: Vec<serde_json::Value> = serde_json::from_str(&get(addr, "/api/experiments").body).unwrap();
    assert_eq!(experiments.len(), 1, "{experiments:?}");
    assert_eq!(experiments[0]["experiment"], "quickstart");
    assert_eq!(experiments[0]["runs"], 1);

    // Every tuning trial, with the best objective of its level so far, against the table's own rows.
    let trials: Vec<serde_json::Value> =
        serde_json::from_str(&get(addr, "/api/trials?experiment=quickstart").body).unwrap();
    let recorded: Vec<serde_json::Value> = serde_json::from_str(&query_json(
        &dir.0,
        &["sql", "SELECT level, number, state, objective FROM tuning_trials ORDER BY level, number"],
    ))
    .unwrap();
    assert_eq!(trials.len(), recorded.len());
    assert!(trials.len() >= 6, "3 trials per level: {trials:?}");
    let mut best: Option<(String, f64)> = None;
    for (t, r) in trials.iter().zip(&recorded) {
        assert_eq!(
            (&t["level"], &t["trial"], &t["state"], &t["objective"]),
            (&r["level"], &r["number"], &r["state"], &r["objective"])
        );
        let level = r["level"].as_str().unwrap().to_string();
        let objective = r["objective"].as_f64();
        best = match (best, objective) {
            (Some((l, b)), Some(o)) if l == level => Some((l, b.min(o))),
            (Some((l, b)), None) if l == level => Some((l, b)),
            (_, Some(o)) => Some((level, o)),
            (_, None) => None,
        };
        assert_eq!(t["best so far"].as_f64(), best.as_ref().map(|b| b.1), "trial {t}");
    }

    // The pages' numbers are the JSON's.
    let index = get(addr, "/");
    assert_eq!(index.status, 200);
    assert_eq!(index.header("content-type"), Some("text/html; charset=utf-8"));
    assert!(index.body.contains("<a href=\"/experiment/quickstart\">quickstart</a>"), "{}", index.body);
    same_cells(&index.body, "runs", &query_json(&dir.0, &["runs"]));
    let provenance: Vec<serde_json::Value> = serde_json::from_str(&get(addr, "/api/provenance").body).unwrap();
    let recorded: Vec<serde_json::Value> =
        serde_json::from_str(&query_json(&dir.0, &["sql", "SELECT id, host, moldy_version FROM runs"])).unwrap();
    assert_eq!(provenance.len(), recorded.len());
    for (p, r) in provenance.iter().zip(&recorded) {
        assert_eq!((&p["run"], &p["host"], &p["moldy"]), (&r["id"], &r["host"], &r["moldy_version"]));
    }
    same_cells(&index.body, "provenance", &get(addr, "/api/provenance").body);
    let page = get(addr, "/experiment/quickstart");
    assert_eq!(page.status, 200, "{}", page.body);
    for id in ["iae", "compare", "models", "tuning", "status"] {
        same_cells(&page.body, id, &query_json(&dir.0, &[id, "--experiment", "quickstart"]));
    }
    same_cells(&page.body, "trials", &get(addr, "/api/trials?experiment=quickstart").body);
    // The study ran no live trial: the section is there, empty, and its endpoint an empty array.
    assert_eq!(get(addr, "/api/live?experiment=quickstart").body, "[]\n");
    assert!(page.body.contains("<table id=\"live\">"));
    assert!(page.body.contains("<script src=\"/assets/refresh.js\"></script>"));
    let script = get(addr, "/assets/refresh.js");
    assert_eq!((script.status, script.header("content-type")), (200, Some("text/javascript; charset=utf-8")));
    assert!(script.body.contains("/api/version"));

    // The figures are the ones the run drew, byte for byte, and drawing them leaves nothing in the temporary
    // directory (they are drawn in memory).
    let drawn: Vec<_> = std::fs::read_dir(results.join("figures/quickstart"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "svg"))
        .collect();
    assert!(!drawn.is_empty());
    for file in &drawn {
        let name = file.file_name().unwrap().to_string_lossy().into_owned();
        let svg = get(addr, &format!("/figure/quickstart/{name}"));
        assert_eq!((svg.status, svg.header("content-type")), (200, Some("image/svg+xml")), "{name}: {}", svg.body);
        assert!(svg.body == std::fs::read_to_string(file).unwrap(), "{name} differs from the run's");
    }
    let all = get(addr, "/experiment/quickstart/figures");
    assert_eq!(all.status, 200);
    // The page draws every kind `moldy figures` draws (the spec's `figures:` chose some of them for the run).
    assert!(all.body.matches("<div class=\"figure\"").count() >= drawn.len(), "{}", all.body);
    for file in &drawn {
        let svg = std::fs::read_to_string(file).unwrap();
        assert!(all.body.contains(&svg), "{} is not inline as the run drew it", file.display());
    }
    let scratch = format!("moldy-serve-{}-", server.0.id());
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with(&scratch))
        .collect();
    assert!(left.is_empty(), "scratch directories left: {left:?}");

    // Bad targets answer 404 or 400 with a sentence, and the server goes on.
    for (target, status, says) in [
        ("/nope", 404, "no page at /nope"),
        ("/experiment/nope", 404, "nope"),
        ("/api/iae?experiment=nope", 404, "nope"),
        ("/api/trials?experiment=nope", 404, "nope"),
        ("/api/nope", 404, "no endpoint /api/nope"),
        ("/figure/quickstart/heatmap.svg", 404, "no figure `heatmap.svg`"),
        ("/api/iae?experimnt=quickstart", 400, "unknown parameter `experimnt`"),
        ("/api/compare?experiment=quickstart&alpha=7", 400, "alpha=7"),
        ("/api/compare?experiment=quickstart&reference=nothing", 400, "nothing"),
        ("/experiment/%zz", 400, "two hex digits"),
    ] {
        let answer = get(addr, target);
        assert_eq!(answer.status, status, "{target}: {}", answer.body);
        assert!(answer.body.contains(says), "{target}: {}", answer.body);
    }
    let post = exchange(addr, "POST /api/iae HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\nConnection: close\r\n\r\n");
    assert_eq!(parse_answer(&post).map(|a| a.status), Some(405));
    // What is not HTTP is dropped; the next request is answered.
    let _ = exchange(addr, "\x00\x01 garbage\r\n\r\n");
    assert_eq!(get(addr, "/api/version").status, 200);

    // Nothing in the results directory changed while it served.
    let after: Vec<_> =
        Scratch::files_under(&results).into_iter().map(|p| (p.clone(), std::fs::read(&p).unwrap())).collect();
    assert!(after == before, "moldy serve changed the results directory: {:?}", Scratch::files_under(&results));

    // A second run, of another experiment into the same database, changes the refresh token and the index.
    let version = |a: &Answer| serde_json::from_str::<serde_json::Value>(&a.body).unwrap()["version"].clone();
    let first = version(&get(addr, "/api/version"));
    assert!(first.as_str().is_some_and(|v| !v.is_empty()), "{first}");
    assert!(index.body.contains(&format!("data-version=\"{}\"", first.as_str().unwrap())), "the page's token");
    let second = moldy_within(&dir.0, &tiny_study(&["--set", "name=quick_two"]), &[], Duration::from_secs(600));
    assert_eq!(second.code, 0, "{}\n{}", second.stdout, second.stderr);
    let now = version(&get(addr, "/api/version"));
    assert_ne!(now, first, "the token did not change after a run");
    assert!(get(addr, "/").body.contains("/experiment/quick_two"));
    assert_eq!(get(addr, "/api/iae").body, query_json(&dir.0, &["iae"]), "the latest experiment is the new one");

    // A `moldy` with no moldy-dashboard beside it serves the same answers from its own process, libtorch and all.
    let alone = dir.0.join("alone");
    std::fs::create_dir(&alone).unwrap();
    let copy = alone.join("moldy");
    if std::fs::hard_link(env!("CARGO_BIN_EXE_moldy"), &copy).is_err() {
        std::fs::copy(env!("CARGO_BIN_EXE_moldy"), &copy).unwrap();
    }
    let mut command = std::process::Command::new(&copy);
    command.current_dir(&dir.0).env_remove("LD_LIBRARY_PATH");
    let (lone, lone_addr) = start_serve_by(command, &["--results", "out"]);
    assert_eq!(program_of(lone.0.id()), ("moldy".to_string(), true), "the lone moldy serving");
    assert_eq!(get(lone_addr, "/api/iae").body, query_json(&dir.0, &["iae"]), "the lone moldy's /api/iae");
    drop(lone);

    // SIGTERM stops it cleanly.
    send_signal(server.0.id(), "TERM");
    let deadline = Instant::now() + Duration::from_secs(20);
    let code = server.wait_for(deadline - Instant::now());
    assert_eq!(code, Some(0), "moldy serve did not stop on SIGTERM");
}

/// The file name of process `pid`'s program, and whether it maps libtorch (Linux's /proc).
fn program_of(pid: u32) -> (String, bool) {
    let exe = std::fs::read_link(format!("/proc/{pid}/exe")).expect("/proc/PID/exe");
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).expect("/proc/PID/maps");
    (exe.file_name().unwrap().to_string_lossy().into_owned(), maps.contains("libtorch_cpu"))
}

#[test]
fn a_file_that_is_not_a_moldy_database_is_refused_before_serving() {
    let dir = Scratch::new();
    dir.write("notes.sqlite", "not a database\n");
    dir.write("results/moldy.sqlite", "");
    let before = dir.snapshot();
    for args in [
        vec!["serve", "--db", "notes.sqlite", "--bind", "127.0.0.1:0"],
        vec!["serve", "--results", "results", "--bind", "127.0.0.1:0"],
        vec!["serve", "--results", "nowhere", "--bind", "127.0.0.1:0"],
    ] {
        let run = moldy_within(&dir.0, &args, &[], Duration::from_secs(60));
        assert_eq!(run.code, 2, "{args:?}: {}\n{}", run.stdout, run.stderr);
        assert!(!run.stdout.contains("serving"), "{args:?}: {}", run.stdout);
        assert!(run.stderr.starts_with("error: ") && run.stderr.contains(".sqlite"), "{args:?}: {}", run.stderr);
    }
    assert!(dir.snapshot() == before, "a refused database must leave the directory as it was: {:?}", dir.files());
}
