//! `cargo run --release -p moldy-kernels --example paths`: each kernel's rate on every SIMD path this CPU has (or
//! `MOLDY_ISA` allows), with its share of that path's measured FMA peak and its speed against the portable path,
//! all measured in this run on one thread. It has no libtorch, so it runs where the crate cross-compiles, under
//! qemu-user too (where the ratios, not the times, are what it tells).

use moldy_kernels::peak::best_seconds;
use moldy_kernels::rollout::{FusedMlp, FusedParts, Precision};
use moldy_kernels::shallow::{Shallow, CHUNK};
use moldy_kernels::{Activation, SimdPath};

/// Quick mode (`QUICK=1`): fewer repetitions, for an emulator.
fn quick() -> bool {
    std::env::var_os("QUICK").is_some()
}

fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// GFLOP/s of forward plus backward over chunks of the paper's training shape, 12 → 1024 → 8 ReLU.
fn shallow(path: SimdPath) -> f64 {
    let (n, h, o) = (12, 1024, 8);
    let k = Shallow::new(path, n, h, o, Activation::Relu).expect("the paper shape fits");
    let (w1, b1, w2, b2) = (values(n * h, 1), values(h, 2), values(h * o, 3), values(o, 4));
    let p = k.pack(&w1, &b1, &w2, &b2);
    let x = values(CHUNK * n, 5);
    let g = values(CHUNK * o, 6);
    let rows: Vec<usize> = (0..CHUNK).collect();
    let (mut hid, mut pred, mut part) = (vec![0.0; k.hidden_len()], vec![0.0; CHUNK * o], vec![0.0; k.grad_len()]);
    let chunks = if quick() { 4 } else { 40 };
    let secs = best_seconds(3, false, || {
        for _ in 0..chunks {
            k.forward(&p, &x, &rows, &mut hid, &mut pred);
            k.backward(&p, &x, &rows, &hid, &g, &mut part);
        }
    });
    // Forward 2 flops per multiply-add, backward 4.
    6.0 * ((n * h + h * o) * CHUNK * chunks) as f64 / secs / 1e9
}

/// GFLOP/s computed by the fused rollout at the paper's NEMPC shape (8 states, 4 commands, 1024 hidden ReLU, one
/// knot; P = 1000, H = 50, or P = 100 in quick mode).
fn rollout(path: SimdPath) -> f64 {
    let (nx, nu, hidden, h) = (8, 4, 1024, 50);
    let p = if quick() { 100 } else { 1000 };
    let (w1, b1, w2, b2) = (values((nx + nu) * hidden, 7), values(hidden, 8), values(hidden * nx, 9), values(nx, 10));
    let (zeros, ones) = (vec![0.0f64; nx + nu], vec![1.0f64; nx + nu]);
    let (lo, hi) = (vec![-10.0f64; nx + nu], vec![10.0f64; nx + nu]);
    let kernel = FusedMlp::new(FusedParts {
        nx,
        nu,
        widths: vec![hidden],
        activation: Activation::Relu,
        delta: true,
        precision: Precision::F32(path),
        layers: vec![(&w1, &b1, &w2, &b2)],
        middle: vec![Vec::new()],
        normalization: vec![[&zeros, &ones, &zeros[..nx], &ones[..nx]]],
        x_bounds: (&lo[..nx], &hi[..nx]),
        u_bounds: (&lo[..nu], &hi[..nu]),
    })
    .expect("the paper shape fits");
    let (x0, u) = (values(p * nx, 11), values(p * nu, 12));
    let mut out = vec![0.0f32; p * h * nx];
    let secs = best_seconds(3, false, || kernel.rollout(&x0, &u, p, h, 1, &mut out, 1));
    2.0 * (2 * nx * hidden * p * h) as f64 / secs / 1e9
}

fn main() {
    let paths = SimdPath::all();
    let iters = if quick() { 2_000_000 } else { 20_000_000 };
    let rows: Vec<(SimdPath, f64, f64, f64)> = paths
        .iter()
        .map(|&path| {
            let peak = moldy_kernels::peak::fma_peak(path, 1, iters / path.lanes(), 3);
            (path, peak, shallow(path), rollout(path))
        })
        .collect();
    let portable = rows.last().expect("the portable path is always there");
    println!("{:<10} {:>14} {:>24} {:>24}", "path", "FMA peak", "train chunk (of peak)", "rollout (of peak)");
    for &(path, peak, train, roll) in &rows {
        println!(
            "{:<10} {:>8.1} GF/s {:>8.1} GF/s ({:>3.0} %) {:>8.1} GF/s ({:>3.0} %)",
            path.name(),
            peak,
            train,
            100.0 * train / peak,
            roll,
            100.0 * roll / peak
        );
    }
    for &(path, _, train, roll) in &rows[..rows.len() - 1] {
        println!(
            "{} against portable: train chunk {:.1}×, rollout {:.1}×",
            path.name(),
            train / portable.2,
            roll / portable.3
        );
    }
    println!("one thread; isa {}", moldy_kernels::isa::summary());
}
