# Hardware in the loop, with the emulated grub standing in for the robot (scripts/hil-study.sh runs it all):
#   1. `moldy emulate` runs the grub in real time behind a UDP link, its parameters 10% off the nominal ones,
#      with sensor noise, measurement and actuation delays, an actuator lag and dropped messages;
#   2. `moldy live --schedule` replays the data-collection schedule through the link and records the session
#      (an MCAP bag of states and commands);
#   3. `moldy run` learns the grub from that bag (12 -> 1024 -> 8, as on the paper's hardware);
#   4. `moldy live` controls the emulated grub at 25 Hz over a 1.2 s horizon with the command filter: NEMPC with
#      the learned model against the PID, each trial recorded beside the simulated ones.
name: hil_grub
description: The grub learned from a bag recorded through the live link, then controlled live, NEMPC against the PID.
seed: 11
plant:
  kind: grub
data:
  source: recordings
  files: [../results/hil_grub/bags/*.mcap]
  period: 0.04
  interpolation: linear
  validation_fraction: 0.2
  signals:
    p0: {topic: /moldy/state, field: "data[0]"}
    p1: {topic: /moldy/state, field: "data[1]"}
    p2: {topic: /moldy/state, field: "data[2]"}
    p3: {topic: /moldy/state, field: "data[3]"}
    u_dot: {topic: /moldy/state, field: "data[4]"}
    v_dot: {topic: /moldy/state, field: "data[5]"}
    u: {topic: /moldy/state, field: "data[6]"}
    v: {topic: /moldy/state, field: "data[7]"}
    p0_cmd: {topic: /moldy/command, field: "data[0]"}
    p1_cmd: {topic: /moldy/command, field: "data[1]"}
    p2_cmd: {topic: /moldy/command, field: "data[2]"}
    p3_cmd: {topic: /moldy/command, field: "data[3]"}
train:
  hidden_nodes: 1024
  learning_rate: 1.0e-3
  epochs: 60
  batch_size: 256
  seeds: 3
schedule:
  duration: 240
  period: 0.04
  hold_min: 0.5
  hold_max: 3.0
  steady: 2.0
  steady_command: [100.0, 100.0, 100.0, 100.0]
  # Antagonistic chambers: a bounded difference keeps the joint inside its ±90° (the watchdog stops beyond).
  limits:
    - {inputs: [p0_cmd, p1_cmd], max_difference: 90.0}
    - {inputs: [p2_cmd, p3_cmd], max_difference: 90.0}
control:
  rate: 25
  duration: 30
  substeps: 8            # the simulated trials' RK4 step of 5 ms: 40 ms steps are unstable on the stiff joint
  command_filter: 0.1
  nempc:
    population: 1000
    parents: 300
    strangers: 100
    selection: {kind: tournament, size: 5}
    horizon: 30
  baselines: [pid]
  models: {kind: top_k, k: 1}
live:
  link: {kind: udp, listen: "127.0.0.1:47100", robot: "127.0.0.1:47101"}
  safe_command: [100.0, 100.0, 100.0, 100.0]
  hold_start: 2.0
  hold_end: 2.0
  stale_periods: 3
emulator:
  physics_rate: 1000
  state_rate: 100
  sensor_noise: 0.002
  measurement_delay: 0.01
  actuation_delay: 0.02
  actuator_lag: 0.05
  vary_params_percent: 10
  drop_probability: 0.02
figures: [tracking, iae_by_metric, open_loop]
resources:
  device: auto
