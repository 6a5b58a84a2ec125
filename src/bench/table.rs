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
/// column is as wide as the longest name, so the columns after it stay aligned.
pub(super) fn render(rows: &[Measurement], cores: usize) -> String {
    let width = rows.iter().map(|m| m.name.chars().count()).max().unwrap_or(0).max(36);
    let mut s = format!("{:<width$} {:>10} {:>10} {:>5}  {}\n", "benchmark", "median", "min", "runs", "note");
    for m in rows {
        let _ = writeln!(
            s,
            "{:<width$} {:>8.1}ms {:>8.1}ms {:>5}  {}",
            m.name,
            m.median_s * 1e3,
            m.min_s * 1e3,
            m.runs,
            m.note
        );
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

/// The SIMD paths this process may use, widest first.
fn paths() -> String {
    moldy_kernels::SimdPath::all().iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
}
