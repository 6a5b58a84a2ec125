//! How the bench times things: the median and the best of repeated runs after a warm-up, NEMPC groups taking turns
//! step by step, and this CPU's FMA peak that rates are set against.

use std::time::Instant;

/// The median and the least seconds of `runs` runs of `f`, after one unmeasured run.
pub(super) fn time_runs(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    f(); // warm-up: page faults and allocator growth are not what we measure
    median_min(
        (0..runs)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect(),
    )
}

/// The median and the least of some timings (NaN for none).
pub(super) fn median_min(mut ts: Vec<f64>) -> (f64, f64) {
    ts.sort_by(f64::total_cmp);
    ts.first().map_or((f64::NAN, f64::NAN), |&least| (ts[ts.len() / 2], least))
}

/// This CPU's fp32 arithmetic peak on `threads` cores for the SIMD path the kernels run on, in GFLOP/s: each
/// thread runs independent FMA chains of that path (enough of them to hide the FMA latency) for about a tenth of
/// a second, the best of five tries; `None` on the portable path.
pub(super) fn fma_peak(threads: usize) -> Option<f64> {
    // The portable path has no fused multiply-add: its chains would time a product's and a sum's latency.
    let path = moldy_kernels::SimdPath::best();
    // About 0.1 s per try: 640 M FMA instructions whatever the register width.
    (path.name() != "portable").then(|| moldy_kernels::peak::fma_peak(path, threads, 40_000_000, 5))
}

/// "p % of the peak" for a rate, or nothing when the peak is unknown.
pub(super) fn of_peak(gflops: f64, peak: Option<f64>) -> String {
    peak.map_or(String::new(), |p| {
        format!(" ({:.0} % of the {} peak)", 100.0 * gflops / p, moldy_kernels::SimdPath::best())
    })
}

/// Per group, median and min seconds per control step (each controller of the group acting once from state `x`
/// with last command `mid`), after the first step (which draws the first population). The groups take turns
/// step by step, so that load from other processes on this machine hits all of them alike and their ratios hold.
pub(super) fn time_groups<C: crate::control::Controller>(
    groups: &mut [Vec<C>],
    steps: usize,
    x: &[f64],
    mid: &[f64],
    reference: &crate::control::Reference,
) -> Vec<(f64, f64)> {
    let mut ts = vec![Vec::with_capacity(steps); groups.len()];
    for step in 0..=steps {
        for (g, cs) in groups.iter_mut().enumerate() {
            let t0 = Instant::now();
            for c in cs.iter_mut() {
                let k = c.trials();
                let u = c.act(step, step as f64 * 0.01, &x.repeat(k), &mid.repeat(k), reference);
                std::hint::black_box(u.expect("the planner acts"));
            }
            if step > 0 {
                ts[g].push(t0.elapsed().as_secs_f64());
            }
        }
    }
    ts.into_iter().map(median_min).collect()
}
