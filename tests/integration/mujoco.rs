//! MuJoCo plants through the command line: specs naming a model that cannot run are refused before anything is
//! written; a pendulum model goes through every stage of a study (data, training, validation, PID and NEMPC on
//! MuJoCo itself); the soft arm steps as the Python `mujoco` package steps it; and `moldy live` controls the
//! emulated arm over UDP.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::common::*;

/// The MJCF fixture `name` under `tests/data/mujoco/`.
fn mjcf(name: &str) -> String {
    std::fs::read_to_string(fixture(&format!("mujoco/{name}"))).unwrap()
}

/// A spec of the MuJoCo pendulum (`pendulum.xml` beside it), `extra` appended.
fn pendulum_spec(plant_extra: &str, extra: &str) -> String {
    format!(
        "name: mjp\nplant:\n  kind: mujoco\n  model: pendulum.xml\n  substeps: 20\n  states:\n    - \
         {{joint_velocity: theta, unit: rad/s, min: -12.0, max: 12.0}}\n    - {{joint: theta, unit: rad, min: -3.0, \
         max: 3.0}}\n  inputs:\n    - {{actuator: torque, unit: N·m}}\n{plant_extra}data: {{source: simulate, \
         samples: 600, dt: 0.02}}\n{extra}"
    )
}

#[test]
fn mujoco_specs_that_cannot_run_are_refused_naming_the_file_and_the_cause() {
    let table: &[(String, &str)] = &[
        (pendulum_spec("", "").replace("pendulum.xml", "missing.xml"), "spec.yaml:4:10: plant.model: missing.xml: No such file"),
        (pendulum_spec("", "").replace("pendulum.xml", "broken.xml"), "plant.model: broken.xml: MuJoCo rejects the model: model load failed: Error: unknown transmission target 'nonexistent' for actuator id = 0\nElement name 'm', id 0, line 9"),
        (pendulum_spec("", "").replace("pendulum.xml", "no_actuators.xml"), "plant.model: no_actuators.xml: the model has no actuators, so nothing can drive it"),
        (pendulum_spec("", "").replace("joint: theta,", "joint: elbow,"), "spec.yaml:8:15: plant.states.1.joint: the model has no joint named `elbow` (joints: theta)"),
        (pendulum_spec("", "").replace("actuator: torque", "actuator: thrust"), "plant.inputs.0.actuator: the model has no actuator named `thrust` (actuators: torque)"),
        (pendulum_spec("", "").replace("unit: N·m}", "unit: N·m, max: 5.0}"), "plant.inputs.0.actuator: [-2, 5] reaches outside actuator `torque`'s ctrlrange [-2, 2]"),
        (pendulum_spec("", "").replace("{joint: theta,", "{joint: theta, sensor: theta_sensor,"), "plant.states.1: name exactly one of joint, joint_velocity, tendon, tendon_velocity, activation, sensor (given: joint, sensor)"),
        (pendulum_spec("", "").replace("{joint: theta,", "{activation: torque,"), "plant.states.1.activation: actuator `torque` has no activation"),
        (pendulum_spec("", "").replace("dt: 0.02", "dt: 0.01"), "data.dt: 0.01 s is not `plant.substeps` (20) MuJoCo steps of the model's timestep 0.001 s (0.02 s)"),
        (pendulum_spec("", "control: {rate: 300}\n"), "control.rate: a period of 0.0033333333333333335 s is not a whole number of the model's 0.001 s MuJoCo timesteps"),
        (pendulum_spec("", "emulator: {vary_params_percent: 5}\n"), "emulator.vary_params_percent: a MuJoCo model's parameters are its MJCF file's"),
        (pendulum_spec("", "control: {states: [theta], pid: {joints: [{state: theta, plus: torque}]}}\n"), "control.pid.joints.0.plus: `torque` is not an input of the pendulum plant (inputs: torque_cmd)"),
        (pendulum_spec("  name: p\n", "").replace("unit: rad/s,", "name: theta, unit: rad/s,"), "plant.states.1.name: `theta` names two signals"),
    ];
    for (spec, expected) in table {
        let run = refused_in(spec.as_bytes(), &["validate", "spec.yaml"], 60, |dir| {
            for name in ["pendulum.xml", "broken.xml", "no_actuators.xml"] {
                dir.write(name, &mjcf(name));
            }
        });
        assert!(run.stderr.contains(expected), "expected `{expected}` in:\n{}\nfor:\n{spec}", run.stderr);
    }
    // `moldy run` refuses the same way, before it creates a results directory.
    let spec = pendulum_spec("", "").replace("joint: theta,", "joint: elbow,");
    let run = refused_in(spec.as_bytes(), &["run", "spec.yaml", "--results", "out"], 60, |dir| {
        dir.write("pendulum.xml", &mjcf("pendulum.xml"));
    });
    assert!(run.stderr.contains("no joint named `elbow`"), "{}", run.stderr);
}

#[test]
fn a_mujoco_pendulum_study_runs_every_stage_and_plans_on_mujoco_itself() {
    let dir = Scratch::new();
    dir.write("pendulum.xml", &mjcf("pendulum.xml"));
    let control = "train: {hidden_nodes: 32, epochs: 4, seeds: 2, batch_size: 64}\nvalidate: {steps: 50}\ncontrol:\n  \
                   rate: 50\n  duration: 1.0\n  states: [theta]\n  reference: {kind: steps, points: [[0.0], [0.2]], \
                   hold: 0.5}\n  nempc: {population: 40, parents: 20, strangers: 8, horizon: 8, q: [1.0], r: [0.0]}\n  \
                   pid: {tune: false, kp: 20, ki: 0, kd: 2, joints: [{state: theta, plus: torque_cmd}]}\n";
    dir.write("spec.yaml", &pendulum_spec("", control));
    let run = moldy_within(&dir.0, &["run", "spec.yaml", "--device", "cpu", "--results", "out"], &[], seconds(600.0));
    assert_eq!(run.code, 0, "{}\n{}", run.stdout, run.stderr);
    let trials = db(&dir.0, "SELECT controller, state, steps FROM control_trials ORDER BY controller, id");
    assert_eq!(trials[0], "analytical,ok,50", "{trials:?}");
    assert_eq!(trials.len(), 4, "analytical, two learned models and the PID: {trials:?}");
    assert!(trials.iter().any(|t| t == "pid,ok,50"), "{trials:?}");
    // NEMPC on MuJoCo holds the pendulum near the reference: its IAE is far below a fallen pendulum's (hundreds).
    let iae = db(&dir.0, "SELECT total_iae FROM control_trials WHERE controller = 'analytical'");
    let iae: f64 = iae[0].parse().unwrap();
    assert!(iae.is_finite() && iae < 10.0, "analytical NEMPC on MuJoCo: IAE {iae}");
    // The model cards (in each checkpoint's header) name the MuJoCo plant's signals.
    let checkpoints: Vec<PathBuf> = Scratch::files_under(&dir.0.join("out/models"))
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    assert_eq!(checkpoints.len(), 2, "{checkpoints:?}");
    let header = String::from_utf8_lossy(&std::fs::read(&checkpoints[0]).unwrap()).into_owned();
    assert!(header.contains("theta_dot") && header.contains("torque_cmd"), "{}", &header[..header.len().min(2000)]);
}

/// Steps `model` in the Python `mujoco` package from its first keyframe or reference pose, holding each row of
/// commands `substeps` steps, and prints per row the activations, the fixed tendons' velocities and lengths (after
/// `mj_forward`, as moldy records them).
const PYTHON_ARM: &str = r#"
import sys
import mujoco
import numpy as np

model = mujoco.MjModel.from_xml_path(sys.argv[1])
substeps = int(sys.argv[3])
data = mujoco.MjData(model)
mujoco.mj_forward(model, data)
commands = np.loadtxt(sys.argv[2], delimiter=",", skiprows=1, ndmin=2)

def state():
    return list(data.act) + list(data.ten_velocity) + list(data.ten_length)

print(",".join(repr(float(v)) for v in state()))
for row in commands:
    data.ctrl[:] = row
    for _ in range(substeps):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    print(",".join(repr(float(v)) for v in state()))
"#;

fn python() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python")
}

/// Why the Python `mujoco` package cannot be run here, if it cannot.
fn no_python_mujoco() -> Option<String> {
    match Command::new(python())
        .args(["-c", "import mujoco; assert mujoco.__version__ == '3.17.0', mujoco.__version__"])
        .output()
    {
        Err(e) => Some(format!("cannot run {}: {e}", python().display())),
        Ok(o) if !o.status.success() => {
            Some(format!("no mujoco 3.17.0 in .venv: {}", String::from_utf8_lossy(&o.stderr).trim()))
        }
        Ok(_) => None,
    }
}

#[test]
fn the_soft_arm_steps_through_moldy_as_the_python_mujoco_package_steps_it() {
    const TEST: &str = "mujoco::the_soft_arm_steps_through_moldy_as_the_python_mujoco_package_steps_it";
    let dir = Scratch::new();
    // 80 rows of 12 chamber commands that swing every joint both ways and saturate some chambers.
    let mut csv: String =
        (0..3).flat_map(|j| (0..4).map(move |c| format!("j{j}_p{c}_cmd"))).collect::<Vec<_>>().join(",");
    csv.push('\n');
    for r in 0..80 {
        let row: Vec<String> = (0..12)
            .map(|i| {
                format!("{}", (200.0 + 230.0 * ((r as f64) * 0.11 * (1.0 + i as f64 * 0.3)).sin()).clamp(0.0, 400.0))
            })
            .collect();
        csv.push_str(&row.join(","));
        csv.push('\n');
    }
    let commands = dir.write("commands.csv", &csv);
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/soft_arm.yaml");
    let run = moldy_in(&dir.0, &["simulate", spec, "--commands", "commands.csv", "--out", "moldy.csv"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
    let ours: Vec<Vec<f64>> = std::fs::read_to_string(dir.0.join("moldy.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').skip(1).take(24).map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(ours.len(), 81);
    let swing = ours.iter().map(|r| r[18].abs()).fold(0.0, f64::max);
    assert!(swing > 0.3, "the first joint swings: {swing}");
    if let Some(reason) = no_python_mujoco() {
        return skipped(TEST, &reason);
    }
    let model = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/soft_arm/soft_arm.xml");
    let out = Command::new(python()).args(["-c", PYTHON_ARM, model]).arg(&commands).arg("25").output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let theirs: Vec<Vec<f64>> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(theirs.len(), 81);
    for (step, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            // The same library steps the same model: equal to rounding in the last bits of the tendons' sums.
            assert!((x - y).abs() <= 1e-12 * (1.0 + y.abs()), "step {step}, state {i}: moldy {x}, mujoco {y}");
        }
    }
}

/// Two distinct free loopback UDP ports: moldy's and the robot's.
fn free_ports() -> (u16, u16) {
    let bind = || std::net::UdpSocket::bind("127.0.0.1:0").expect("a free port");
    let (a, b) = (bind(), bind());
    let port = |s: &std::net::UdpSocket| s.local_addr().expect("bound").port();
    (port(&a), port(&b))
}

#[test]
fn live_pid_controls_the_emulated_soft_arm_over_udp() {
    let dir = Scratch::new();
    let (listen, robot) = free_ports();
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/experiments/soft_arm.yaml")).unwrap();
    let arm = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/soft_arm/soft_arm.xml");
    let spec = shipped.replace("../assets/soft_arm/soft_arm.xml", arm).replace("    kp: 100.0", "    kp: 25.0\n    ki: 600.0\n    kd: 8.0").replace("tune: true", "tune: false")
        + &format!(
            "live:\n  link: {{kind: udp, listen: \"127.0.0.1:{listen}\", robot: \"127.0.0.1:{robot}\"}}\n  connect_timeout: 5\n  \
             stale_periods: 10\n  hold_start: 0.2\n  hold_end: 0.2\n"
        );
    dir.write("spec.yaml", &spec);
    moldy::store::Store::open(dir.0.join("out/moldy.sqlite")).expect("a new results database");
    let live = ["live", "spec.yaml", "--pid", "--results", "out"];
    let emulate = ["emulate", "spec.yaml", "--duration", "20"];
    let run = std::thread::scope(|scope| {
        let run = scope.spawn(|| moldy_within(&dir.0, &live, &[], seconds(60.0)));
        std::thread::sleep(seconds(0.3));
        let _emulator = spawn_moldy(&dir.0, "emulator.log", &emulate, &[]);
        run.join().unwrap()
    });
    let log = std::fs::read_to_string(dir.0.join("emulator.log")).unwrap_or_default();
    assert_eq!(run.code, 0, "{}\n{}\nemulator:\n{log}", run.stdout, run.stderr);
    assert!(!run.stdout.contains("STOPPED"), "{}", run.stdout);
    assert_eq!(db(&dir.0, "SELECT controller, state, steps FROM control_trials"), ["pid,ok,120"]);
    // The PID moves every joint angle towards its steps: Σ|e| of the six angles over the 120 periods, far below
    // what holding still scores (Σ|r| = 136).
    let iae: f64 = db(&dir.0, "SELECT total_iae FROM control_trials")[0].parse().unwrap();
    assert!(iae.is_finite() && iae < 70.0, "live PID on the emulated arm: IAE {iae}\n{}", run.stdout);
}
