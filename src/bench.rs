//! `moldy bench`: timings of the hot paths, printed as a table (speed targets live here, never in tests).

use std::fmt::Write as _;
use std::time::Instant;

use crate::plant::{Grub, Plant, Rk4};
use crate::rng::Rng;

/// One measured row.
#[derive(Debug, Clone)]
pub struct Measurement {
    pub name: String,
    pub median_s: f64,
    pub min_s: f64,
    pub runs: usize,
    pub note: String,
}

fn time_runs(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    f(); // warm-up: page faults and allocator growth are not what we measure
    let mut ts: Vec<f64> = (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    (ts[ts.len() / 2], ts[0])
}

/// Data generation at the paper's simulation scale: 150,000 random grub samples, one RK4 step each (target ≤ 1 s).
fn data(quick: bool) -> Vec<Measurement> {
    let plant = Grub::default();
    let n = 150_000;
    let runs = if quick { 3 } else { 10 };
    let (median, min) = time_runs(runs, || {
        let mut rng = Rng::new(0);
        let x = plant.sample_states(&mut rng, n);
        let u = plant.sample_inputs(&mut rng, n);
        let mut next = x.clone();
        Rk4::new().step(&plant, &mut next, &u, 0.01, 1);
        std::hint::black_box(&next);
    });
    // Baseline in the same run: the derivative alone, 4 evaluations per RK4 step.
    let mut rng = Rng::new(1);
    let (x, u) = (plant.sample_states(&mut rng, n), plant.sample_inputs(&mut rng, n));
    let mut dx = vec![0.0; x.len()];
    let (d_median, _) = time_runs(runs, || {
        for _ in 0..4 {
            plant.derivative(&x, &u, &mut dx);
        }
        std::hint::black_box(&dx);
    });
    vec![
        Measurement {
            name: "data: 150k random grub samples".into(),
            median_s: median,
            min_s: min,
            runs,
            note: format!("target ≤ 1 s; {:.2} µs/sample", median / n as f64 * 1e6),
        },
        Measurement {
            name: "  baseline: 4 × 150k derivatives".into(),
            median_s: d_median,
            min_s: d_median,
            runs,
            note: format!("generation = {:.2} × this", median / d_median),
        },
    ]
}

/// Runs the named benchmarks (all when empty) and renders the table.
pub fn run(which: &[String], quick: bool) -> Result<String, crate::Error> {
    const KNOWN: [&str; 1] = ["data"];
    if let Some(bad) = which.iter().find(|w| !KNOWN.contains(&w.as_str())) {
        return Err(crate::Error::BadInput(format!("run benchmark `{bad}`: unknown (allowed: {})", KNOWN.join(", "))));
    }
    let wants = |name: &str| which.is_empty() || which.iter().any(|w| w == name);
    let mut rows = Vec::new();
    if wants("data") {
        rows.extend(data(quick));
    }
    let mut s = format!("{:<36} {:>10} {:>10} {:>5}  {}\n", "benchmark", "median", "min", "runs", "note");
    for m in rows {
        let _ = writeln!(
            s,
            "{:<36} {:>8.1}ms {:>8.1}ms {:>5}  {}",
            m.name,
            m.median_s * 1e3,
            m.min_s * 1e3,
            m.runs,
            m.note
        );
    }
    let _ = writeln!(s, "cores {}", std::thread::available_parallelism().map_or(1, |n| n.get()));
    Ok(s)
}
