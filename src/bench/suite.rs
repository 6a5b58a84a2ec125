//! Which benchmarks run: the names asked for (all but `live` when none is), each group's rows in a fixed order, the
//! CPU's peak row before the rows that are rated against it, and the table of them all.

use super::dashboard::dashboard;
use super::data::data;
use super::deep;
use super::live::live;
use super::nempc::nempc;
use super::study::study;
use super::table::{render, Measurement};
use super::timing::fma_peak;
use super::train::train;

/// The benchmarks by name, in the order they run.
const KNOWN: [&str; 7] = ["data", "train", "nempc", "deep", "study", "serve", "live"];

/// Runs the named benchmarks (all but `live` when none is named) and renders the table; `seconds` is the length
/// of each live row.
pub fn run(which: &[String], quick: bool, seconds: Option<f64>) -> Result<String, crate::Error> {
    if let Some(bad) = which.iter().find(|w| !KNOWN.contains(&w.as_str())) {
        return Err(crate::UsageError::UnknownBench { name: bad.clone(), known: &KNOWN }.into());
    }
    let wants = |name: &str| which.is_empty() || which.iter().any(|w| w == name);
    let mut rows = Vec::new();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    tch::set_num_threads(cores as i32);
    if wants("data") {
        rows.extend(data(quick));
    }
    // `deep` names the deeper networks' rows alone (they are part of `train` and `nempc` too).
    let deep = which.iter().any(|w| w == "deep");
    let peak = (wants("train") || wants("nempc") || deep).then(|| fma_peak(cores)).flatten();
    if let Some(p) = peak {
        rows.push(peak_row(p, cores));
    }
    if wants("train") {
        rows.extend(train(quick, peak));
    }
    if wants("train") || deep {
        rows.extend(deep::train(quick, peak));
    }
    if wants("nempc") {
        rows.extend(nempc(quick, peak));
    }
    if wants("nempc") || deep {
        rows.extend(deep::nempc(quick, peak));
    }
    if wants("study") {
        rows.extend(study(quick));
    }
    if wants("serve") {
        rows.extend(dashboard(quick)?);
    }
    // Real time, and minutes of it: only when asked for by name.
    if which.iter().any(|w| w == "live") {
        let seconds = seconds.unwrap_or(if quick { 10.0 } else { 60.0 });
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(crate::UsageError::Seconds { seconds }.into());
        }
        rows.extend(live(seconds)?);
    }
    Ok(render(&rows, cores))
}

/// The row of the FMA peak `peak` on `cores` cores, beside one core's.
fn peak_row(peak: f64, cores: usize) -> Measurement {
    let path = moldy_kernels::SimdPath::best();
    let one = fma_peak(1).unwrap_or(f64::NAN);
    Measurement {
        name: format!("cpu: fp32 FMA peak ({path})"),
        median_s: 0.0,
        min_s: 0.0,
        runs: 5,
        note: format!("{peak:.1} GFLOP/s on {cores} cores, {one:.1} on one ({path} FMA chains, best of 5)"),
    }
}
