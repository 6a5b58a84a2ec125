//! The bench's table: one row per measurement (name, median, min, runs, note), then the machine it ran on. Scripts
//! read its rows by name, so names and columns stay as they are.

use std::fmt::Write as _;

/// One measured row.
#[derive(Debug, Clone)]
pub struct Measurement {
    pub name: String,
    pub median_s: f64,
    pub min_s: f64,
    pub runs: usize,
    pub note: String,
}

/// The table of `rows`, with the CPU, its `cores`, libtorch's threads and the kernels' paths below it. The name
/// column is as wide as the longest name and the time columns as their widest cell, so the columns after them stay
/// aligned.
pub(super) fn render(rows: &[Measurement], cores: usize) -> String {
    let width = rows.iter().map(|m| m.name.chars().count()).max().unwrap_or(0).max(36);
    let times: Vec<[String; 2]> = rows.iter().map(|m| [millis(m.median_s), millis(m.min_s)]).collect();
    let time = times.iter().flatten().map(|t| t.chars().count()).max().unwrap_or(0).max(10);
    let mut s = format!("{:<width$} {:>time$} {:>time$} {:>5}  {}\n", "benchmark", "median", "min", "runs", "note");
    for (m, [median, min]) in rows.iter().zip(&times) {
        let _ = writeln!(s, "{:<width$} {median:>time$} {min:>time$} {:>5}  {}", m.name, m.runs, m.note);
    }
    let _ = writeln!(
        s,
        "cpu: {}; cores {cores}, libtorch threads {}",
        crate::util::machine::cpu_description(),
        tch::get_num_threads()
    );
    let _ = writeln!(s, "kernels: {}; paths here: {}", moldy_kernels::summary(), paths());
    s
}

/// A time cell: milliseconds to a tenth, or, when nothing was timed (no solve finished within its period, so the
/// median of none is not a number), words that say so.
pub(super) fn millis(seconds: f64) -> String {
    if seconds.is_finite() {
        format!("{:.1}ms", seconds * 1e3)
    } else {
        NONE_FINISHED.to_string()
    }
}

/// A time in a note, in milliseconds to `decimals`: `none` when nothing was timed, never `NaN ms`.
pub(super) fn ms(seconds: f64, decimals: usize) -> String {
    if seconds.is_finite() {
        format!("{:.*} ms", decimals, seconds * 1e3)
    } else {
        "none".to_string()
    }
}

/// What a time cell reads when no run finished.
pub(super) const NONE_FINISHED: &str = "none finished";

/// The SIMD paths this process may use, widest first.
fn paths() -> String {
    moldy_kernels::SimdPath::all().iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &str, median_s: f64, min_s: f64, runs: usize) -> Measurement {
        Measurement { name: name.into(), median_s, min_s, runs, note: "note".into() }
    }

    #[test]
    fn a_row_where_nothing_finished_says_so_and_the_columns_stay_aligned() {
        let rows = [
            row("live 25 Hz (P 1000, H 30): solve", f64::NAN, f64::NAN, 0),
            row("train: kernels", 0.0123, 0.0101, 5),
            row("forever", f64::INFINITY, f64::NEG_INFINITY, 1),
        ];
        let text = render(&rows, 2);
        let lines: Vec<&str> = text.lines().collect();
        for line in &lines[..4] {
            assert!(!line.contains("NaN") && !line.contains("inf"), "{text}");
        }
        assert!(lines[1].contains("none finished none finished     0  note"), "{}", lines[1]);
        assert!(lines[2].contains("12.3ms") && lines[2].contains("10.1ms"), "{}", lines[2]);
        assert!(lines[3].contains("none finished none finished     1  note"), "{}", lines[3]);
        // Every row's note starts in the same column as the header's.
        let note = lines[0].find("note").unwrap();
        for line in &lines[1..4] {
            assert_eq!(line.find("note"), Some(note), "{text}");
        }
        assert_eq!(millis(0.0015), "1.5ms");
        assert_eq!(ms(0.0015, 2), "1.50 ms");
        assert_eq!(ms(f64::NAN, 2), "none");
    }
}
