//! The `data` rows: generating the paper's simulated dataset, and importing a long recording from a ROS 1 bag and
//! from MCAP against the same samples from CSV.

use crate::plant::{Grub, Ode, Plant, Rk4};
use crate::util::rng::Rng;

use super::table::Measurement;
use super::timing::time_runs;

/// Data generation at the paper's simulation scale: 150,000 random grub samples, one RK4 step each (target ≤ 1 s).
pub(super) fn data(quick: bool) -> Vec<Measurement> {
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
    rows.extend(soft_arm(quick));
    rows
}

/// 150,000 random samples of the shipped soft arm (MuJoCo, 25 steps of 2 ms each), on one thread and on all, beside
/// the Python `mujoco` package doing the same work on one thread (`bench/mujoco_random.py`, same run).
fn soft_arm(quick: bool) -> Vec<Measurement> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let n = if quick { 15_000 } else { 150_000 };
    let missing = |why: String| {
        vec![Measurement {
            name: format!("data: {n} soft-arm samples (MuJoCo)"),
            median_s: f64::NAN,
            min_s: f64::NAN,
            runs: 0,
            note: why,
        }]
    };
    let source = match crate::spec::SpecSource::read(&root.join("experiments/soft_arm.yaml")) {
        Ok(s) => s,
        Err(e) => return missing(format!("skipped: {e}")),
    };
    let spec = match source.load() {
        Ok(s) => s,
        Err(e) => return missing(format!("skipped: {e}")),
    };
    let (Some(plant), crate::spec::DataSpec::Simulate(data)) = (spec.plant.simulator(), &spec.data) else {
        return missing("skipped: the soft arm's spec has no simulated data".into());
    };
    let generate = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().expect("a thread pool");
        let data = crate::spec::SimulateSpec { samples: n, ..data.clone() };
        time_runs(1, || {
            pool.install(|| std::hint::black_box(crate::data::simulate(plant.as_ref(), &data, &mut Rng::new(0))));
        })
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let one = generate(1);
    let all = generate(cores);
    let python = root.join(".venv/bin/python");
    let model = root.join("assets/soft_arm/soft_arm.xml");
    let script = root.join("bench/mujoco_random.py");
    let substeps = match &spec.plant {
        crate::spec::PlantSpec::Mujoco(m) => m.substeps,
        _ => 1,
    };
    let baseline = std::process::Command::new(&python)
        .arg(&script)
        .arg(&model)
        .args([n.to_string(), substeps.to_string()])
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse::<f64>().ok());
    let row = |name: String, (median, min): (f64, f64), runs: usize, note: String| Measurement {
        name,
        median_s: median,
        min_s: min,
        runs,
        note,
    };
    let per = |s: f64| s / n as f64 * 1e6;
    let versus = |s: f64| baseline.map_or(String::new(), |b| format!("; {:.2} × the Python package", s / b));
    let mut rows = vec![
        row(
            format!("data: {n} soft-arm samples (MuJoCo)"),
            one,
            1,
            format!("1 thread, {substeps} MuJoCo steps each: {:.1} µs/sample{}", per(one.0), versus(one.0)),
        ),
        row(format!("  the same on {cores} threads"), all, 1, format!("{:.1} µs/sample{}", per(all.0), versus(all.0))),
    ];
    rows.push(match baseline {
        Some(b) => row(
            "  baseline: Python mujoco, 1 thread".into(),
            (b, b),
            1,
            format!("bench/mujoco_random.py: {:.1} µs/sample", per(b)),
        ),
        None => row(
            "  baseline: Python mujoco, 1 thread".into(),
            (f64::NAN, f64::NAN),
            0,
            format!("skipped: {} could not run {}", python.display(), script.display()),
        ),
    });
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
