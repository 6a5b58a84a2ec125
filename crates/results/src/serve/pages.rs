//! The HTML pages, rendered on the server from the same tables `moldy query` prints: the page is whole without
//! JavaScript, and the embedded script only reloads it when `/api/version` changes. Every number cell carries its
//! full value in `data-value` (what `--format json` writes), and shows the text table's rounding.

use std::fmt::Write as _;

use super::api;
use super::error::PageError;
use super::figures::draw;
use super::parallel::each_with_reader;
use super::routes::Api;
use crate::figures::FigureKind;
use crate::store::{Cell, ReportTable, Store};
use crate::util::numbers::shortest;

/// `/`: the experiments, each linking to its page, and every run.
pub(super) fn index(store: &Store, version: &str) -> Result<String, PageError> {
    let experiments = api::table(store, &Api::Experiments)?;
    let runs = api::table(store, &Api::Runs { experiment: None })?;
    let mut body = String::from("<h2>Experiments</h2>\n");
    body += &table_html("experiments", &experiments, Some(experiment_link));
    body += "<h2>Runs</h2>\n";
    body += &table_html("runs", &runs, None);
    body += "<h2>Where each run ran</h2>\n";
    body += &table_html("provenance", &api::table(store, &Api::Provenance)?, None);
    Ok(page(store, version, "moldy results", &body))
}

/// `/experiment/NAME`: its runs, jobs, IAE table with intervals, the rank tests, models, tuning and figures. A
/// section whose data is not there yet (no control trial to compare) says why instead.
pub(super) fn experiment(store: &Store, version: &str, name: &str) -> Result<String, PageError> {
    // Refuses an experiment that is not recorded, before anything else is asked.
    let runs = store.runs(Some(name))?;
    let experiment = Some(name.to_string());
    let mut body = String::new();
    let sections: [(&str, &str, Api); 7] = [
        ("iae", "Closed-loop IAE", Api::Iae { experiment: experiment.clone() }),
        (
            "compare",
            "Which configurations differ",
            Api::Compare {
                experiment: experiment.clone(),
                reference: None,
                alpha: 0.05,
                paired: false,
                all_pairs: false,
            },
        ),
        ("models", "Models", Api::Models { experiment: experiment.clone() }),
        ("tuning", "Tuning: the best trials", Api::Tuning { experiment: experiment.clone() }),
        ("trials", "Tuning: every trial", Api::Trials { experiment: experiment.clone() }),
        ("live", "Live trials", Api::Live { experiment: experiment.clone() }),
        ("status", "Jobs", Api::Status { experiment: experiment.clone() }),
    ];
    // The sections side by side: the IAE table and the rank tests each bootstrap their intervals.
    let tables = each_with_reader(store, &sections, |reader, (_, _, query)| api::table(reader, query));
    for ((id, heading, _), table) in sections.iter().zip(tables) {
        let _ = writeln!(body, "<h2>{heading}</h2>");
        match table {
            Ok(table) => body += &table_html(id, &table, None),
            Err(e) if e.is_bad_input() => {
                let _ = writeln!(body, "<p class=\"note\" id=\"{id}-note\">{}</p>", escape(&crate::util::chain(&e)));
            }
            Err(e) => return Err(e),
        }
    }
    body += "<h2>Runs</h2>\n";
    body += &table_html("runs", &runs, None);
    body += "<h2>Figures</h2>\n<ul>\n";
    let _ = writeln!(body, "<li><a href=\"/experiment/{}/figures\">all figures on one page</a></li>", escape(name));
    for kind in FigureKind::ALL {
        let _ = writeln!(body, "<li><a href=\"/figure/{0}/{1}.svg\">{1}</a></li>", escape(name), kind.name());
    }
    body += "</ul>\n";
    Ok(page(store, version, &format!("experiment {name}"), &body))
}

/// `/experiment/NAME/figures`: every figure drawn now, inline, and what was left out.
pub(super) fn figures(store: &Store, version: &str, name: &str) -> Result<String, PageError> {
    let drawn = draw(store, name, &FigureKind::ALL)?;
    let mut body = format!("<p><a href=\"/experiment/{0}\">back to {0}</a></p>\n", escape(name));
    for (kind, svg) in &drawn.svgs {
        let _ = writeln!(body, "<h2>{0}</h2>\n<div class=\"figure\" id=\"figure-{0}\">{svg}</div>", kind.name());
    }
    for kind in &drawn.skipped {
        let _ = writeln!(body, "<h2>{}</h2>\n<p class=\"note\">not drawn: its data is not recorded</p>", kind.name());
    }
    if !drawn.notes.is_empty() {
        body += "<h2>Notes</h2>\n<ul>\n";
        for note in &drawn.notes {
            let _ = writeln!(body, "<li>{}: {}</li>", note.figure, escape(&note.message));
        }
        body += "</ul>\n";
    }
    Ok(page(store, version, &format!("figures of {name}"), &body))
}

/// A whole page: its title, `body`, and `version`, the database's token its answer is kept under, for the refresh
/// script.
fn page(store: &Store, version: &str, title: &str, body: &str) -> String {
    let db = store.file().display().to_string();
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n<title>{title}</title>\n\
         <link rel=\"stylesheet\" href=\"/assets/dashboard.css\">\n\
         <link rel=\"icon\" href=\"/assets/favicon.svg\" type=\"image/svg+xml\">\n</head>\n<body data-version=\"{version}\">\n\
         <nav><a href=\"/\">experiments</a> · <a href=\"/api/experiments\">JSON</a></nav>\n<h1>{title}</h1>\n\
         {body}<footer>moldy serve, read-only, over {db}; the page reloads when a run writes.</footer>\n\
         <script src=\"/assets/refresh.js\"></script>\n</body>\n</html>\n",
        title = escape(title),
        version = escape(version),
        db = escape(&db),
    )
}

/// The link of an experiment's name to its page.
fn experiment_link(name: &str) -> String {
    format!("/experiment/{}", escape(name))
}

/// `table` as an HTML table with id `id`; `link` makes the first column's cells links.
fn table_html(id: &str, table: &ReportTable, link: Option<fn(&str) -> String>) -> String {
    // Wide tables (a trial's parameters) scroll in their own box; the page itself never scrolls sideways.
    let mut out =
        format!("<div class=\"table\">\n<table id=\"{id}\">\n<caption>{}</caption>\n<thead><tr>", escape(&table.title));
    for h in &table.headers {
        let _ = write!(out, "<th>{}</th>", escape(h));
    }
    out += "</tr></thead>\n<tbody>\n";
    for row in &table.rows {
        out += "<tr>";
        for (c, cell) in row.iter().enumerate() {
            let shown = escape(&cell.display());
            let shown = match (c, link, cell) {
                (0, Some(link), Cell::Text(t)) => format!("<a href=\"{}\">{shown}</a>", link(t)),
                _ => shown,
            };
            match value(cell) {
                None => out += "<td class=\"none\">none</td>",
                Some(v) => {
                    let class = if cell.is_number() { " class=\"n\"" } else { "" };
                    let _ = write!(out, "<td{class} data-value=\"{}\">{shown}</td>", escape(&v));
                }
            }
        }
        out += "</tr>\n";
    }
    out += "</tbody>\n</table>\n</div>\n";
    if table.rows.is_empty() {
        let _ = writeln!(out, "<p class=\"note\">nothing recorded yet</p>");
    }
    out
}

/// A cell's full value, as JSON carries it (`None` where JSON writes `null`).
fn value(cell: &Cell) -> Option<String> {
    match cell {
        Cell::Null => None,
        Cell::Float(v, _) if !v.is_finite() => None,
        Cell::Text(s) => Some(s.clone()),
        Cell::Int(v) => Some(v.to_string()),
        Cell::Float(v, _) => Some(shortest(*v)),
    }
}

/// `text` safe inside HTML text and double-quoted attributes.
pub(super) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out += "&amp;",
            '<' => out += "&lt;",
            '>' => out += "&gt;",
            '"' => out += "&quot;",
            '\'' => out += "&#39;",
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::Digits;

    #[test]
    fn cells_show_the_text_tables_rounding_and_carry_their_full_value() {
        let mut table = ReportTable::new("T <1>", &["name", "n", "iae", "loss", "none"]);
        table.push(vec![
            Cell::text("a&b"),
            Cell::Int(-3),
            Cell::Float(0.123456789, Digits::Decimals(3)),
            Cell::Float(f64::INFINITY, Digits::Shortest),
            Cell::Null,
        ]);
        let html = table_html("t", &table, Some(experiment_link));
        assert!(html.contains("<caption>T &lt;1&gt;</caption>"), "{html}");
        assert!(html.contains("<td data-value=\"a&amp;b\"><a href=\"/experiment/a&amp;b\">a&amp;b</a></td>"), "{html}");
        assert!(html.contains("<td class=\"n\" data-value=\"-3\">-3</td>"), "{html}");
        assert!(html.contains("<td class=\"n\" data-value=\"0.123456789\">0.123</td>"), "{html}");
        // JSON writes null for a float that is not finite; the page says none.
        assert_eq!(html.matches("<td class=\"none\">none</td>").count(), 2, "{html}");
        assert!(!html.contains("nothing recorded yet"));
        let empty = ReportTable::new("E", &["x"]);
        assert!(table_html("e", &empty, None).contains("nothing recorded yet"));
    }

    #[test]
    fn escaping_covers_text_and_attributes() {
        assert_eq!(escape(r#"<a href="x">'&'</a>"#), "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;");
        assert_eq!(escape("plain é"), "plain é");
    }
}
