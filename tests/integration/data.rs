//! Datasets from every source: simulation (the grub's pressure law, input schedules replayed), recorded CSV files
//! and ROS bags, and the `data` command; bad files refused naming the file, row and column, or topic, field and
//! time.

use std::path::Path;

use crate::common::*;

#[test]
fn data_command_summarizes_and_numpy_layout_is_complete() {
    let dir = Scratch::new();
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/quickstart.yaml");
    let run = moldy_in(&dir.0, &["data", spec, "--results", "out", "--set", "data.generator.kind=step"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("source step"), "{}", run.stdout);
    assert!(run.stdout.contains("(contiguous blocks)"), "{}", run.stdout);
    assert!(run.stdout.contains("theta_dot") && run.stdout.contains("coverage"), "{}", run.stdout);
    let names: Vec<String> =
        dir.files().iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    for f in ["manifest.json", "normalization.json", "train_inputs.npy", "train_targets.npy", "validation_inputs.npy"] {
        assert!(names.iter().any(|n| n == f), "{f} missing from {names:?}");
    }
    assert!(!names.iter().any(|n| n.contains("tmp")), "temporary files left: {names:?}");
}

fn file_spec(path: &str, extra: &str) -> String {
    format!(
        "name: rec\nplant: {{kind: pendulum}}\ndata:\n  source: file\n  path: {path}\n  states: [theta_dot, theta]\n  inputs: [torque]\n  time_column: time\n  period: 0.02\n{extra}"
    )
}

#[test]
fn recorded_csv_imports_as_a_sequential_dataset() {
    let dir = Scratch::new();
    dir.write("spec.yaml", &file_spec(&fixture("pendulum_log.csv"), "  stride: 2\n"));
    let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    // 201 recorded rows, 2 ahead: 199 transitions; 2 of 10 blocks (19 or 20 rows each) held out; the model step
    // is 2 × 0.02 s.
    assert!(run.stdout.contains("dt 0.04 s"), "{}", run.stdout);
    let ok = ["rows: 160 train, 39 validation", "rows: 159 train, 40 validation", "rows: 161 train, 38 validation"];
    assert!(ok.iter().any(|r| run.stdout.contains(r)), "{}", run.stdout);
    assert!(run.stdout.contains("(contiguous blocks)"), "{}", run.stdout);
}

#[test]
fn bad_data_files_are_refused_naming_file_row_and_column() {
    let cases: &[(&str, &str, &str)] = &[
        (
            "nan.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,nan,0.1,0\n",
            "nan.csv: row 3, column `theta_dot`: NaN is not a finite number",
        ),
        (
            "ragged.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,0,0.1\n",
            "ragged.csv: row 3: expected 4 columns, found 3",
        ),
        ("empty.csv", "", "empty.csv: the file holds no data rows"),
        (
            "time.csv",
            "time,theta_dot,theta,torque\n0,0,0.1,0\n0.02,0,0.1,0\n0.01,0,0.1,0\n",
            "time.csv: row 4, column `time`: time does not increase",
        ),
        (
            "cols.csv",
            "time,omega,theta,torque\n0,0,0.1,0\n0.02,0,0.1,0\n",
            "column `theta_dot` named by `data.states` is not in the file",
        ),
    ];
    for (name, text, expected) in cases {
        let dir = Scratch::new();
        let data = dir.write(name, text);
        dir.write("spec.yaml", &file_spec(data.to_str().unwrap(), ""));
        let before = dir.files();
        let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
        assert_eq!(run.code, 2, "{name}: {}", run.stderr);
        assert!(run.stderr.contains(expected), "{name}: expected {expected:?}, got {}", run.stderr);
        assert_eq!(dir.files(), before, "{name}: nothing may be written");
        assert!(!dir.0.join("out").exists());
    }
    let dir = Scratch::new();
    dir.write("spec.yaml", &file_spec("missing.csv", ""));
    let run = moldy_in(&dir.0, &["data", "spec.yaml", "--results", "out"]);
    assert_eq!(run.code, 2);
    assert!(
        run.stderr.contains("read data file ./missing.csv") || run.stderr.contains("missing.csv: No such file"),
        "{}",
        run.stderr
    );
    let wrong_dims = refused(&file_spec("x.csv", "").replace("[theta_dot, theta]", "[theta]"), &[]);
    assert!(
        wrong_dims.stderr.contains("data.states: 1 columns listed, the pendulum plant has 2 states (theta_dot, theta)"),
        "{}",
        wrong_dims.stderr
    );
}

#[test]
fn simulate_writes_named_columns_that_follow_the_pressure_law() {
    let dir = Scratch::new();
    let mut cmds = String::from("p0_cmd,p1_cmd,p2_cmd,p3_cmd\n");
    for _ in 0..50 {
        cmds.push_str("250,250,100,100\n");
    }
    dir.write("cmds.csv", &cmds);
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/loss_study.yaml");
    let run = moldy_in(&dir.0, &["simulate", spec, "--commands", "cmds.csv", "--out", "traj.csv", "--dt", "0.02"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let text = std::fs::read_to_string(dir.0.join("traj.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next().unwrap(), "time,p0,p1,p2,p3,u_dot,v_dot,u,v,p0_cmd,p1_cmd,p2_cmd,p3_cmd");
    let last: Vec<f64> = text.lines().last().unwrap().split(',').map(|c| c.parse().unwrap()).collect();
    assert_eq!(text.lines().count(), 52);
    assert!((last[0] - 1.0).abs() < 1e-12);
    // ṗ = α (p_cmd − p), α = 2.856/s, from 200 kPa: p0(1 s) = 250 − 50 e^{−2.856}.
    let expected = 250.0 - 50.0 * (-2.856f64).exp();
    assert!((last[1] - expected).abs() < 1e-4, "{} vs {expected}", last[1]);
    let bad = moldy_in(&dir.0, &["simulate", spec, "--commands", "cmds.csv", "--out", "t2.csv", "--x0", "1,2"]);
    assert_eq!(bad.code, 2);
    assert!(bad.stderr.contains("2 values given, the grub plant has 8 states"), "{}", bad.stderr);
    assert!(!dir.0.join("t2.csv").exists());
}

/// A one-state, one-input robot read from `file`: both signals from `topic`'s `field`.
fn probe_spec(file: &str, topic: &str, field: &str, extra: &str) -> String {
    format!(
        "name: probe\nplant:\n  kind: robot\n  name: probe\n  states: [{{name: x, min: -1.0e9, max: 1.0e9}}]\n  \
         inputs: [{{name: c, min: -1.0e9, max: 1.0e9}}]\ndata:\n  source: recordings\n  files: [{file}]\n  \
         period: 0.5\n  signals:\n    x: {{topic: {topic}, field: \"{field}\"}}\n    c: {{topic: {topic}, field: \"{field}\"}}\n{extra}"
    )
}

#[test]
fn bad_recordings_are_refused_naming_file_topic_field_and_time() {
    let readers = |name: &str| fixture(&format!("readers/{name}"));
    let cases: Vec<(String, Vec<&str>)> = vec![
        (
            probe_spec(&readers("ros1.bag"), "/nope", "data[0]", ""),
            vec![
                "ros1.bag: no topic `/nope`",
                "/arm (rad_msgs/BellowsArmState)",
                "/array (std_msgs/Float64MultiArray)",
            ],
        ),
        (
            probe_spec(&readers("ros2.mcap"), "/array", "nosuch[0]", ""),
            vec!["ros2.mcap: topic `/array`", "has no numeric field `nosuch[0]`", "data[i]"],
        ),
        (
            probe_spec(&readers("problems.mcap"), "/raw", "data", ""),
            vec!["problems.mcap: topic `/raw`", "has no message definition in the file"],
        ),
        (
            probe_spec(&readers("backwards.bag"), "/x", "data", ""),
            vec!["backwards.bag: topic `/x`", "comes before the previous one"],
        ),
        (probe_spec(&readers("nan.mcap"), "/x", "data", ""), vec!["nan.mcap: topic `/x`: field `data` is NaN at"]),
        (
            probe_spec(&readers("ros1.bag"), "/array", "data[0]", "").replace("period: 0.5", "period: 100.0"),
            vec!["ros1.bag: no stretch of the recording is long enough for one transition"],
        ),
        (
            probe_spec(&readers("ros1.bag"), "/array", "data[0]", "")
                .replace("max: 1.0e9}]\n  inputs", "max: 0.001}]\n  inputs"),
            vec![
                "ros1.bag: `x` (topic /array field data[0]) lies outside its bounds [-1000000000, 0.001]",
                "% of its samples",
            ],
        ),
    ];
    for (spec, expected) in &cases {
        for command in ["data", "run"] {
            let dir = Scratch::new();
            dir.write("spec.yaml", spec);
            let before = dir.files();
            let run = moldy_in(&dir.0, &[command, "spec.yaml", "--results", "out"]);
            assert_eq!(run.code, 2, "{command} {spec}: {}", run.stderr);
            for e in expected {
                assert!(run.stderr.contains(e), "{command}: expected {e:?} in:\n{}", run.stderr);
            }
            assert_eq!(dir.files(), before, "{command}: nothing may be written");
        }
    }
    // A signal without a topic in a bag is caught by validation, naming the signals.
    let run = refused(&probe_spec("a.bag", "/x", "data", "").replace("    c: {topic: /x, field: \"data\"}\n", ""), &[]);
    assert!(run.stderr.contains("a bag's signals need a `topic` and `field` each; none for c"), "{}", run.stderr);
}

#[test]
fn the_shipped_robot_study_learns_from_bags_and_validates_on_a_held_out_session() {
    let dir = Scratch::new();
    let spec = format!("{}/experiments/grub_from_bags.yaml", env!("CARGO_MANIFEST_DIR"));
    let out = dir.0.join("out");
    let quick = ["--set", "train.epochs=8", "--set", "train.seeds=2", "--set", "study.levels=[mse]"];
    let mut args = vec!["run", spec.as_str(), "--results", out.to_str().unwrap()];
    args.extend_from_slice(&quick);
    let run = moldy_in(&dir.0, &args);
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    assert!(run.stdout.contains("control   skipped: the robot `grub` is declared by its signals"), "{}", run.stdout);
    // Three sessions; session_b (60 s at 50 Hz) is held out whole and validated open-loop over its 2999 steps.
    let models = moldy_in(&dir.0, &["query", "--results", "out", "--format", "csv", "models"]);
    assert_eq!(models.code, 0, "{}", models.stderr);
    let rows: Vec<&str> = models.stdout.lines().skip(1).collect();
    assert_eq!(rows.len(), 2, "{}", models.stdout);
    for row in &rows {
        let open_loop: f64 = row.split(',').nth(8).unwrap().parse().expect("an open-loop IAE");
        assert!(open_loop.is_finite() && open_loop > 0.0, "{row}");
    }
    let steps = sql(&dir.0, "SELECT DISTINCT horizon_steps FROM open_loop");
    assert_eq!(steps, ["2999"]);
    let status = moldy_in(&dir.0, &["status", "--results", "out"]);
    assert!(status.stdout.contains("control skipped by the latest run: the robot `grub`"), "{}", status.stdout);
    assert!(out.join("figures/grub_from_bags/open_loop.png").exists());
    // The held-out session as moldy resampled it from the bag matches the noise-free trajectory the fixture script
    // simulated (truth_session_b.csv): within the sensor noise (σ 0.002 rad, 0.5 kPa, smoothed) and the ~1 ms
    // between the bag's first receive time and its first header stamp.
    let held = std::fs::read_dir(out.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().path().join("held_out.npy"))
        .next()
        .unwrap();
    let (cols, values) = read_npy_f64(&held);
    assert_eq!(cols, 2 + 8 + 4);
    let truth = std::fs::read_to_string(fixture("grub-bags/truth_session_b.csv")).unwrap();
    let header: Vec<&str> = truth.lines().next().unwrap().split(',').collect();
    let rows: Vec<Vec<f64>> =
        truth.lines().skip(1).map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
    let at = |name: &str, t: f64| {
        let c = header.iter().position(|h| *h == name).unwrap();
        let k = ((t / 0.02).floor() as usize).min(rows.len() - 2);
        let f = (t - rows[k][0]) / (rows[k + 1][0] - rows[k][0]);
        rows[k][c] * (1.0 - f) + rows[k + 1][c] * f
    };
    for (name, col, mean_tol, max_tol) in [("u", 8, 0.004, 0.03), ("v", 9, 0.004, 0.03), ("p0", 2, 1.0, 6.0)] {
        let errors: Vec<f64> = values.chunks(cols).map(|r| (r[col] - at(name, r[1])).abs()).collect();
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        let max = errors.iter().copied().fold(0.0, f64::max);
        assert!(errors.len() > 2900, "{}", errors.len());
        assert!(mean < mean_tol && max < max_tol, "{name}: mean error {mean}, max {max}");
    }
}

/// The shape and values of a 2-D little-endian f64 `.npy` file, read the plain way.
fn read_npy_f64(path: &Path) -> (usize, Vec<f64>) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    assert!(header.contains("'<f8'"), "{header}");
    let shape = header.split("'shape': (").nth(1).unwrap().split(')').next().unwrap();
    let cols: usize = shape.split(',').nth(1).unwrap().trim().parse().unwrap();
    let values = bytes[10 + len..].chunks(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
    (cols, values)
}

#[test]
fn a_schedule_steps_every_input_within_bounds_and_simulate_replays_it() {
    let dir = Scratch::new();
    let spec = format!("{}/experiments/grub_from_bags.yaml", env!("CARGO_MANIFEST_DIR"));
    let limits = "schedule.limits=[{inputs: [p0_cmd, p1_cmd], max_difference: 60.0}]";
    let run =
        moldy_in(&dir.0, &["schedule", &spec, "--out", "cmds.csv", "--set", "schedule.duration=60", "--set", limits]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    assert!(run.stdout.contains("3000 rows of 4 inputs"), "{}", run.stdout);
    let text = std::fs::read_to_string(dir.0.join("cmds.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("time,p0_cmd,p1_cmd,p2_cmd,p3_cmd"));
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split(',').map(|c| c.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), 3000);
    assert!((rows[1][0] - 0.02).abs() < 1e-12);
    // Steady 2 s at the spec's steady command at both ends; in between, every value within [0, 275] and the pair
    // within 60 kPa of each other.
    for r in rows[..100].iter().chain(&rows[2900..]) {
        assert_eq!(&r[1..], &[200.0; 4]);
    }
    assert!(rows.iter().all(|r| r[1..].iter().all(|v| (0.0..=275.0).contains(v))));
    assert!(rows.iter().all(|r| (r[1] - r[2]).abs() <= 60.0 + 1e-9));
    let changes = rows.windows(2).filter(|w| w[1][3] != w[0][3]).count();
    assert!((8..=60).contains(&changes), "p2_cmd changed {changes} times in 56 s of 1–5 s holds");
    // The same file drives the simulated grub at its own period (no --dt): a trajectory of 3000 steps of 0.02 s.
    dir.write("grub.yaml", "name: g\nplant: {kind: grub}\ndata: {source: simulate, samples: 100, dt: 0.01}\n");
    let sim = moldy_in(&dir.0, &["simulate", "grub.yaml", "--commands", "cmds.csv", "--out", "traj.csv"]);
    assert_eq!(sim.code, 0, "{}", sim.stderr);
    assert!(sim.stdout.contains("3000 steps of 0.02 s"), "{}", sim.stdout);
    // A robot has no simulator to replay it on: refused, naming why.
    let robot = moldy_in(&dir.0, &["simulate", &spec, "--commands", "cmds.csv", "--out", "x.csv"]);
    assert_eq!(robot.code, 2);
    assert!(robot.stderr.contains("has no simulator"), "{}", robot.stderr);
    assert!(!dir.0.join("x.csv").exists());
}
