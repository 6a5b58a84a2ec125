//! Specs that `moldy validate` refuses, each problem located (`file:line:col: key.path: message`), with exit
//! code 2 and nothing written; `--set` applied like the file; and the shipped experiments, which validate.

use crate::common::*;

#[test]
fn shipped_experiments_validate() {
    for name in ["quickstart", "loss_study", "loss_study_paper", "controller_study", "soft_arm"] {
        let run = moldy(&["validate", &format!("experiments/{name}.yaml")]);
        assert_eq!(run.code, 0, "{name}: {}", run.stderr);
        assert!(run.stdout.contains(&format!("experiment `{name}`")), "{}", run.stdout);
    }
}

#[test]
fn unknown_key_is_located_with_allowed_keys() {
    let run = refused(
        "name: demo\nplant:\n  kind: pendulum\n  lenght: 2.0\ndata:\n  source: simulate\n  samples: 100\n",
        &[],
    );
    assert!(
        run.stderr
            .contains("spec.yaml:4:3: plant.lenght: unknown field `lenght` (allowed: mass, length, damping, gravity)"),
        "{}",
        run.stderr
    );
}

#[test]
fn wrong_type_is_located_at_the_value() {
    let run = refused("name: demo\nplant: {kind: pendulum}\ndata:\n  source: simulate\n  samples: many\n", &[]);
    assert!(run.stderr.contains("spec.yaml:5:12: data.samples: invalid type: string \"many\""), "{}", run.stderr);
}

#[test]
fn missing_required_field_names_its_path() {
    let run = refused("name: demo\nplant: {kind: pendulum}\ndata:\n  source: simulate\n  dt: 0.01\n", &[]);
    assert!(run.stderr.contains("spec.yaml:3:1: data.samples: missing required field"), "{}", run.stderr);
}

#[test]
fn three_problems_give_three_located_messages() {
    let spec = "name: demo\nplant:\n  kind: grub\n  masss: 5.0\n  height: tall\ndata:\n  source: simulate\n";
    let run = refused(spec, &[]);
    let errors: Vec<&str> = run.stderr.lines().filter(|l| l.starts_with("error: spec.yaml:")).collect();
    assert_eq!(errors.len(), 3, "{}", run.stderr);
    assert!(errors[0].starts_with("error: spec.yaml:4:3: plant.masss: unknown field"), "{}", errors[0]);
    assert!(errors[1].starts_with("error: spec.yaml:5:11: plant.height: invalid type"), "{}", errors[1]);
    assert!(errors[2].starts_with("error: spec.yaml:6:1: data.samples: missing required field"), "{}", errors[2]);
    assert!(run.stderr.contains("the spec has 3 problems; nothing was run"));
}

#[test]
fn bad_inputs_are_refused_with_precise_messages() {
    let table: &[(&str, &[&str], &str)] = &[
        ("name: x\nplant: [kind\n", &[], "spec.yaml:3:1: malformed YAML"),
        ("", &[], "spec.yaml:1:1: name: missing required field"),
        ("- a\n- b\n", &[], "the spec must be a mapping"),
        ("name: x\nplant: {kind: robott}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:15: plant.kind: unknown variant `robott` (allowed: grub, pendulum, robot, mujoco)"),
        ("name: x\nplant: {kind: robot}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:1: plant.states: missing required field"),
        (&robot("[{name: a, min: 1, max: 1}]", "[{name: c, min: 0, max: 1}]", ""), &[], "plant.states.0.max: the bounds must be finite with min < max, got [1, 1]"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: a, min: 0, max: 1}]", ""), &[], "plant.inputs.0.name: `a` names two signals"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1, wrap: true}]", ""), &[], "plant.inputs.0: `wrap` and `interest` are for states"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {b: {column: x}}\n"), &[], "data.signals.b: `b` is not a state or input of the r plant (a, c)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {a: {derivative_of: z}}\n"), &[], "data.signals.a.derivative_of: `z` is not a state (a)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  signals: {a: {topic: /a}}\n"), &[], "data.signals.a: `topic` and `field` go together"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  smoothing: {window: 4}\n"), &[], "data.smoothing.window: must be odd and at least `order` + 2 (5), got 4"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  max_gap: 0.01\n"), &[], "data.max_gap: 0.01 s is shorter than the period (0.1 s)"),
        (&robot("[{name: a, min: 0, max: 1}]", "[{name: c, min: 0, max: 1}]", "  validation_sessions: [s, s]\n"), &[], "data.validation_sessions.1: `s` is listed twice"),
        (&grub("schedule: {hold_min: 3, hold_max: 1}"), &[], "schedule.hold_max: cannot be less than `hold_min` (1 < 3)"),
        (&grub("schedule: {steady_command: [1, 2]}"), &[], "schedule.steady_command: needs one value per input (4: p0_cmd, p1_cmd, p2_cmd, p3_cmd), got 2"),
        (&grub("schedule: {limits: [{inputs: [p0_cmd, p9], max_difference: 5}]}"), &[], "schedule.limits.0.inputs: `p9` is not an input"),
        (&grub("train: {start_from: {checkpoint: a.safetensors, experiment: e}}"), &[], "train.start_from: give either `checkpoint`"),
        (&grub("train: {start_from: {experiment: e}}"), &[], "train.start_from.level: which level of that experiment to start from"),
        (&grub("train: {start_from: {checkpoint: a.safetensors}}\ntune: {trials: 2, max_epochs: 2, space: {hidden_nodes: {kind: choice, values: [8, 16]}}}"), &[], "train.start_from: the models to start from fix the layers and activation; the tune space cannot vary `hidden_nodes`"),
        ("name: x\nplant: {mass: 1}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:1: plant.kind: missing required field"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: tape, samples: 100}\n", &[], "data.source: unknown variant `tape` (allowed: simulate, file, recordings)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, target: dx}\n", &[], "data.target: unknown variant `dx` (allowed: delta_x, next_x)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, generator: {kind: step, hold_min: 3, hold_max: 1}}\n", &[], "data.generator.hold_max: cannot be less than `hold_min` (1 < 3)"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100, generator: {kind: step, hold: 3}}\n", &[], "data.generator.hold: unknown field `hold`"),
        ("name: x\nplant: {kind: pendulum, mass: -1}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:2:31: plant.mass: must be a positive number, got -1"),
        ("name: bad name\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\n", &[], "spec.yaml:1:7: name: `bad name` must be non-empty letters"),
        ("name: x\nplant: {kind: pendulum}\ndata: {source: simulate, samples: 100}\nresources: {device: gpu}\n", &[], "resources.device: unknown device `gpu` (allowed: auto, cpu, cuda, cuda:N)"),
        (GOOD, &["--set", "training.epochs=5"], "--set training.epochs=5: training: unknown field `training`"),
        (GOOD, &["--set", "train.epochz=5"], "--set train.epochz=5: train.epochz: unknown field `epochz`"),
        (GOOD, &["--set", "data.samples=0"], "--set data.samples=0: data.samples: must be at least 10"),
        (GOOD, &["--set", "data.samples=100000000000"], "data.samples: needs about 12.0 TB of memory (100000000000 samples × 5 values × 24 B), more than the "),
        (GOOD, &["--set", "data.samples=lots"], "--set data.samples=lots: data.samples: invalid type: string \"lots\""),
        (GOOD, &["--set", "data.samples"], "parse --set data.samples: expected PATH=VALUE"),
        (&grub("train: {epochs: 0}"), &[], "spec.yaml:4:17: train.epochs: must be at least 1, got 0"),
        (&grub("train: {seeds: -1}"), &[], "spec.yaml:4:16: train.seeds: invalid value: integer `-1`, expected usize"),
        (&grub("train: {seeds: 20000}"), &[], "spec.yaml:4:16: train.seeds: at most 9999 members per ensemble"),
        (&grub("train: {activation: swish}"), &[], "train.activation: unknown variant `swish` (allowed: relu, tanh, sigmoid, leaky_relu)"),
        (&grub("control: {nempc: {population: 0}}"), &[], "control.nempc.population: must be at least 2, got 0"),
        (&grub("control: {nempc: {horizon: 0}}"), &[], "control.nempc.horizon: must be at least 1, got 0"),
        (&grub("control: {nempc: {selection: {kind: tournament, size: 5000}}}"), &[], "control.nempc.selection.size: cannot exceed the population (5000 > 1000)"),
        (&grub("control: {nempc: {parents: 900, strangers: 200}}"), &[], "control.nempc.parents: parents + strangers must be below the population (900 + 200 ≥ 1000)"),
        (&grub("control: {nempc: {knots: 60, horizon: 50}}"), &[], "control.nempc.knots: cannot exceed the horizon (60 > 50)"),
        (&grub("control: {nempc: {q: [1.0]}}"), &[], "control.nempc.q: needs one weight per state of interest (2) or none, got 1"),
        (&grub("control: {nempc: {r: [1, 1, 1, -1]}}"), &[], "control.nempc.r: weights must be zero or positive, got -1"),
        (&grub("control: {reference: {kind: steps, points: [[0.0, 2.5]]}}"), &[], "control.reference.points.0: a reference outside the plant's bounds"),
        (&grub("control: {rate: -5}"), &[], "spec.yaml:4:17: control.rate: must be a positive number, got -5"),
        (&grub("control: {nempc: {foo: 1}}"), &[], "spec.yaml:4:19: control.nempc.foo: unknown field `foo`"),
        (&grub("control: {mppi: {temperature: 0}}"), &[], "spec.yaml:4:31: control.mppi.temperature: must be a positive number, got 0"),
        (&grub("control: {cem: {elites: 2000}}"), &[], "spec.yaml:4:25: control.cem.elites: cannot exceed the population (2000 > 1000)"),
        (&grub("control: {cem: {keep_elites: 200}}"), &[], "control.cem.keep_elites: cannot exceed the elites (200 > 100)"),
        (&grub("control: {mppi: {noise: {kind: absolute, values: [1, 1, 1, -1]}}}"), &[], "control.mppi.noise.values: must be positive numbers, got -1"),
        (&grub("control: {mppi: {noise: {kind: absolute, values: [1]}}}"), &[], "control.mppi.noise.values: needs one value per plant input (4), got 1"),
        (&grub("control: {cem: {knots: 60}}"), &[], "control.cem.knots: cannot exceed the horizon (60 > 50)"),
        (&grub("control: {controller: ilqr}"), &[], "control.controller: unknown variant `ilqr` (allowed: nempc, mppi, cem)"),
        (&grub("study: {factor: controller, levels: [nempc, ilqr], sources: [uniform]}"), &[], "study.levels.1: `ilqr` is not a controller (allowed: nempc, mppi, cem)"),
        (&grub("study: {factor: controller, levels: [mppi, mppi], sources: [uniform]}"), &[], "study.levels.1: `mppi` is listed twice"),
        (&grub("study: {factor: controller, levels: [mppi], sources: [tuned, uniform]}"), &[], "study.sources: a controller study trains one set of models"),
        (GOOD, &["--set", "control.cem.momentum=1.5"], "control.cem.momentum: must be in [0, 1), got 1.5"),
        (&grub("control: {reference: {kind: steps, hold: 1, extra: 2}}"), &[], "control.reference.extra: unknown field `extra` (allowed: points, hold)"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {learning_rate: {kind: loguniform, low: 1.0e-2, high: 1.0e-4}}}"), &[], "tune.space.learning_rate.high: must be greater than `low`"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {learning_rate: {kind: loguniform, low: 0.0, high: 1.0e-4}}}"), &[], "tune.space.learning_rate.low: must be positive on a log scale, got 0"),
        (&grub("tune: {trials: 5, max_epochs: 3, space: {x: {kind: choice, values: []}}}"), &[], "tune.space.x.values: must list at least one value"),
        (&grub("study: {levels: [mse, l4], sources: [uniform]}"), &[], "study.levels.1: `loss: l4`: unknown variant `l4` (allowed: mse, mae, rmse, smooth_l1, cosine)"),
        (&grub("study: {levels: [mse], sources: [tuned]}"), &[], "study.sources: `tuned` needs a `tune` section"),
        (&grub("live: {link: {kind: udp, listen: \"nonsense\"}}"), &[], "spec.yaml:4:34: live.link.listen: `nonsense` is not a `host:port` address"),
        (&grub("live: {link: {kind: udpp}}"), &[], "live.link.kind: unknown variant `udpp` (allowed: udp, ros1, ros2)"),
        (&grub("live: {safe_command: [1, 2]}"), &[], "spec.yaml:4:22: live.safe_command: needs one value per input (p0_cmd, p1_cmd, p2_cmd, p3_cmd), got 2"),
        (&grub("live: {safe_command: [1, 2, 3, 900]}"), &[], "live.safe_command.3: 900 is outside the bounds [0, 275] of `p3_cmd`"),
        (&grub("emulator: {drop_probability: 2}"), &[], "spec.yaml:4:30: emulator.drop_probability: must be in [0, 1), got 2"),
        (&grub("live: {link: {kind: ros1, state: {topic: /s, fields: [\"data[0]\"]}}}"), &[], "live.link.state: `fields` names 1 fields for the 8 signals (p0, p1, p2, p3, u_dot, v_dot, u, v)"),
        (&grub("live: {link: {kind: ros1, state: {topic: /s, type: geometry_msgs/Twist}}}"), &[], "live.link.state: message type `geometry_msgs/Twist` is not one a link reads; use std_msgs/Float64MultiArray, sensor_msgs/JointState"),
        (&grub("live: {link: {kind: ros1, master: \"localhost:11311\"}}"), &[], "live.link.master: `localhost:11311` is not a master URI such as http://127.0.0.1:11311"),
        (&grub("live: {link: {kind: ros2, domain_id: 300}}"), &[], "live.link.domain_id: 300 is not a ROS 2 domain (0 to 232)"),
        (GOOD, &["--set", "name.first=1"], "parse --set name.first=1: `name` is not a mapping"),
    ];
    for (spec, extra, expected) in table {
        let run = refused(spec, extra);
        assert!(run.stderr.contains(expected), "for {spec:?} {extra:?} expected {expected:?}, got:\n{}", run.stderr);
    }
}

#[test]
fn overrides_apply_like_the_file() {
    let dir = Scratch::new();
    dir.write("spec.yaml", GOOD);
    let run = moldy_in(&dir.0, &["validate", "spec.yaml", "--set", "data.samples=2000", "--set", "data.target=next_x"]);
    assert_eq!(run.code, 0, "{}", run.stderr);
}

#[test]
fn missing_spec_file_is_bad_input() {
    let run = moldy(&["validate", "does/not/exist.yaml"]);
    assert_eq!(run.code, 2);
    assert!(run.stderr.contains("read spec file does/not/exist.yaml"), "{}", run.stderr);
}
