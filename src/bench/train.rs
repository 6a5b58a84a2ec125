//! The `train` rows: an epoch of one model on the shallow kernel against libtorch's autograd, and of an ensemble
//! against as many lone trainings, at the paper's grub shape; and how an epoch is timed.

use std::time::Instant;

use super::fixtures::random_grub_dataset;
use super::table::Measurement;
use super::timing::of_peak;

/// Which engine a training row ran on: the shallow kernel's path, or libtorch.
pub(super) fn train_engine(spec: &crate::spec::TrainSpec) -> String {
    crate::model::training_kernel_path(spec, 12, 8).map_or("libtorch".into(), |p| format!("{p} kernel"))
}

/// Training at the paper's grub shape: 150k samples (80/20), batch 512, 12 → 1024 → 8 ReLU, Smooth L1, Adam.
/// One lone model per epoch on the kernel against libtorch's autograd (target ≥ 2.5× its speed on AVX2, no less
/// than before on AVX-512), and 20 seeds as one batched ensemble against 20 lone trainings (on a CPU never slower;
/// ≥ 2× the throughput is a GPU's target), all measured in this run.
pub(super) fn train(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
    use crate::model::Engine;
    use crate::spec::{LossMetric, TrainSpec};
    let dataset = random_grub_dataset(150_000, "bench", 0);
    let members =
        std::env::var("MOLDY_BENCH_MEMBERS").ok().and_then(|v| v.parse().ok()).unwrap_or(if quick { 4 } else { 20 });
    let epochs = if quick { 1 } else { 3 };
    let base =
        TrainSpec { hidden_nodes: 1024, loss: LossMetric::SmoothL1, batch_size: 512, epochs, ..Default::default() };
    let time_epochs = |seeds: &[u64], engine: Engine| epoch_seconds(&dataset, &base, seeds, engine);
    let libtorch = time_epochs(&[1], Engine::Libtorch);
    let lone = time_epochs(&[1], Engine::Auto);
    let seeds: Vec<u64> = (0..members as u64).collect();
    let batched = time_epochs(&seeds, Engine::Auto);
    // The same ensemble on libtorch (the engine CUDA and deeper networks take), where batching shares each op's
    // fixed cost out among the members.
    let batched_libtorch = time_epochs(&seeds, Engine::Libtorch);
    let macs = 12 * 1024 + 1024 * 8;
    let flops_per_member_epoch = 6.0 * macs as f64 * 120_000.0 + 2.0 * macs as f64 * 30_000.0;
    let gflops = |secs: f64, m: usize| flops_per_member_epoch * m as f64 / secs / 1e9;
    let row =
        |name: String, secs: f64, note: String| Measurement { name, median_s: secs, min_s: secs, runs: epochs, note };
    let engine = train_engine(&base);
    vec![
        row(
            "train: one model, one epoch, libtorch".into(),
            libtorch,
            format!("autograd baseline; {:.1} GFLOP/s{}", gflops(libtorch, 1), of_peak(gflops(libtorch, 1), peak)),
        ),
        row(
            format!("train: one model, one epoch ({engine})"),
            lone,
            format!(
                "{}{:.2}× libtorch's speed; {:.1} GFLOP/s{}",
                if engine.starts_with("avx2") { "target ≥ 2.5× libtorch; " } else { "" },
                libtorch / lone,
                gflops(lone, 1),
                of_peak(gflops(lone, 1), peak)
            ),
        ),
        row(
            format!("train: {members} seeds batched, one epoch"),
            batched,
            format!(
                "{:.2}× the throughput of {members} lone trainings, {:.2}× of {members} lone libtorch ones (target \
                 on a CPU ≥ 1×); {:.1} GFLOP/s{}",
                members as f64 * lone / batched,
                members as f64 * libtorch / batched,
                gflops(batched, members),
                of_peak(gflops(batched, members), peak),
            ),
        ),
        row(
            format!("train: {members} seeds batched, libtorch"),
            batched_libtorch,
            format!(
                "{:.2}× the throughput of {members} lone libtorch trainings (target ≥ 1×); {:.1} GFLOP/s{}",
                members as f64 * libtorch / batched_libtorch,
                gflops(batched_libtorch, members),
                of_peak(gflops(batched_libtorch, members), peak)
            ),
        ),
    ]
}

/// Seconds per epoch of training `seeds` with `spec` on the CPU: a run of `spec.epochs` less a run of none, so the
/// one-time setup (normalized copies of the data, the initial weights) is not counted as training.
pub(super) fn epoch_seconds(
    dataset: &crate::data::Dataset,
    spec: &crate::spec::TrainSpec,
    seeds: &[u64],
    engine: crate::model::Engine,
) -> f64 {
    let wall = |epochs: usize| {
        let spec = crate::spec::TrainSpec { epochs, ..spec.clone() };
        let t = Instant::now();
        let trained = crate::model::Training::new(dataset, &spec, seeds, tch::Device::Cpu)
            .engine(engine)
            .run(&mut |_| Vec::new())
            .expect("bench training runs");
        std::hint::black_box(&trained.members);
        t.elapsed().as_secs_f64()
    };
    let setup = wall(0);
    (wall(spec.epochs) - setup).max(0.0) / spec.epochs as f64
}
