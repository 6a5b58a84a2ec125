//! The `train` rows: an epoch of one model on the shallow kernel against libtorch's autograd, and of an ensemble
//! against as many lone trainings, at the paper's grub shape; and how an epoch is timed.

use std::time::Instant;

use super::fixtures::random_grub_dataset;
use super::table::Measurement;
use super::timing::{median_min, of_peak};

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
    let [libtorch, lone] = epoch_seconds(&dataset, &base, &[1], [Engine::Libtorch, Engine::Auto], 1);
    let seeds: Vec<u64> = (0..members as u64).collect();
    // The same ensemble on libtorch too (the engine CUDA takes), where batching shares each op's fixed cost out
    // among the members.
    let [batched, batched_libtorch] = epoch_seconds(&dataset, &base, &seeds, [Engine::Auto, Engine::Libtorch], 1);
    let macs = 12 * 1024 + 1024 * 8;
    let flops_per_member_epoch = 6.0 * macs as f64 * 120_000.0 + 2.0 * macs as f64 * 30_000.0;
    let gflops = |secs: f64, m: usize| flops_per_member_epoch * m as f64 / secs / 1e9;
    let engine = train_engine(&base);
    let (lib, one, many, many_lib) = (libtorch.least, lone.least, batched.least, batched_libtorch.least);
    vec![
        libtorch.row(
            "train: one model, one epoch, libtorch".into(),
            format!("autograd baseline; {:.1} GFLOP/s{}", gflops(lib, 1), of_peak(gflops(lib, 1), peak)),
        ),
        lone.row(
            format!("train: one model, one epoch ({engine})"),
            format!(
                "{}{:.2}× libtorch's speed; {:.1} GFLOP/s{}",
                if engine.starts_with("avx2") { "target ≥ 2.5× libtorch; " } else { "" },
                lib / one,
                gflops(one, 1),
                of_peak(gflops(one, 1), peak)
            ),
        ),
        batched.row(
            format!("train: {members} seeds batched, one epoch"),
            format!(
                "{:.2}× the throughput of {members} lone trainings, {:.2}× of {members} lone libtorch ones (target \
                 on a CPU ≥ 1×); {:.1} GFLOP/s{}",
                members as f64 * one / many,
                members as f64 * lib / many,
                gflops(many, members),
                of_peak(gflops(many, members), peak),
            ),
        ),
        batched_libtorch.row(
            format!("train: {members} seeds batched, libtorch"),
            format!(
                "{:.2}× the throughput of {members} lone libtorch trainings (target ≥ 1×); {:.1} GFLOP/s{}",
                members as f64 * lib / many_lib,
                gflops(many_lib, members),
                of_peak(gflops(many_lib, members), peak)
            ),
        ),
    ]
}

/// Seconds of each epoch of training `seeds` with `spec` on the CPU, as the trainer's per-epoch reports arrive: at
/// least two epochs are run, and each group of members' first epoch is left out (it holds the one-time setup:
/// normalized copies of the data, the initial weights). An ensemble trained in groups has each epoch's time summed
/// over its groups.
fn epoch_times(
    dataset: &crate::data::Dataset,
    spec: &crate::spec::TrainSpec,
    seeds: &[u64],
    engine: crate::model::Engine,
) -> Vec<f64> {
    let spec = crate::spec::TrainSpec { epochs: spec.epochs.max(2), ..spec.clone() };
    let mut epochs = vec![0.0; spec.epochs];
    let mut last: Option<(usize, Instant)> = None;
    let trained = crate::model::Training::new(dataset, &spec, seeds, tch::Device::Cpu)
        .engine(engine)
        .run(&mut |report| {
            let now = Instant::now();
            if let Some((_, at)) = last.filter(|&(first, _)| first == report.first) {
                epochs[report.epoch] += (now - at).as_secs_f64();
            }
            last = Some((report.first, now));
            Vec::new()
        })
        .expect("bench training runs");
    std::hint::black_box(&trained.members);
    epochs.into_iter().filter(|&t| t > 0.0).collect()
}

/// Seconds per epoch of one engine: the median and the least of `epochs` timed epochs.
#[derive(Clone, Copy, Debug)]
pub(super) struct EpochTiming {
    pub median: f64,
    pub least: f64,
    pub epochs: usize,
}

impl EpochTiming {
    /// The table's row of these epochs.
    pub(super) fn row(self, name: String, note: String) -> Measurement {
        Measurement { name, median_s: self.median, min_s: self.least, runs: self.epochs, note }
    }
}

/// Per-epoch seconds of each of `engines` training `seeds` with `spec`, the engines taking turns for `rounds`
/// rounds, so that load from other processes on this machine hits them alike; the bench's ratios are of the least
/// epochs, the noise only ever adding time.
pub(super) fn epoch_seconds<const N: usize>(
    dataset: &crate::data::Dataset,
    spec: &crate::spec::TrainSpec,
    seeds: &[u64],
    engines: [crate::model::Engine; N],
    rounds: usize,
) -> [EpochTiming; N] {
    let mut times: [Vec<f64>; N] = std::array::from_fn(|_| Vec::new());
    for _ in 0..rounds.max(1) {
        for (engine, times) in engines.iter().zip(&mut times) {
            times.extend(epoch_times(dataset, spec, seeds, *engine));
        }
    }
    times.map(|t| {
        let epochs = t.len();
        let (median, least) = median_min(t);
        EpochTiming { median, least, epochs }
    })
}
