//! `cargo run --release -p moldy-kernels --example deep_rollout`: the fused rollout's rate for networks of two
//! hidden layers on every SIMD path this CPU has (or `MOLDY_ISA` allows), against that path's measured FMA peak on
//! the same threads: the study's 20 models of 12 → 128 → 128 → 8 tanh in lock-step (P = 200, H = 20) and the
//! paper's step at 12 → 512 → 512 → 8 (P = 1000, H = 50), both with one command held over the horizon (one knot),
//! and beside them the shallow kernel at one hidden layer of 64 (the study's smaller networks).
//! `THREADS=n` sets the threads (1 by default), `QUICK=1` fewer repetitions, `PATHS=avx2,portable` the paths,
//! `CASES=0,1` the cases (by their place in the list), `TRIES=n` the timings each case's best is of, `CLOCK=wall`
//! the wall clock on one thread too.
//!
//! On one thread both the rollout and the peak are timed on the thread's CPU clock (Linux's schedstat), so that
//! other work sharing the cores does not count; on more, on the wall clock, peak and rollout alike.

use moldy_kernels::peak::best_seconds;
use moldy_kernels::rollout::{FusedMlp, FusedParts, Precision};
use moldy_kernels::{Activation, SimdPath};

fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// `CLOCK=wall`: time on the wall clock even on one thread (where the thread's CPU clock moves in scheduler ticks,
/// as on some virtual machines, a quiet machine's wall clock is the finer one).
fn wall_clock() -> bool {
    std::env::var("CLOCK").is_ok_and(|c| c == "wall")
}

fn values(len: usize, seed: u64, scale: f32) -> Vec<f32> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            scale * (((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5)
        })
        .collect()
}

/// One case: `e` members of 12 → widths → 8, `p` candidates each over `h` steps.
struct Case {
    name: &'static str,
    widths: &'static [usize],
    activation: Activation,
    e: usize,
    p: usize,
    h: usize,
}

impl Case {
    const fn new(
        name: &'static str,
        widths: &'static [usize],
        activation: Activation,
        e: usize,
        p: usize,
        h: usize,
    ) -> Case {
        Case { name, widths, activation, e, p, h }
    }
}

/// Seconds (best of `tries`) of one rollout of `case` on `path` with `threads` threads, and the network's
/// multiply-adds per candidate and step (every layer, the command part of the first included).
fn time(case: &Case, path: SimdPath, threads: usize, tries: usize) -> (f64, usize) {
    let (nx, nu) = (8, 4);
    let mut sizes = vec![nx + nu];
    sizes.extend(case.widths);
    sizes.push(nx);
    let params: Vec<Vec<(Vec<f32>, Vec<f32>)>> = (0..case.e)
        .map(|m| {
            sizes
                .windows(2)
                .enumerate()
                .map(|(l, io)| {
                    let seed = (m * 10 + l) as u64;
                    (values(io[0] * io[1], seed, 2.0 / (io[0] as f32).sqrt()), values(io[1], seed + 5, 0.2))
                })
                .collect()
        })
        .collect();
    let n = sizes.len() - 1;
    let (zeros, ones) = (vec![0.0f64; nx + nu], vec![1.0f64; nx + nu]);
    let (lo, hi) = (vec![-10.0f64; nx + nu], vec![10.0f64; nx + nu]);
    let kernel = FusedMlp::new(FusedParts {
        nx,
        nu,
        widths: case.widths.to_vec(),
        activation: case.activation,
        delta: true,
        precision: Precision::F32(path),
        layers: params.iter().map(|l| (&l[0].0[..], &l[0].1[..], &l[n - 1].0[..], &l[n - 1].1[..])).collect(),
        middle: params.iter().map(|l| l[1..n - 1].iter().map(|(w, b)| (&w[..], &b[..])).collect()).collect(),
        normalization: vec![[&zeros, &ones, &zeros[..nx], &ones[..nx]]; case.e],
        x_bounds: (&lo[..nx], &hi[..nx]),
        u_bounds: (&lo[..nu], &hi[..nu]),
    })
    .expect("the kernel takes the shape");
    let (e, p, h) = (case.e, case.p, case.h);
    let (x0, u) = (values(e * p * nx, 11, 1.0), values(e * p * nu, 12, 1.0));
    let mut out = vec![0.0f32; e * p * h * nx];
    let secs =
        best_seconds(tries, threads == 1 && !wall_clock(), || kernel.rollout(&x0, &u, p, h, 1, &mut out, threads));
    (secs, sizes.windows(2).map(|io| io[0] * io[1]).sum())
}

fn main() {
    let threads = env_usize("THREADS", 1);
    let quick = std::env::var_os("QUICK").is_some();
    let wanted = std::env::var("PATHS").ok();
    use Activation::{Relu, Tanh};
    let cases = [
        Case::new("study 12-128-128-8 tanh, 20 in lock-step", &[128, 128], Tanh, 20, 200, 20),
        Case::new("study 12-128-128-8 relu, 20 in lock-step", &[128, 128], Relu, 20, 200, 20),
        Case::new("paper 12-512-512-8 relu, P 1000 H 50", &[512, 512], Relu, 1, 1000, 50),
        Case::new("paper 12-512-512-8 tanh, P 1000 H 50", &[512, 512], Tanh, 1, 1000, 50),
        Case::new("wide 12-1024-1024-8 relu, P 200 H 20", &[1024, 1024], Relu, 1, 200, 20),
        Case::new("deep 12-256x4-8 tanh, P 200 H 20", &[256, 256, 256, 256], Tanh, 4, 200, 20),
        Case::new("shallow 12-64-8 tanh, 20 in lock-step", &[64], Tanh, 20, 200, 20),
    ];
    for path in SimdPath::all() {
        if wanted.as_ref().is_some_and(|w| !w.split(',').any(|n| n == path.name())) {
            continue;
        }
        // Runs of a tenth of a second at least: a thread's CPU clock moves by scheduler ticks.
        let iters = if quick { 2_000_000 } else { 40_000_000 };
        let peak = if threads == 1 {
            let mut flop = 0;
            let secs = best_seconds(5, !wall_clock(), || flop = moldy_kernels::peak::fma_chains(path, iters));
            flop as f64 / secs / 1e9
        } else {
            moldy_kernels::peak::fma_peak(path, threads, iters, 5)
        };
        println!("{path}: FMA peak {peak:.1} GFLOP/s on {threads} threads");
        let cases_wanted = std::env::var("CASES").ok();
        for (c, case) in cases.iter().enumerate() {
            if cases_wanted.as_ref().is_some_and(|w| !w.split(',').any(|n| n == c.to_string())) {
                continue;
            }
            let tries = if quick || path.name() == "portable" { 2 } else { env_usize("TRIES", 5) };
            let (secs, macs) = time(case, path, threads, tries);
            let gflops = 2.0 * (macs * case.e * case.p * case.h) as f64 / secs / 1e9;
            println!(
                "  {:<44} {:>8.2} ms {:>7.1} GFLOP/s ({:>3.0} % of peak)",
                case.name,
                secs * 1e3,
                gflops,
                100.0 * gflops / peak
            );
        }
    }
    println!("isa {}", moldy_kernels::isa::summary());
}
