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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_wider_path_has_the_higher_measured_peak() {
        // Not a timing target: a register of 2× the lanes doing at least 1.2× the work per second is what makes
        // the widest path the right default on a real CPU (under qemu, nothing can be said of time).
        if std::env::var_os("MOLDY_EMULATED").is_some() {
            crate::isa::testing::skipped("peak::a_wider_path_has_the_higher_measured_peak", "emulated CPU");
            return;
        }
        let paths = crate::testing::paths("peak::a_wider_path_has_the_higher_measured_peak");
        let peaks: Vec<(SimdPath, f64)> = paths.iter().map(|&p| (p, fma_peak(p, 1, 2_000_000, 3))).collect();
        for w in peaks.windows(2) {
            let ((wide, a), (narrow, b)) = (w[0], w[1]);
            if wide.lanes() > narrow.lanes() && narrow.name() != "portable" {
                assert!(a > 1.2 * b, "{wide} {a:.1} GFLOP/s against {narrow} {b:.1}");
            }
            assert!(a > 0.0 && b > 0.0);
        }
    }
}
