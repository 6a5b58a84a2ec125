//! The fp32 FMA peak of a SIMD path on this CPU, measured: the yardstick the bench gives each kernel's rate
//! against, so that a row reads as a share of what that path's instructions can do here.

use std::time::Instant;

use crate::path::{fma, Kernel, Lanes, SimdPath};

/// Independent FMA chains per thread: more than the FMA latency times the FMA ports (4 cycles × 2), within the
/// registers (16 of 32, 12 of 16 with room for the two operands).
fn chains<S: Lanes>() -> usize {
    if S::REGISTER_COUNT >= 32 {
        16
    } else {
        12
    }
}

struct Chains {
    iters: usize,
}

impl Kernel for Chains {
    type Output = (f32, usize);
    #[inline(always)]
    fn run<S: Lanes>(self, s: S) -> (f32, usize) {
        if chains::<S>() == 16 {
            (run::<S, 16>(s, self.iters), 16)
        } else {
            (run::<S, 12>(s, self.iters), 12)
        }
    }
}

#[inline(always)]
fn run<S: Lanes, const C: usize>(s: S, iters: usize) -> f32 {
    let (a, b) = (s.splat_f32s(std::hint::black_box(0.999_999)), s.splat_f32s(std::hint::black_box(1e-7)));
    let mut acc = [s.splat_f32s(1.0); C];
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = fma(s, *v, a, b);
        }
    }
    acc.iter().map(|&v| s.reduce_sum_f32s(v)).sum()
}

/// Runs `path`'s chains of `iters` multiply-adds per lane on the calling thread and returns the floating-point
/// operations they did: for a caller that times them on its own clock (a thread's CPU time, where other work shares
/// the cores and wall time would measure the sharing).
pub fn fma_chains(path: SimdPath, iters: usize) -> usize {
    let (_, chains) = std::hint::black_box(path.run(Chains { iters }));
    iters * chains * path.lanes() * 2
}

/// GFLOP/s of `path` on `threads` threads: each runs its chains of `iters` multiply-adds per lane, the best of
/// `tries`.
pub fn fma_peak(path: SimdPath, threads: usize, iters: usize, tries: usize) -> f64 {
    let chains = path.run(Chains { iters: 0 }).1;
    let flop = (iters * chains * path.lanes() * 2 * threads) as f64;
    let best = (0..tries.max(1))
        .map(|_| {
            let t = Instant::now();
            std::thread::scope(|s| {
                for _ in 0..threads {
                    s.spawn(|| std::hint::black_box(path.run(Chains { iters })));
                }
            });
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    flop / best / 1e9
}

/// The calling thread's CPU time in seconds, from Linux's schedstat: other work sharing the cores does not count in
/// it. `None` where it cannot be read (another OS). On some virtual machines it moves in scheduler ticks.
pub fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(stat.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

/// The least of `tries` timings of `f` in seconds, after one untimed call (noise only ever adds time): on the
/// thread's CPU clock when `thread_clock` and it can be read, on the wall clock otherwise. What the kernels' timing
/// tests and examples time their rates by.
pub fn best_seconds(tries: usize, thread_clock: bool, mut f: impl FnMut()) -> f64 {
    f();
    (0..tries.max(1))
        .map(|_| {
            let (t, c) = (Instant::now(), if thread_clock { thread_cpu_seconds() } else { None });
            f();
            match (c, thread_cpu_seconds()) {
                (Some(c0), Some(c1)) => c1 - c0,
                _ => t.elapsed().as_secs_f64(),
            }
        })
        .fold(f64::INFINITY, f64::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_path_measures_a_finite_positive_peak_and_its_chains_compute_the_recurrence() {
        // No speed is asserted (speed targets live in `moldy bench`): the chains must run, and compute
        // v ← 0.999999 v + 1e-7 from 1, whose value after n steps has a closed form.
        for path in crate::testing::paths("peak::every_path_measures_a_finite_positive_peak") {
            let peak = fma_peak(path, 1, 20_000, 1);
            assert!(peak.is_finite() && peak > 0.0, "{path}: {peak}");
            let (sum, chains) = path.run(Chains { iters: 1000 });
            let (a, b) = (0.999_999f64, 1e-7f64);
            let fixed = b / (1.0 - a);
            let one = fixed + (1.0 - fixed) * a.powi(1000);
            let want = one * (chains * path.lanes()) as f64;
            assert!((sum as f64 - want).abs() < 1e-3 * want, "{path}: {sum} against {want}");
        }
    }

    #[test]
    fn best_seconds_calls_once_untimed_then_tries_times_and_keeps_the_least() {
        for thread_clock in [false, true] {
            let mut calls = 0;
            let secs = best_seconds(3, thread_clock, || {
                calls += 1;
                std::hint::black_box((0..10_000u64).sum::<u64>());
            });
            assert_eq!(calls, 4, "thread clock {thread_clock}");
            assert!(secs.is_finite() && secs >= 0.0, "thread clock {thread_clock}: {secs}");
        }
        // Where Linux's schedstat exists, the thread's clock reads and moves forward.
        if let (Some(a), Some(b)) = (thread_cpu_seconds(), thread_cpu_seconds()) {
            assert!(b >= a);
        }
    }
}
