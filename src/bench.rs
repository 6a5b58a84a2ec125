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

/// Training at the paper's grub shape: 150k samples (80/20), batch 512, 12 → 1024 → 8 ReLU, Smooth L1, Adam.
/// One lone model per epoch (target ≤ 0.3 s) and 20 seeds as one batched ensemble against 20 lone trainings
/// (target ≥ 2× the throughput), both measured in this run.
fn train(quick: bool) -> Vec<Measurement> {
    use crate::spec::{LossMetric, TrainSpec};
    let plant = Grub::default();
    let spec = crate::spec::SimulateSpec {
        generator: Default::default(),
        samples: 150_000,
        dt: 0.01,
        substeps: 1,
        target: Default::default(),
        normalization: Default::default(),
        validation_fraction: 0.2,
    };
    let mut rng = Rng::new(0);
    let t = crate::data::simulate(&plant, &spec, &mut rng);
    let meta = crate::data::DatasetMeta {
        format: crate::data::DATASET_FORMAT,
        key: "bench".into(),
        plant: "grub".into(),
        source: "random".into(),
        state_names: plant.states().iter().map(|s| s.name.to_string()).collect(),
        input_names: plant.inputs().iter().map(|s| s.name.to_string()).collect(),
        dt: 0.01,
        target: Default::default(),
        normalization: Default::default(),
        sequential: false,
        train_rows: 0,
        validation_rows: 0,
    };
    let dataset = t.into_dataset(meta, 0.2, &mut rng);
    let members =
        std::env::var("MOLDY_BENCH_MEMBERS").ok().and_then(|v| v.parse().ok()).unwrap_or(if quick { 4 } else { 20 });
    let epochs = if quick { 1 } else { 2 };
    let base =
        TrainSpec { hidden_nodes: 1024, loss: LossMetric::SmoothL1, batch_size: 512, epochs, ..Default::default() };
    let mut no_stop = |_: &crate::model::EpochReport| Vec::new();
    let device = tch::Device::Cpu;
    let time_epochs = |seeds: &[u64], no_stop: &mut dyn FnMut(&crate::model::EpochReport) -> Vec<bool>| {
        let t = Instant::now();
        let trained = crate::model::train(&dataset, &base, seeds, device, no_stop).expect("bench training runs");
        std::hint::black_box(&trained.members);
        t.elapsed().as_secs_f64() / epochs as f64
    };
    let lone = time_epochs(&[1], &mut no_stop);
    let seeds: Vec<u64> = (0..members as u64).collect();
    let batched = time_epochs(&seeds, &mut no_stop);
    let macs = 12 * 1024 + 1024 * 8;
    let flops_per_member_epoch = 6.0 * macs as f64 * 120_000.0 + 2.0 * macs as f64 * 30_000.0;
    let gflops = |secs: f64, m: usize| flops_per_member_epoch * m as f64 / secs / 1e9;
    vec![
        Measurement {
            name: "train: one model, one epoch".into(),
            median_s: lone,
            min_s: lone,
            runs: epochs,
            note: format!("target ≤ 300 ms; {:.1} GFLOP/s", gflops(lone, 1)),
        },
        Measurement {
            name: format!("train: {members} seeds batched, one epoch"),
            median_s: batched,
            min_s: batched,
            runs: epochs,
            note: format!(
                "{:.2}× the throughput of {members} lone trainings (target ≥ 2×); {:.1} GFLOP/s",
                members as f64 * lone / batched,
                gflops(batched, members)
            ),
        },
    ]
}

/// Runs the named benchmarks (all when empty) and renders the table.
pub fn run(which: &[String], quick: bool) -> Result<String, crate::Error> {
    const KNOWN: [&str; 2] = ["data", "train"];
    if let Some(bad) = which.iter().find(|w| !KNOWN.contains(&w.as_str())) {
        return Err(crate::Error::BadInput(format!("run benchmark `{bad}`: unknown (allowed: {})", KNOWN.join(", "))));
    }
    let wants = |name: &str| which.is_empty() || which.iter().any(|w| w == name);
    let mut rows = Vec::new();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    tch::set_num_threads(cores as i32);
    if wants("data") {
        rows.extend(data(quick));
    }
    if wants("train") {
        rows.extend(train(quick));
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
    let _ = writeln!(s, "cores {cores}, libtorch threads {}", tch::get_num_threads());
    Ok(s)
}
