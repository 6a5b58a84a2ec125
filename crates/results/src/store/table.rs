//! `ReportTable`: what every `moldy query` returns, a titled table of typed cells, and its three renderings: an
//! aligned text table, RFC 4180 CSV, and JSON (an array of objects).
//!
//! The text table is laid out for where it goes ([`Width`]). On a terminal it fits the terminal's width: text
//! columns narrow, widest first, and their cells wrap only at the spaces between words; only when a column cannot
//! hold its longest word does that word end in `…`. Piped or redirected, it never wraps or abbreviates: every cell is
//! whole on one line and the rows are as wide as they need, so `grep`, `awk` and `cut` see every value as it is in
//! the database (a line break inside a text cell reads as a space). A cell with no value reads `none`, and a float
//! that is not a number reads as words too, never `NaN`.
//!
//! Display precision applies to the text table only; CSV and JSON carry every float in full (shortest round-trip
//! form), because they are read by programs.

use crate::util::numbers::{shortest, significant};
use std::fmt::Write as _;
use std::str::FromStr;

/// How a float is shown in the text table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Digits {
    /// This many digits after the point.
    Decimals(u8),
    /// This many significant digits (scientific notation for very small or large values).
    Significant(u8),
    /// The shortest text that reads back as the same number.
    Shortest,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Cell {
    Null,
    Text(String),
    Int(i64),
    Float(f64, Digits),
}

impl Cell {
    pub fn text(s: impl Into<String>) -> Cell {
        Cell::Text(s.into())
    }

    pub fn opt_text(s: Option<impl Into<String>>) -> Cell {
        s.map_or(Cell::Null, |s| Cell::Text(s.into()))
    }

    pub fn opt_int(v: Option<i64>) -> Cell {
        v.map_or(Cell::Null, Cell::Int)
    }

    /// A float, or `Null` when absent or not a number (SQLite stores NaN as NULL anyway).
    pub fn float(v: Option<f64>, precision: Digits) -> Cell {
        match v {
            Some(v) if !v.is_nan() => Cell::Float(v, precision),
            _ => Cell::Null,
        }
    }

    /// An integer or a float (the columns a text table right-aligns).
    pub fn is_number(&self) -> bool {
        matches!(self, Cell::Int(_) | Cell::Float(..))
    }

    /// As the text table shows it: every value in words or digits, never `NaN` or `inf`.
    pub fn display(&self) -> String {
        match self {
            Cell::Null => NO_VALUE.to_string(),
            Cell::Float(v, _) if v.is_nan() => NO_VALUE.to_string(),
            Cell::Float(v, _) if v.is_infinite() => (if *v > 0.0 { "infinite" } else { "-infinite" }).to_string(),
            Cell::Text(s) => s.clone(),
            Cell::Int(v) => v.to_string(),
            Cell::Float(v, Digits::Decimals(d)) => format!("{v:.*}", usize::from(*d)),
            Cell::Float(v, Digits::Significant(d)) => significant(*v, *d),
            Cell::Float(v, Digits::Shortest) => shortest(*v),
        }
    }
}

/// The three renderings `moldy query --format` offers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Table,
    Csv,
    Json,
}

impl FromStr for Format {
    type Err = String;

    fn from_str(s: &str) -> Result<Format, String> {
        match s {
            "table" => Ok(Format::Table),
            "csv" => Ok(Format::Csv),
            "json" => Ok(Format::Json),
            _ => Err(format!("unknown format `{s}` (expected table, csv or json)")),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct ReportTable {
    pub title: String,
    pub headers: Vec<String>,
    /// Each row has one cell per header.
    pub rows: Vec<Vec<Cell>>,
}

/// What a cell with no value reads in the text table (CSV leaves the field empty, JSON writes `null`).
pub const NO_VALUE: &str = "none";

/// How wide the text table may be, which decides whether its cells may wrap.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Width {
    /// A terminal this many columns wide: the table fits it, text cells wrapping at the spaces between words.
    Fit(usize),
    /// Piped or redirected: no limit, every cell whole on one line.
    Unbounded,
}

impl Width {
    /// Standard output's: its terminal's width (80 when the terminal does not say), or unbounded when it is not a
    /// terminal.
    pub fn of_stdout() -> Width {
        use std::io::IsTerminal as _;
        if !std::io::stdout().is_terminal() {
            return Width::Unbounded;
        }
        Width::Fit(console::Term::stdout().size_checked().map_or(80, |(_, columns)| usize::from(columns)))
    }
}

/// Columns of the text table are separated by this much space.
const GAP: usize = 2;
/// A text column too narrow for its longest word is never made narrower than this (or its natural width, if
/// smaller); its longer words end in `…`.
const MIN_TEXT_WIDTH: usize = 8;
/// A cell that would wrap onto more lines than this is cut, ending in `…`.
const MAX_LINES: usize = 4;

impl ReportTable {
    pub fn new(title: impl Into<String>, headers: &[&str]) -> ReportTable {
        ReportTable { title: title.into(), headers: headers.iter().map(|h| h.to_string()).collect(), rows: vec![] }
    }

    pub fn push(&mut self, row: Vec<Cell>) {
        debug_assert_eq!(row.len(), self.headers.len(), "a row of `{}` has the wrong number of cells", self.title);
        self.rows.push(row);
    }

    /// Renders in `format` for standard output: the text table fits a terminal, and is whole when piped.
    pub fn render(&self, format: Format) -> String {
        match format {
            Format::Table => self.to_text_in(Width::of_stdout()),
            Format::Csv => self.to_csv(),
            Format::Json => self.to_json(),
        }
    }

    /// The text table fitted to a terminal `width` columns wide.
    pub fn to_text(&self, width: usize) -> String {
        self.to_text_in(Width::Fit(width))
    }

    /// The title, then the table: numbers right-aligned and never broken, text left-aligned. Within `Fit(width)`,
    /// when the table is too wide its text columns narrow (widest first) down to their longest word, wrapping at
    /// spaces, and only then further, abbreviating the words that do not fit; `Unbounded`, every cell is on one line.
    pub fn to_text_in(&self, width: Width) -> String {
        let whole = width == Width::Unbounded;
        // Piped, a row is one line, so a line break inside a cell reads as a space.
        let shown = |s: String| if whole { s.replace('\n', " ") } else { s };
        let headers: Vec<String> = self.headers.iter().cloned().map(shown).collect();
        let cells: Vec<Vec<String>> =
            self.rows.iter().map(|row| row.iter().map(|c| shown(c.display())).collect()).collect();
        let numeric: Vec<bool> = (0..self.headers.len())
            .map(|c| {
                let mut column = self.rows.iter().map(|row| &row[c]).filter(|cell| **cell != Cell::Null);
                let first = column.next();
                first.is_some_and(Cell::is_number) && column.all(Cell::is_number)
            })
            .collect();
        let longest = |c: usize, pieces: fn(&str) -> Vec<&str>| {
            let texts = std::iter::once(&headers[c]).chain(cells.iter().map(|row| &row[c]));
            texts.flat_map(|s| pieces(s)).map(|p| p.chars().count()).max().unwrap_or(0)
        };
        let natural: Vec<usize> = (0..headers.len()).map(|c| longest(c, |s| s.lines().collect())).collect();
        let widths = match width {
            Width::Unbounded => natural,
            Width::Fit(width) => {
                let words: Vec<usize> =
                    (0..headers.len()).map(|c| longest(c, |s| s.split([' ', '\n']).collect())).collect();
                fit(&natural, &words, &numeric, width)
            }
        };

        let mut out = String::new();
        if !self.title.is_empty() {
            let title = match width {
                Width::Fit(width) => wrap(&self.title, width.max(MIN_TEXT_WIDTH), usize::MAX),
                Width::Unbounded => self.title.lines().map(str::to_string).collect(),
            };
            for line in title {
                out.push_str(&line);
                out.push('\n');
            }
        }
        let emit = |texts: &[String], out: &mut String| {
            let wrapped: Vec<Vec<String>> = texts
                .iter()
                .zip(&widths)
                .map(|(text, &w)| if whole { vec![text.clone()] } else { wrap(text, w, MAX_LINES) })
                .collect();
            let height = wrapped.iter().map(Vec::len).max().unwrap_or(1);
            for i in 0..height {
                let mut line = String::new();
                for (c, lines) in wrapped.iter().enumerate() {
                    let piece = lines.get(i).map_or("", String::as_str);
                    if c > 0 {
                        line.push_str(&" ".repeat(GAP));
                    }
                    let pad = " ".repeat(widths[c].saturating_sub(piece.chars().count()));
                    if numeric[c] {
                        line.push_str(&pad);
                        line.push_str(piece);
                    } else {
                        line.push_str(piece);
                        line.push_str(&pad);
                    }
                }
                out.push_str(line.trim_end());
                out.push('\n');
            }
        };
        emit(&headers, &mut out);
        let rule: Vec<String> = widths.iter().map(|&w| "-".repeat(w)).collect();
        out.push_str(&rule.join(&" ".repeat(GAP)));
        out.push('\n');
        for row in &cells {
            emit(row, &mut out);
        }
        if self.rows.is_empty() {
            out.push_str("(no rows)\n");
        }
        out
    }

    /// RFC 4180: a header record, then one record per row, CRLF line ends; fields holding a comma, quote, CR or LF
    /// are quoted with quotes doubled. Null is an empty field.
    pub fn to_csv(&self) -> String {
        let mut out = String::new();
        let mut record = |fields: &mut dyn Iterator<Item = String>| {
            let fields: Vec<String> = fields.map(|f| csv_field(&f)).collect();
            out.push_str(&fields.join(","));
            out.push_str("\r\n");
        };
        record(&mut self.headers.iter().cloned());
        for row in &self.rows {
            record(&mut row.iter().map(plain));
        }
        out
    }

    /// An array with one object per row, keys in column order; floats that are not finite become `null`.
    pub fn to_json(&self) -> String {
        if self.rows.is_empty() {
            return "[]\n".to_string();
        }
        let mut out = String::from("[\n");
        for (r, row) in self.rows.iter().enumerate() {
            out.push_str("  {");
            for (c, (header, cell)) in self.headers.iter().zip(row).enumerate() {
                if c > 0 {
                    out.push_str(", ");
                }
                let value = match cell {
                    Cell::Null => serde_json::Value::Null,
                    Cell::Text(s) => serde_json::Value::from(s.as_str()),
                    Cell::Int(v) => serde_json::Value::from(*v),
                    Cell::Float(v, _) => serde_json::Number::from_f64(*v).map_or(serde_json::Value::Null, Into::into),
                };
                let _ = write!(out, "{}: {value}", serde_json::Value::from(header.as_str()));
            }
            out.push_str(if r + 1 < self.rows.len() { "},\n" } else { "}\n" });
        }
        out.push_str("]\n");
        out
    }
}

/// A cell for CSV: full precision, nothing for null.
fn plain(cell: &Cell) -> String {
    match cell {
        Cell::Null => String::new(),
        Cell::Text(s) => s.clone(),
        Cell::Int(v) => v.to_string(),
        Cell::Float(v, _) => shortest(*v),
    }
}

fn csv_field(field: &str) -> String {
    if field.contains([',', '"', '\r', '\n']) {
        format!("\"{}\"", field.replace('"', "\"\""))
    } else {
        field.to_string()
    }
}

/// The column widths that fit `width`: each text column narrows, widest first, down to its longest word (`words`) but
/// not below `MIN_TEXT_WIDTH`, and only if the table is still too wide on down to `MIN_TEXT_WIDTH` whatever its words;
/// numbers keep their natural width.
fn fit(natural: &[usize], words: &[usize], numeric: &[bool], width: usize) -> Vec<usize> {
    let mut widths = natural.to_vec();
    let mut total: usize = widths.iter().sum::<usize>() + GAP * widths.len().saturating_sub(1);
    // A column already narrow is not wrapped to save a character or two: that splits short phrases (`n < 2`).
    let abbreviated: Vec<usize> = natural.iter().map(|&n| n.min(MIN_TEXT_WIDTH)).collect();
    let wrapped: Vec<usize> = words.iter().zip(&abbreviated).map(|(&w, &a)| w.max(a)).collect();
    for floor in [&wrapped, &abbreviated] {
        while total > width {
            let shrinkable = (0..widths.len())
                .filter(|&c| !numeric[c] && widths[c] > floor[c].min(natural[c]))
                .max_by_key(|&c| (widths[c], std::cmp::Reverse(c)));
            let Some(c) = shrinkable else { break };
            widths[c] -= 1;
            total -= 1;
        }
    }
    widths
}

/// Splits `text` into lines of at most `width` characters, breaking only at spaces; a word longer than `width` keeps
/// its first `width - 1` characters and ends in `…`, and so does the last line kept when there would be more than
/// `max_lines`.
fn wrap(text: &str, width: usize, max_lines: usize) -> Vec<String> {
    let width = width.max(1);
    let mut lines: Vec<String> = vec![];
    for source in text.split('\n') {
        if source.chars().count() <= width {
            lines.push(source.to_string());
            continue;
        }
        let mut line = String::new();
        for word in source.split(' ').filter(|w| !w.is_empty()) {
            let word = abbreviate(word, width);
            let (used, more) = (line.chars().count(), word.chars().count());
            if line.is_empty() {
                line = word;
            } else if used + 1 + more <= width {
                line.push(' ');
                line.push_str(&word);
            } else {
                lines.push(std::mem::replace(&mut line, word));
            }
        }
        lines.push(line);
    }
    if lines.len() > max_lines {
        lines.truncate(max_lines);
        let last = &mut lines[max_lines - 1];
        *last = if last.chars().count() + 2 <= width {
            format!("{last} …")
        } else {
            abbreviate(&format!("{last}…"), width)
        };
    }
    lines
}

/// `word` if it fits `width` characters, else its first `width - 1` and `…`.
fn abbreviate(word: &str, width: usize) -> String {
    if word.chars().count() <= width {
        word.to_string()
    } else {
        let kept: String = word.chars().take(width.saturating_sub(1)).collect();
        format!("{kept}…")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An independent RFC 4180 reader, to check that what `to_csv` writes reads back.
    fn parse_csv(text: &str) -> Vec<Vec<String>> {
        let mut records = vec![];
        let mut record = vec![];
        let mut field = String::new();
        let mut chars = text.chars().peekable();
        let mut quoted = false;
        while let Some(c) = chars.next() {
            match (quoted, c) {
                (true, '"') if chars.peek() == Some(&'"') => {
                    chars.next();
                    field.push('"');
                }
                (true, '"') => quoted = false,
                (true, c) => field.push(c),
                (false, '"') if field.is_empty() => quoted = true,
                (false, ',') => record.push(std::mem::take(&mut field)),
                (false, '\r') if chars.peek() == Some(&'\n') => {
                    chars.next();
                    record.push(std::mem::take(&mut field));
                    records.push(std::mem::take(&mut record));
                }
                (false, c) => field.push(c),
            }
        }
        assert!(!quoted && field.is_empty() && record.is_empty(), "unterminated CSV: {text:?}");
        records
    }

    fn sample() -> ReportTable {
        let mut t = ReportTable::new("Sample", &["name", "n", "value"]);
        t.push(vec![Cell::text("plain"), Cell::Int(3), Cell::Float(2.0 / 3.0, Digits::Decimals(3))]);
        t.push(vec![Cell::text("a, \"quoted\"\nthing"), Cell::Null, Cell::Float(1e-9, Digits::Significant(3))]);
        t.push(vec![Cell::text(""), Cell::Int(-7), Cell::Null]);
        t
    }

    #[test]
    fn csv_quotes_commas_quotes_and_newlines_and_reads_back() {
        let t = sample();
        let csv = t.to_csv();
        assert!(csv.contains("\"a, \"\"quoted\"\"\nthing\""), "{csv}");
        let records = parse_csv(&csv);
        assert_eq!(records[0], ["name", "n", "value"]);
        assert_eq!(records[1], ["plain", "3", &(2.0f64 / 3.0).to_string()]);
        assert_eq!(records[2], ["a, \"quoted\"\nthing", "", "1e-9"]);
        assert_eq!(records[3], ["", "-7", ""]);
        assert_eq!(records.len(), 4);
        // Full precision, not the display's three decimals.
        assert_eq!(records[1][2].parse::<f64>().unwrap(), 2.0 / 3.0);
    }

    #[test]
    fn json_is_an_array_of_objects_in_column_order() {
        let json = sample().to_json();
        let parsed: serde_json::Value = serde_json::from_str(&json).unwrap();
        let rows = parsed.as_array().unwrap();
        assert_eq!(rows.len(), 3);
        assert_eq!(rows[0]["name"], "plain");
        assert_eq!(rows[0]["n"], 3);
        assert_eq!(rows[0]["value"].as_f64().unwrap(), 2.0 / 3.0);
        assert_eq!(rows[1]["n"], serde_json::Value::Null);
        assert_eq!(rows[1]["name"], "a, \"quoted\"\nthing");
        assert!(json.find("\"name\"").unwrap() < json.find("\"value\"").unwrap());
        assert_eq!(ReportTable::new("t", &["a"]).to_json(), "[]\n");
        let mut inf = ReportTable::new("t", &["x"]);
        inf.push(vec![Cell::Float(f64::INFINITY, Digits::Shortest)]);
        assert_eq!(serde_json::from_str::<serde_json::Value>(&inf.to_json()).unwrap()[0]["x"], serde_json::Value::Null);
    }

    #[test]
    fn the_text_table_aligns_and_formats_numbers() {
        let text = sample().to_text(80);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "Sample");
        assert_eq!(lines[1], "name            n    value");
        assert_eq!(lines[2], "-----------  ----  -------");
        assert_eq!(lines[3], "plain           3    0.667");
        assert_eq!(lines[4], "a, \"quoted\"  none  1.00e-9");
        assert_eq!(lines[5], "thing");
        assert_eq!(lines[6], "               -7     none");
        assert_eq!(lines.len(), 7);
        assert_eq!(ReportTable::new("", &["a"]).to_text(80), "a\n-\n(no rows)\n");
    }

    /// Cells like those of `moldy query iae`, `models` and `runs` that the old 80-column wrap broke mid-word.
    fn wide() -> ReportTable {
        let mut t = ReportTable::new(
            "IAE per configuration, with 95 % intervals",
            &["configuration", "experiment", "started", "cpu", "IAE"],
        );
        for (configuration, iae) in [("loss=smooth_l1 nempc/uniform", 0.125), ("loss=mse nempc/tuned", 1.5)] {
            t.push(vec![
                Cell::text(configuration),
                Cell::text("experiment_loss_study_paper"),
                Cell::text("2026-12-23 13:56"),
                Cell::text("AMD EPYC 7B13 (avx2+fma)"),
                Cell::Float(iae, Digits::Significant(3)),
            ]);
        }
        t
    }

    #[test]
    fn piped_every_cell_is_whole_on_its_row_line() {
        let t = wide();
        let text = t.to_text_in(Width::Unbounded);
        let lines: Vec<&str> = text.lines().collect();
        // Title, headers, rule, then exactly one line per row: nothing wrapped.
        assert_eq!(lines.len(), 3 + t.rows.len(), "{text}");
        assert_eq!(lines[0], t.title);
        assert!(lines.iter().any(|l| l.chars().count() > 80), "rows as wide as they need:\n{text}");
        for (row, line) in t.rows.iter().zip(&lines[3..]) {
            for cell in row {
                assert!(line.contains(&cell.display()), "{:?} broken in {line:?}", cell.display());
            }
        }
        // The rule's runs of `-` mark each column; each header sits whole in its own.
        let spans: Vec<(usize, usize)> = runs_of_dashes(lines[2]);
        assert_eq!(spans.len(), t.headers.len());
        for (header, &(a, b)) in t.headers.iter().zip(&spans) {
            let piece: String = lines[1].chars().skip(a).take(b - a).collect();
            assert_eq!(piece.trim(), header);
        }
        // A line break in a cell reads as a space, so the row stays one line.
        let mut broken = ReportTable::new("", &["why"]);
        broken.push(vec![Cell::text("first\nsecond")]);
        assert_eq!(broken.to_text_in(Width::Unbounded), "why\n------------\nfirst second\n");
    }

    /// The `[start, end)` character ranges of the runs of `-` in a rule line.
    fn runs_of_dashes(rule: &str) -> Vec<(usize, usize)> {
        let mut spans = vec![];
        let mut start = None;
        for (i, ch) in rule.chars().chain(std::iter::once(' ')).enumerate() {
            match (ch, start) {
                ('-', None) => start = Some(i),
                (' ', Some(a)) => {
                    spans.push((a, i));
                    start = None;
                }
                _ => {}
            }
        }
        spans
    }

    #[test]
    fn on_a_terminal_the_table_fits_and_wraps_only_between_words() {
        let t = wide();
        for width in [100, 80, 74] {
            let text = t.to_text(width);
            for line in text.lines() {
                assert!(line.chars().count() <= width, "wider than {width}: {line:?}\n{text}");
            }
            assert!(!text.contains('…'), "every word fits at {width}:\n{text}");
            // Every word of every cell is a whole word of the output.
            let words: std::collections::HashSet<&str> = text.split_whitespace().collect();
            for cell in t.rows.iter().flatten() {
                for word in cell.display().split_whitespace() {
                    assert!(words.contains(word), "`{word}` broken at width {width}:\n{text}");
                }
            }
        }
    }

    #[test]
    fn a_terminal_too_narrow_for_a_word_abbreviates_it_with_an_ellipsis() {
        let text = wide().to_text(50);
        for line in text.lines() {
            assert!(line.chars().count() <= 50, "{line:?}\n{text}");
        }
        // The longest words no longer fit: each kept piece is a word's start, marked as cut.
        let cut: Vec<&str> = text.split_whitespace().filter(|w| w.ends_with('…')).collect();
        assert!(!cut.is_empty(), "{text}");
        let t = wide();
        let texts = t.headers.iter().cloned().chain(t.rows.iter().flatten().map(Cell::display)).collect::<Vec<_>>();
        let words: Vec<&str> = texts.iter().flat_map(|s| s.split(' ')).collect();
        for piece in cut {
            let start = piece.trim_end_matches('…');
            assert!(words.iter().any(|w| w.len() > start.len() && w.starts_with(start)), "{piece} is no word's start");
        }
        // A short phrase is not wrapped to spare a character while a long word is cut anyway.
        let mut t = ReportTable::new("", &["CI", "name"]);
        t.push(vec![Cell::text("n < 2"), Cell::text("a_rather_long_configuration_name")]);
        assert_eq!(t.to_text(20).lines().nth(2), Some("n < 2  a_rather_lon…"));
    }

    #[test]
    fn a_wide_table_wraps_its_widest_text_column_to_fit() {
        let mut t = ReportTable::new("", &["level", "params", "objective"]);
        let params = r#"{"lr": 0.001, "hidden": [128, 128, 64], "activation": "tanh", "batch": 256, "dropout": 0.1}"#;
        t.push(vec![Cell::text("loss=mse"), Cell::text(params), Cell::Float(0.012345, Digits::Significant(3))]);
        let text = t.to_text(60);
        for line in text.lines() {
            assert!(line.chars().count() <= 60, "too wide: {line:?}\n{text}");
        }
        // Nothing is lost: the wrapped pieces of the params column, joined, give the text back (spaces aside).
        let width = text.lines().nth(1).unwrap().split("  ").nth(1).unwrap().len();
        let column: String = text
            .lines()
            .skip(2)
            .map(|l| l.chars().skip(10).take(width).collect::<String>().trim().to_string())
            .collect();
        assert_eq!(column.replace(' ', ""), params.replace(' ', ""));
        assert!(text.lines().nth(2).unwrap().ends_with("0.0123"), "{text}");
    }

    #[test]
    fn a_cell_too_long_for_its_lines_is_cut_with_an_ellipsis() {
        assert_eq!(wrap(&"x".repeat(100), 10, 4), [format!("{}…", "x".repeat(9))]);
        let many = ["word"; 20].join(" ");
        assert_eq!(wrap(&many, 10, 4), ["word word", "word word", "word word", "word word…"]);
        assert_eq!(wrap("alpha beta gamma", 11, 4), ["alpha beta", "gamma"]);
        // Never inside a word, whatever punctuation it holds.
        assert_eq!(wrap("loss=smooth_l1 nempc/uniform", 16, 4), ["loss=smooth_l1", "nempc/uniform"]);
    }

    #[test]
    fn floats_show_their_precision() {
        assert_eq!(Cell::Float(1234.5678, Digits::Significant(4)).display(), "1235");
        assert_eq!(Cell::Float(0.85, Digits::Significant(4)).display(), "0.8500");
        assert_eq!(Cell::Float(12345.0, Digits::Significant(3)).display(), "1.23e4");
        assert_eq!(Cell::Float(0.1, Digits::Shortest).display(), "0.1");
        assert_eq!(Cell::Float(1e300, Digits::Shortest).display(), "1e300");
        assert_eq!(Cell::float(Some(f64::NAN), Digits::Shortest), Cell::Null);
        // No value, and no number, read as words.
        assert_eq!(Cell::Null.display(), "none");
        assert_eq!(Cell::Float(f64::NAN, Digits::Decimals(1)).display(), "none");
        assert_eq!(Cell::Float(f64::INFINITY, Digits::Significant(3)).display(), "infinite");
        assert_eq!(Cell::Float(f64::NEG_INFINITY, Digits::Shortest).display(), "-infinite");
        assert_eq!("csv".parse::<Format>().unwrap(), Format::Csv);
        assert!("xml".parse::<Format>().unwrap_err().contains("table, csv or json"));
    }
}
