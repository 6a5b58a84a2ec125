//! `moldy bench`: timings of the hot paths, printed as a table (speed targets live here, never in tests).

use std::fmt::Write as _;
use std::time::Instant;

use crate::plant::{Grub, Plant, Rk4};
use crate::util::rng::Rng;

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

/// This CPU's fp32 arithmetic peak on `threads` cores for the SIMD path the kernels run on, in GFLOP/s: each
/// thread runs independent FMA chains of that path (enough of them to hide the FMA latency) for about a tenth of
/// a second, the best of five tries; `None` on the portable path.
fn fma_peak(threads: usize) -> Option<f64> {
    // The portable path has no fused multiply-add: its chains would time a product's and a sum's latency.
    let path = moldy_kernels::SimdPath::best();
    // About 0.1 s per try: 640 M FMA instructions whatever the register width.
    (path.name() != "portable").then(|| moldy_kernels::peak::fma_peak(path, threads, 40_000_000, 5))
}

/// "p % of the peak" for a rate, or nothing when the peak is unknown.
fn of_peak(gflops: f64, peak: Option<f64>) -> String {
    peak.map_or(String::new(), |p| {
        format!(" ({:.0} % of the {} peak)", 100.0 * gflops / p, moldy_kernels::SimdPath::best())
    })
}

/// The SIMD paths this process may use, widest first.
fn paths() -> String {
    moldy_kernels::SimdPath::all().iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")
}

/// Which engine a training row ran on: the shallow kernel's path, or libtorch.
fn train_engine(spec: &crate::spec::TrainSpec) -> String {
    crate::model::shallow_kernel_path(spec, 12, 8).map_or("libtorch".into(), |p| format!("{p} kernel"))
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
    let mut rows = vec![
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
    ];
    rows.extend(recordings(quick));
    rows
}

/// Importing a 30-minute recording of 3 topics at 100 Hz (540k messages) from a ROS 1 bag and an MCAP bag into
/// sessions resampled onto 100 Hz, against the same samples read from one CSV file (the baseline, same run).
fn recordings(quick: bool) -> Vec<Measurement> {
    use moldy_recordings::synthetic;
    let per_topic = 180_000u64;
    let dir = std::env::temp_dir().join(format!("moldy-bench-recordings-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let bag = dir.join("long.bag");
    let mcap = dir.join("long.mcap");
    let messages = synthetic::write_ros1(&bag, per_topic);
    synthetic::write_mcap(&mcap, per_topic);
    // The CSV holds what the bag holds, one row per /imu message: its time and the four values read below.
    let mut csv = String::from("time,a,b,q,c\n");
    for k in 0..per_topic {
        let t = 1_700_000_000.0 + k as f64 * 0.01;
        csv += &format!("{t},{},{},{},{}\n", k as f64, k as f64 + 2.0, k as f64, k as f64 * 0.5);
    }
    let csv_file = dir.join("long.csv");
    std::fs::write(&csv_file, &csv).expect("write the CSV");
    let robot: crate::spec::PlantSpec = serde_yaml::from_str(
        "kind: robot\nname: bench\nstates: [{name: a, min: -1.0e9, max: 1.0e9}, {name: b, min: -1.0e9, max: 1.0e9}, \
         {name: q, min: -1.0e9, max: 1.0e9}]\ninputs: [{name: c, min: -1.0e9, max: 1.0e9}]\n",
    )
    .expect("the bench robot");
    let robot = robot.robot();
    let signals = "signals: {a: {topic: /imu, field: 'data[0]'}, b: {topic: /imu, field: 'data[2]'}, q: {topic: \
                   /joints, field: 'position[0]', stamp: header}, c: {topic: /cmd, field: data}}\n";
    let spec = |file: &str, signals: &str| -> crate::spec::RecordingsSpec {
        serde_yaml::from_str(&format!("files: [{file}]\nperiod: 0.01\n{signals}")).expect("the bench recordings")
    };
    let runs = if quick { 2 } else { 5 };
    let time = |file: &str, signals: &str| {
        let spec = spec(file, signals);
        time_runs(runs, || {
            let s = crate::data::read_sessions(&spec, &robot, &dir).expect("the synthetic recording reads");
            std::hint::black_box(s);
        })
    };
    let (bag_median, bag_min) = time("long.bag", signals);
    let (mcap_median, mcap_min) = time("long.mcap", signals);
    let (csv_median, csv_min) = time("long.csv", "");
    let _ = std::fs::remove_dir_all(&dir);
    let row = |name: &str, (median, min): (f64, f64), note: String| Measurement {
        name: name.into(),
        median_s: median,
        min_s: min,
        runs,
        note,
    };
    vec![
        row(
            "data: 30-min ROS 1 bag (540k msgs)",
            (bag_median, bag_min),
            format!(
                "target ≤ 2 s; {messages} messages to 4 signals at 100 Hz; {:.2} × the CSV",
                bag_median / csv_median
            ),
        ),
        row(
            "data: the same as MCAP (zstd)",
            (mcap_median, mcap_min),
            format!("target ≤ 2 s; {:.2} × the CSV", mcap_median / csv_median),
        ),
        row("  baseline: the same samples from CSV", (csv_median, csv_min), format!("{per_topic} rows × 5 columns")),
    ]
}

/// `samples` random grub transitions at 100 Hz, split 80/20 and max-normalized, all draws from `Rng::new(seed)`.
fn random_grub_dataset(samples: usize, key: &str, seed: u64) -> crate::data::Dataset {
    let plant = Grub::default();
    let spec = crate::spec::SimulateSpec {
        generator: Default::default(),
        samples,
        dt: 0.01,
        substeps: 1,
        target: Default::default(),
        normalization: Default::default(),
        validation_fraction: 0.2,
    };
    let mut rng = Rng::new(seed);
    let t = crate::data::simulate(&plant, &spec, &mut rng);
    let meta = crate::data::DatasetMeta {
        format: crate::data::DATASET_FORMAT,
        key: key.into(),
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
        sessions: Vec::new(),
        held_out_sessions: Vec::new(),
    };
    t.into_dataset(meta, 0.2, &mut rng)
}

/// Training at the paper's grub shape: 150k samples (80/20), batch 512, 12 → 1024 → 8 ReLU, Smooth L1, Adam.
/// One lone model per epoch on the kernel against libtorch's autograd (target ≥ 2.5× its speed on AVX2, no less
/// than before on AVX-512), and 20 seeds as one batched ensemble against 20 lone trainings (on a CPU never slower;
/// ≥ 2× the throughput is a GPU's target), all measured in this run.
fn train(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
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
fn epoch_seconds(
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

/// A grub model of the paper's controlled shape (12 → 1024 → 8 ReLU, Δx, max-normalized), trained for `epochs`
/// so that its weights and normalization are realistic.
fn bench_grub_model(epochs: usize) -> crate::model::LearnedModel {
    use crate::spec::{LossMetric, TrainSpec};
    grub_model(&TrainSpec { hidden_nodes: 1024, loss: LossMetric::SmoothL1, epochs, ..Default::default() })
}

/// A grub model trained with `train` on random grub data.
fn grub_model(train: &crate::spec::TrainSpec) -> crate::model::LearnedModel {
    use crate::model::{LearnedModel, ModelCard, CHECKPOINT_FORMAT};
    let plant = Grub::default();
    let dataset = random_grub_dataset(30_000, "bench-nempc", 3);
    let trained =
        crate::model::train(&dataset, train, &[1], tch::Device::Cpu, &mut |_| Vec::new()).expect("bench training runs");
    let b = plant.bounds();
    let card = ModelCard {
        format: CHECKPOINT_FORMAT.into(),
        sizes: trained.network.sizes.clone(),
        activation: train.activation,
        dropout: 0.0,
        target: dataset.meta.target,
        dt: 0.01,
        plant: "grub".into(),
        state_names: dataset.meta.state_names.clone(),
        input_names: dataset.meta.input_names.clone(),
        normalizers: dataset.normalizers.clone(),
        x_min: b.x_min.clone(),
        x_max: b.x_max.clone(),
        u_min: b.u_min.clone(),
        u_max: b.u_max.clone(),
        seed: 1,
        best_epoch: trained.members[0].best_epoch,
        best_val_loss: trained.members[0].best_val_loss,
        dataset_key: "bench-nempc".into(),
        spec_hash: String::new(),
        moldy_version: String::new(),
        state_units: vec![],
        input_units: vec![],
        wraps: vec![],
    };
    LearnedModel::new(trained.network, vec![card]).expect("bench model builds")
}

/// NEMPC at the paper's settings (P = 1000, 500 parents, 200 strangers, H = 50, K = 1, tournament 5) on the grub
/// with a 12 → 1024 → 8 ReLU model: ms per control step for the libtorch path (fp32 and bf16) and the fused CPU
/// kernel, trials in lock-step against as many lone trials, and what bf16 costs in accuracy. Every row is measured
/// in this run; MoLDy's own Python NEMPC is not measured here.
fn nempc(quick: bool, peak: Option<f64>) -> Vec<Measurement> {
    use crate::control::{LearnedRollout, Nempc, Reference, RolloutKernel, RolloutModel};
    use crate::model::LearnedModel;
    use crate::spec::RolloutPrecision;
    let plant = Grub::default();
    let control = crate::spec::ControlSpec::default();
    let layout = crate::plant::Robot::of(&plant);
    let states = control.state_indices(&layout).expect("grub angles");
    let reference =
        Reference::new(&control.reference, &layout, &states, std::path::Path::new(".")).expect("default reference");
    let (nx, nu) = (plant.state_dim(), plant.input_dim());
    let x = plant.default_state();
    let b = plant.bounds();
    let mid = b.u_mid();
    let steps = if quick { 5 } else { 15 };
    let trials = if quick { 4 } else { 20 };
    let base = bench_grub_model(if quick { 1 } else { 3 });
    let n = &control.nempc;
    let flop = 2.0 * base.network.macs_per_sample() as f64 * (n.population * n.horizon * n.generations) as f64;
    let gflops = |secs: f64, trials: usize| flop * trials as f64 / secs / 1e9;
    // The share of that arithmetic the fused kernel does: with one knot a candidate's command is constant over the
    // horizon, so its part of the first layer is computed once per step rather than once per horizon step.
    let (hidden, outputs) = (base.network.sizes[1], nx);
    let done =
        if n.knots == 1 { ((nx + outputs) * hidden) as f64 / base.network.macs_per_sample() as f64 } else { 1.0 };
    // `members` copies of the trained model (each trial its own copy of the weights, as with distinct models).
    let copies = |members: usize| {
        LearnedModel::new(base.network.select(&vec![0; members]), vec![base.cards[0].clone(); members])
            .expect("copies build")
    };
    let controller = |model: LearnedRollout, seed: u64| {
        let seeds: Vec<u64> = (0..model.members() as u64).map(|k| seed + k).collect();
        Nempc::new(Box::new(model), &control, b, &states, &seeds).expect("paper settings are valid")
    };
    let lone = |kernel, precision, seed| controller(LearnedRollout::with(copies(1), kernel, precision), seed);
    let time_groups = |groups: &mut [Vec<Nempc>]| time_groups(groups, steps, &x, &mid, &reference);
    let fused_path = LearnedRollout::new(copies(1)).path_name();
    let half_path = LearnedRollout::with(copies(1), RolloutKernel::Auto, RolloutPrecision::F16).path_name();
    // The libtorch and the fused paths in separate turns: OpenMP's workers spin for a while after libtorch's ops,
    // on the cores a fused step right after them would need.
    let libtorch = time_groups(&mut [
        vec![lone(RolloutKernel::Libtorch, RolloutPrecision::F32, 0)],
        vec![lone(RolloutKernel::Libtorch, RolloutPrecision::Bf16, 0)],
    ]);
    let fused = time_groups(&mut [
        vec![lone(RolloutKernel::Auto, RolloutPrecision::F32, 0)],
        vec![lone(RolloutKernel::Auto, RolloutPrecision::F16, 0)],
    ]);
    let ((lib, lib_min), (bf, bf_min), (fused, fused_min), (half, half_min)) =
        (libtorch[0], libtorch[1], fused[0], fused[1]);
    let lones: Vec<Nempc> = (0..trials as u64).map(|k| lone(RolloutKernel::Auto, RolloutPrecision::F32, k)).collect();
    let many = time_groups(&mut [vec![controller(LearnedRollout::new(copies(trials)), 0)], lones]);
    let ((batch, batch_min), (alone, alone_min)) = (many[0], many[1]);
    // The same on the libtorch path (the one CUDA takes), where lock-step shares each op's fixed cost out.
    let lib_lones: Vec<Nempc> =
        (0..trials as u64).map(|k| lone(RolloutKernel::Libtorch, RolloutPrecision::F32, k)).collect();
    let lib_batched = LearnedRollout::with(copies(trials), RolloutKernel::Libtorch, RolloutPrecision::F32);
    let lib_many = time_groups(&mut [vec![controller(lib_batched, 0)], lib_lones]);
    let ((lib_batch, lib_batch_min), (lib_alone, lib_alone_min)) = (lib_many[0], lib_many[1]);

    // Reduced precision against fp32 over the horizon: `population` constant commands from the default state;
    // the largest error as a fraction of each state's range, beside the fp32 model's own error against the plant.
    let (p, h) = (n.population, n.horizon);
    let commands = plant.sample_inputs(&mut Rng::new(9), p);
    let f32s = |v: &[f64]| tch::Tensor::from_slice(&v.iter().map(|&x| x as f32).collect::<Vec<_>>());
    let x0 = f32s(&x).view([1, 1, nx as i64]).expand([1, p as i64, nx as i64], false);
    let u = f32s(&commands).view([1, p as i64, 1, nu as i64]).expand([1, p as i64, h as i64, nu as i64], false);
    let predict = |kernel, precision| {
        let m = LearnedRollout::with(copies(1), kernel, precision);
        let states = tch::no_grad(|| m.rollout(&x0, &u));
        Vec::<f32>::try_from(&states.contiguous().view([-1])).expect("f32 states")
    };
    let exact = predict(RolloutKernel::Libtorch, RolloutPrecision::F32);
    let worst = |other: &[f32]| -> f64 {
        let mut e: f64 = 0.0;
        for (i, (a, c)) in exact.iter().zip(other).enumerate() {
            let j = i % nx;
            e = e.max((a - c).abs() as f64 / (b.x_max[j] - b.x_min[j]));
        }
        e
    };
    let bf_err = worst(&predict(RolloutKernel::Libtorch, RolloutPrecision::Bf16));
    let half_err = worst(&predict(RolloutKernel::Auto, RolloutPrecision::F16));
    let model_err = {
        let mut truth = x.repeat(p);
        let mut rk = Rk4::new();
        let mut e: f64 = 0.0;
        for step in 0..h {
            rk.step(&plant, &mut truth, &commands, control.period(), control.substeps);
            for (i, t) in truth.iter().enumerate() {
                let (row, j) = (i / nx, i % nx);
                e = e.max((exact[(row * h + step) * nx + j] as f64 - t).abs() / (b.x_max[j] - b.x_min[j]));
            }
        }
        e
    };

    let row = |name: String, (median_s, min_s): (f64, f64), note: String| Measurement {
        name,
        median_s,
        min_s,
        runs: steps,
        note,
    };
    vec![
        row(
            "nempc: libtorch fp32, 1 trial".into(),
            (lib, lib_min),
            format!("{:.1} GFLOP/s (of {:.2} GFLOP per step)", gflops(lib, 1), flop / 1e9),
        ),
        row(
            "nempc: libtorch bf16, 1 trial".into(),
            (bf, bf_min),
            format!(
                "{:.1} GFLOP/s; {:.2}× the fp32 time; state error vs fp32 ≤ {:.1e} of the range over H = {} (the \
                 fp32 model's own vs the plant: {:.1e})",
                gflops(bf, 1),
                bf / lib,
                bf_err,
                n.horizon,
                model_err
            ),
        ),
        row(
            format!("nempc: fused fp32, 1 trial ({fused_path})"),
            (fused, fused_min),
            format!(
                "{}{:.2}× libtorch's speed; {:.1} GFLOP/s nominal, {:.1} computed{}",
                if fused_path == "avx2" { "target ≥ 4× libtorch; " } else { "" },
                lib / fused,
                gflops(fused, 1),
                done * gflops(fused, 1),
                of_peak(done * gflops(fused, 1), peak)
            ),
        ),
        row(
            format!("nempc: fp16, 1 trial ({})", if half_path == "libtorch" { "libtorch fp16" } else { half_path }),
            (half, half_min),
            format!(
                "{:.1} GFLOP/s; {:.2}× the libtorch fp32 time; state error vs fp32 ≤ {:.1e} of the range",
                gflops(half, 1),
                half / lib,
                half_err
            ),
        ),
        row(
            format!("nempc: {trials} trials in lock-step"),
            (batch, batch_min),
            format!(
                "{:.2}× the time of {trials} lone trials (target on a CPU ≤ 1×); {:.1} GFLOP/s nominal, {:.1} \
                 computed{}",
                batch / alone,
                gflops(batch, trials),
                done * gflops(batch, trials),
                of_peak(done * gflops(batch, trials), peak),
            ),
        ),
        row(
            format!("  baseline: {trials} lone trials"),
            (alone, alone_min),
            format!(
                "one after another; {:.1} GFLOP/s nominal, {:.1} computed{}",
                gflops(alone, trials),
                done * gflops(alone, trials),
                of_peak(done * gflops(alone, trials), peak)
            ),
        ),
        row(
            format!("nempc: libtorch, {trials} in lock-step"),
            (lib_batch, lib_batch_min),
            format!(
                "{:.2}× the time of {trials} lone libtorch trials (target on a CPU ≤ 1×); {:.1} GFLOP/s",
                lib_batch / lib_alone,
                gflops(lib_batch, trials)
            ),
        ),
        row(
            format!("  baseline: {trials} lone, libtorch"),
            (lib_alone, lib_alone_min),
            format!("one after another; {:.1} GFLOP/s", gflops(lib_alone, trials)),
        ),
    ]
}

/// Per group, median and min seconds per control step (each controller of the group acting once from state `x`
/// with last command `mid`), after the first step (which draws the first population). The groups take turns
/// step by step, so that load from other processes on this machine hits all of them alike and their ratios hold.
fn time_groups(
    groups: &mut [Vec<crate::control::Nempc>],
    steps: usize,
    x: &[f64],
    mid: &[f64],
    reference: &crate::control::Reference,
) -> Vec<(f64, f64)> {
    use crate::control::Controller;
    let mut ts = vec![Vec::with_capacity(steps); groups.len()];
    for step in 0..=steps {
        for (g, cs) in groups.iter_mut().enumerate() {
            let t0 = Instant::now();
            for c in cs.iter_mut() {
                let k = c.trials();
                let u = c.act(step, step as f64 * 0.01, &x.repeat(k), &mid.repeat(k), reference);
                std::hint::black_box(u.expect("NEMPC acts"));
            }
            if step > 0 {
                ts[g].push(t0.elapsed().as_secs_f64());
            }
        }
    }
    ts.into_iter()
        .map(|mut t| {
            t.sort_by(f64::total_cmp);
            (t[t.len() / 2], t[0])
        })
        .collect()
}

/// The default loss study's own shapes, small and tanh (its tuning picks tanh): 20 seeds of 12 → 128 → 8 on
/// 24,000 rows in batches of 256, and NEMPC at its settings (P = 200, 100 parents, 40 strangers, H = 20) with 20
/// models of one and of two hidden layers of 128 in lock-step, each on moldy's kernels and on libtorch.
fn study(quick: bool) -> Vec<Measurement> {
    use crate::control::{LearnedRollout, Nempc, Reference, RolloutKernel};
    use crate::model::{Engine, LearnedModel};
    use crate::spec::RolloutPrecision;
    use crate::spec::{Activation, LossMetric, TrainSpec};
    let members = if quick { 4 } else { 20 };
    let seeds: Vec<u64> = (0..members as u64).collect();
    let dataset = random_grub_dataset(30_000, "bench-study", 5);
    let spec = TrainSpec {
        hidden_nodes: 128,
        activation: Activation::Tanh,
        loss: LossMetric::SmoothL1,
        batch_size: 256,
        epochs: if quick { 1 } else { 3 },
        ..Default::default()
    };
    let kernel = epoch_seconds(&dataset, &spec, &seeds, Engine::Auto);
    let libtorch = epoch_seconds(&dataset, &spec, &seeds, Engine::Libtorch);

    let plant = Grub::default();
    let mut control = crate::spec::ControlSpec::default();
    (control.nempc.population, control.nempc.parents, control.nempc.strangers, control.nempc.horizon) =
        (200, 100, 40, 20);
    let layout = crate::plant::Robot::of(&plant);
    let states = control.state_indices(&layout).expect("grub angles");
    let reference =
        Reference::new(&control.reference, &layout, &states, std::path::Path::new(".")).expect("default reference");
    let b = plant.bounds();
    let mid = b.u_mid();
    let steps = if quick { 5 } else { 15 };
    let row = |name: String, (median_s, min_s): (f64, f64), runs: usize, note: String| Measurement {
        name,
        median_s,
        min_s,
        runs,
        note,
    };
    let mut nempc_rows = Vec::new();
    for (extra, shape) in [(0, "12 → 128 → 8"), (1, "12 → 128 → 128 → 8")] {
        let model = grub_model(&TrainSpec { extra_hidden_layers: extra, epochs: 1, ..spec.clone() });
        let copies = |n: usize| {
            LearnedModel::new(model.network.select(&vec![0; n]), vec![model.cards[0].clone(); n]).expect("copies build")
        };
        let controller = |n: usize, kernel, seeds: &[u64]| {
            let rollout = LearnedRollout::with(copies(n), kernel, RolloutPrecision::F32);
            Nempc::new(Box::new(rollout), &control, b, &states, seeds).expect("the study's settings are valid")
        };
        let fused = controller(members, RolloutKernel::Auto, &seeds);
        let lib = controller(members, RolloutKernel::Libtorch, &seeds);
        let lones = seeds.iter().map(|&k| controller(1, RolloutKernel::Auto, &[k])).collect();
        let fused_note = format!(" ({})", LearnedRollout::new(copies(1)).path_name());
        let t = time_groups(&mut [vec![fused], vec![lib], lones], steps, &plant.default_state(), &mid, &reference);
        nempc_rows.push(row(
            format!("study: nempc {shape}{fused_note}"),
            t[0],
            steps,
            format!(
                "tanh, {members} in lock-step, P = 200, H = 20; {:.2}× libtorch's speed, {:.2}× the time of \
                 {members} lone trials (medians)",
                t[1].0 / t[0].0,
                t[0].0 / t[2].0
            ),
        ));
        nempc_rows.push(row("  baseline: libtorch".into(), t[1], steps, String::new()));
        nempc_rows.push(row(format!("  baseline: {members} lone"), t[2], steps, "one after another".into()));
    }
    vec![
        row(
            format!("study: train {members} tanh seeds ({})", train_engine(&spec)),
            (kernel, kernel),
            spec.epochs,
            format!("12 → 128 → 8, 24k rows, batch 256; {:.2}× libtorch's speed", libtorch / kernel),
        ),
        row(format!("  baseline: libtorch, {members} seeds"), (libtorch, libtorch), spec.epochs, "autograd".into()),
    ]
    .into_iter()
    .chain(nempc_rows)
    .collect()
}

/// Live NEMPC against the emulated grub over UDP on loopback, in real time, with a 12 → 1024 → 8 model: at 25 Hz
/// with the paper's hardware settings (P = 1000, 300 parents, 100 strangers, tournament 5, H = 30) and at 100 Hz
/// with the simulation settings. Latency runs from a state's arrival to the command planned from it being
/// published (about a period: the loop compensates the delay), jitter is the spread of the publications' offsets
/// from their ticks, and a miss is a solve that did not finish within its period.
fn live(seconds: f64) -> Result<Vec<Measurement>, crate::Error> {
    use crate::live::{jitter, nempc_controller, run_emulator, run_session, LiveTask, Spread};
    use crate::spec::{EmulatorSpec, LiveSpec, NempcSpec, Selection, TournamentSelection};
    use moldy_links::udp::{UdpController, UdpRobot};
    let plant = Grub::default();
    let robot = crate::plant::Robot::of(&plant);
    let hardware = NempcSpec {
        population: 1000,
        parents: 300,
        strangers: 100,
        selection: Selection::Tournament(TournamentSelection { size: 5 }),
        horizon: 30,
        ..NempcSpec::default()
    };
    let cases = [("25 Hz (P 1000, H 30)", 25.0, hardware), ("100 Hz (sim settings)", 100.0, NempcSpec::default())];
    let mut rows = Vec::new();
    for (name, rate, nempc) in cases {
        let control =
            crate::spec::ControlSpec { rate, duration: seconds, command_filter: 0.1, nempc, ..Default::default() };
        let states = control.state_indices(&robot).expect("grub angles");
        let reference = crate::control::Reference::new(&control.reference, &robot, &states, std::path::Path::new("."))
            .map_err(|e| crate::Error::BadInput(e.to_string()))?;
        let live = LiveSpec { hold_start: 0.5, hold_end: 0.2, safe_command: vec![100.0; 4], ..LiveSpec::default() };
        let unreachable = |e: moldy_links::LinkError| crate::Error::from(crate::live::LiveError::Link(e));
        let mut link = UdpController::bind("127.0.0.1:0".parse().expect("address"), None, 8).map_err(unreachable)?;
        let mut robot_link =
            UdpRobot::bind("127.0.0.1:0".parse().expect("address"), link.local_addr(), 4).map_err(unreachable)?;
        let emulator = EmulatorSpec { duration: seconds + 15.0, ..EmulatorSpec::default() };
        let done = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let stop = done.clone();
        let x0 = plant.default_state();
        let handle = std::thread::spawn(move || {
            let plant = Grub::default();
            let stop = || stop.load(std::sync::atomic::Ordering::SeqCst);
            run_emulator(&plant, &emulator, &mut robot_link, &x0, &[100.0; 4], 1, &stop)
        });
        let factory = nempc_controller(bench_grub_model(1), control.clone(), robot.bounds.clone(), states, 7, true);
        let task =
            LiveTask { robot: &robot, control: &control, live: &live, reference: &reference, steps: control.steps() };
        let session = run_session(&task, &mut link, factory, &|| false, &|_| {});
        done.store(true, std::sync::atomic::Ordering::SeqCst);
        let _ = handle.join();
        let session = session?;
        let periods = session.periods.len().saturating_sub(1);
        let latency = Spread::of(session.periods.iter().map(|p| p.latency));
        let solve = Spread::of(session.periods.iter().map(|p| p.solve));
        let stopped =
            session.stopped.as_ref().map(|(k, r)| format!("; STOPPED at period {k}: {r}")).unwrap_or_default();
        rows.push(Measurement {
            name: format!("live {name}: latency"),
            median_s: latency.p50,
            min_s: latency.min,
            runs: latency.count,
            note: format!(
                "p99 {:.2} ms, max {:.2} ms; publish jitter {:.3} ms; {} misses of {periods} periods over {:.0} s{stopped}",
                latency.p99 * 1e3,
                latency.max * 1e3,
                jitter(&session) * 1e3,
                session.misses,
                periods as f64 / rate
            ),
        });
        rows.push(Measurement {
            name: format!("live {name}: solve"),
            median_s: solve.p50,
            min_s: solve.min,
            runs: solve.count,
            // Late solves are dropped unmeasured (the loop publishes the plan instead), so none on time is none.
            note: if solve.count == 0 {
                format!("no solve finished within its period of {:.1} ms", 1e3 / rate)
            } else {
                format!("p99 {:.2} ms, max {:.2} ms, period {:.1} ms", solve.p99 * 1e3, solve.max * 1e3, 1e3 / rate)
            },
        });
    }
    Ok(rows)
}

/// Runs the named benchmarks (all but `live` when none is named) and renders the table; `seconds` is the length
/// of each live row.
pub fn run(which: &[String], quick: bool, seconds: Option<f64>) -> Result<String, crate::Error> {
    const KNOWN: [&str; 5] = ["data", "train", "nempc", "study", "live"];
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
    let path = moldy_kernels::SimdPath::best();
    let peak = (wants("train") || wants("nempc")).then(|| fma_peak(cores)).flatten();
    if let Some(p) = peak {
        let one = fma_peak(1).unwrap_or(f64::NAN);
        rows.push(Measurement {
            name: format!("cpu: fp32 FMA peak ({path})"),
            median_s: 0.0,
            min_s: 0.0,
            runs: 5,
            note: format!("{p:.1} GFLOP/s on {cores} cores, {one:.1} on one ({path} FMA chains, best of 5)"),
        });
    }
    if wants("train") {
        rows.extend(train(quick, peak));
    }
    if wants("nempc") {
        rows.extend(nempc(quick, peak));
    }
    if wants("study") {
        rows.extend(study(quick));
    }
    // Real time, and minutes of it: only when asked for by name.
    if which.iter().any(|w| w == "live") {
        let seconds = seconds.unwrap_or(if quick { 10.0 } else { 60.0 });
        if !(seconds.is_finite() && seconds > 0.0) {
            return Err(crate::Error::BadInput(format!("--seconds {seconds}: must be a positive number")));
        }
        rows.extend(live(seconds)?);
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
    let _ = writeln!(
        s,
        "cpu: {}; cores {cores}, libtorch threads {}",
        crate::util::machine::cpu_description(),
        tch::get_num_threads()
    );
    let _ = writeln!(s, "kernels: {}; paths here: {}", moldy_kernels::summary(), paths());
    Ok(s)
}
