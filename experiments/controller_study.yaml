# NEMPC against MPPI against CEM (iCEM) on the same learned models of the simulated grub: the default study's
# uniform configuration (smooth L1's tuned hyperparameters as experiments/loss_study.yaml's run recorded them),
# trained once with 20 seeds and controlled by each planner on the default study's reference, with the PID and
# each planner on the true plant as baselines. Every planner plans on NEMPC's cost (q, r, terminal_weight) with
# about the same rollouts per step, so the comparison is of the search, not of the objective or the budget.
name: controller_study
description: >
  NEMPC, MPPI and CEM on the same 20 learned models of the simulated grub continuum joint, each also on the true
  plant, with the differential PID.
seed: 2024
plant:
  kind: grub
data:
  source: simulate
  generator: {kind: random}
  samples: 30000
  dt: 0.01
  substeps: 2
  target: delta_x
  normalization: max
  validation_fraction: 0.2
study:
  factor: controller
  levels: [nempc, mppi, cem]
  sources: [uniform]
train:
  loss: smooth_l1
  hidden_nodes: 64
  extra_hidden_layers: 0
  activation: tanh
  init: xavier_uniform
  optimizer: adam
  learning_rate: 2.6e-3
  lr_schedule: {kind: reduce_on_plateau}
  batch_size: 256
  epochs: 20
  seeds: 20
validate:
  steps: 500
control:
  rate: 100.0
  duration: 12.0
  substeps: 2
  states: [u, v]
  reference:
    kind: steps
    points: [[0.0, 0.0], [0.5, -0.3], [-0.4, 0.6], [0.0, 0.0]]
    hold: 3.0
  nempc:                 # the default study's NEMPC; its q, r and terminal_weight are every planner's cost
    population: 200
    parents: 100
    strangers: 40
    horizon: 20
    knots: 1
    generations: 1
    selection: {kind: tournament, size: 5}
    mutation_probability: 0.1
    mutation_noise: {kind: fraction, value: 0.05}
    q: [1.0, 1.0]
    r: [0.0, 0.0, 0.0, 0.0]
  mppi:                  # 200 rollouts a step, as NEMPC's
    samples: 200
    horizon: 20
    knots: 4
    iterations: 1
    temperature: 0.02
    noise: {kind: fraction, value: 0.1}
    warm_start: shift
  cem:                   # iCEM: colored noise, kept elites; 2 × 100 rollouts a step
    population: 100
    elites: 10
    iterations: 2
    momentum: 0.1
    noise_exponent: 2.0
    keep_elites: 3
    noise: {kind: fraction, value: 0.25}
    horizon: 20
    knots: 4
    warm_start: shift
  pid:
    tune: true
  baselines: [pid, analytical]
  models: {kind: all}
figures: [iae_by_metric, tracking, open_loop, training_curves, solve_time]
resources:
  device: auto
