# A three-joint soft robot arm in MuJoCo, as MoLDy's Baloo case study (case_studies/baloo_sim): each continuum
# joint is a stack of disks on hinges with stiffness and damping, bent by four pressure chambers (0–400 kPa, with a
# time constant). The learned model has MoLDy's 24 states (12 pressures, 6 joint velocities, 6 joint angles) and 12
# pressure commands; a joint angle is the sum of its hinges (a fixed tendon of the model).
#
# The paper-scale twin of experiments/soft_arm.yaml: Baloo's 19 hinge pairs per joint at a 1 ms timestep
# (assets/soft_arm/soft_arm_paper.xml), 150k samples, a full tuning and NEMPC at MoLDy's scale. Hours on a
# workstation; `moldy run --dry-run` estimates it on yours.
name: soft_arm_paper
description: >
  Learned dynamics of a simulated three-joint pneumatic soft arm (MuJoCo), proved in NEMPC control against a PID
  and NEMPC on MuJoCo itself, at the scale of MoLDy's Baloo study.
seed: 2025
plant:
  kind: mujoco
  model: ../assets/soft_arm/soft_arm_paper.xml
  substeps: 50           # 50 MuJoCo steps of 1 ms: one 50 ms sample
  states:
    - {activation: j0_p0, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j0_p1, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j0_p2, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j0_p3, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j1_p0, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j1_p1, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j1_p2, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j1_p3, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j2_p0, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j2_p1, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j2_p2, unit: kPa, min: 0.0, max: 400.0}
    - {activation: j2_p3, unit: kPa, min: 0.0, max: 400.0}
    - {tendon_velocity: j0_u, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon_velocity: j0_v, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon_velocity: j1_u, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon_velocity: j1_v, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon_velocity: j2_u, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon_velocity: j2_v, unit: rad/s, min: -10.0, max: 10.0}
    - {tendon: j0_u, unit: rad, min: -1.5, max: 1.5}
    - {tendon: j0_v, unit: rad, min: -1.5, max: 1.5}
    - {tendon: j1_u, unit: rad, min: -1.5, max: 1.5}
    - {tendon: j1_v, unit: rad, min: -1.5, max: 1.5}
    - {tendon: j2_u, unit: rad, min: -1.5, max: 1.5}
    - {tendon: j2_v, unit: rad, min: -1.5, max: 1.5}
  inputs:
    - {actuator: j0_p0, unit: kPa}
    - {actuator: j0_p1, unit: kPa}
    - {actuator: j0_p2, unit: kPa}
    - {actuator: j0_p3, unit: kPa}
    - {actuator: j1_p0, unit: kPa}
    - {actuator: j1_p1, unit: kPa}
    - {actuator: j1_p2, unit: kPa}
    - {actuator: j1_p3, unit: kPa}
    - {actuator: j2_p0, unit: kPa}
    - {actuator: j2_p1, unit: kPa}
    - {actuator: j2_p2, unit: kPa}
    - {actuator: j2_p3, unit: kPa}
data:
  source: simulate
  generator: {kind: random}
  samples: 150000
  dt: 0.05
  target: delta_x
  normalization: max
study:
  factor: loss
  levels: [cosine, mae, mse, rmse, smooth_l1]
  sources: [tuned, uniform]
  uniform_from: smooth_l1
tune:
  sampler: {kind: tpe, startup_trials: 3}
  scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
  trials: 50
  max_epochs: 100
  space:
    extra_hidden_layers: {kind: choice, values: [0, 1, 2]}
    hidden_nodes: {kind: choice, values: [128, 256, 512]}
    learning_rate: {kind: loguniform, low: 1.0e-4, high: 3.0e-3}
    activation: {kind: choice, values: [relu, tanh]}
train:
  hidden_nodes: 128
  activation: relu
  learning_rate: 1.0e-3
  lr_schedule: {kind: reduce_on_plateau}
  batch_size: 256
  epochs: 100
  seeds: 20
validate:
  steps: 500
control:
  rate: 20.0             # the model's step
  duration: 12.0
  reference:
    kind: steps
    points:
      - [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
      - [0.4, -0.3, 0.3, 0.2, -0.3, 0.3]
      - [-0.3, 0.3, -0.2, -0.3, 0.3, -0.2]
    hold: 4.0
  nempc:
    population: 500
    parents: 250
    strangers: 100
    horizon: 20
    q: [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    r: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  pid:
    tune: true
    kp: 100.0
    joints:              # each joint angle on its antagonistic pair of chambers
      - {state: j0_u, plus: j0_p0_cmd, minus: j0_p1_cmd}
      - {state: j0_v, plus: j0_p2_cmd, minus: j0_p3_cmd}
      - {state: j1_u, plus: j1_p0_cmd, minus: j1_p1_cmd}
      - {state: j1_v, plus: j1_p2_cmd, minus: j1_p3_cmd}
      - {state: j2_u, plus: j2_p0_cmd, minus: j2_p1_cmd}
      - {state: j2_v, plus: j2_p2_cmd, minus: j2_p3_cmd}
  baselines: [pid, analytical]
  models: {kind: all}
figures: [iae_by_metric, tracking, open_loop, training_curves, tuning_history, solve_time]
resources:
  device: auto
