# The MoLDy paper's loss-metric study (Section IV.B–C) on the simulated grub, scaled to finish in minutes on a
# 2-core CPU while keeping its shape: five loss metrics, each tuned on its own and all trained with one uniform
# set, 20 seeds per configuration, NEMPC on a step-sequence reference, PID and analytical-NEMPC baselines.
# The paper's own scale is experiments/loss_study_paper.yaml.
name: loss_study
description: >
  Effect of the training loss metric on NEMPC control of the simulated grub continuum joint (MoLDy paper,
  Section IV), at laptop scale.
seed: 2024
plant:
  kind: grub
data:
  source: simulate
  generator: {kind: random}
  samples: 30000
  dt: 0.01
  substeps: 2            # the grub's damping pole is fast: RK4 at 10 ms needs no more, 5 ms steps are safe
  target: delta_x
  normalization: max
  validation_fraction: 0.2
study:
  factor: loss
  levels: [cosine, mae, mse, rmse, smooth_l1]
  sources: [tuned, uniform]
  # The paper's uniform set came from its tuning results; here: smooth L1's tuned hyperparameters.
  uniform_from: smooth_l1
tune:
  sampler: {kind: tpe, startup_trials: 4}
  scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
  trials: 8
  max_epochs: 9
  space:
    extra_hidden_layers: {kind: choice, values: [0, 1]}
    hidden_nodes: {kind: choice, values: [32, 64, 128]}
    learning_rate: {kind: loguniform, low: 1.0e-4, high: 3.0e-3}
    activation: {kind: choice, values: [relu, tanh]}
train:
  hidden_nodes: 64
  activation: relu
  init: xavier_uniform
  optimizer: adam
  learning_rate: 1.0e-3
  lr_schedule: {kind: reduce_on_plateau}
  batch_size: 256
  epochs: 20
  seeds: 20
validate:
  steps: 500
control:
  rate: 100.0            # the model's step: control runs at the data rate, as in the paper
  duration: 12.0
  substeps: 2
  states: [u, v]
  reference:
    kind: steps
    points: [[0.0, 0.0], [0.5, -0.3], [-0.4, 0.6], [0.0, 0.0]]
    hold: 3.0
  nempc:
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
  pid:
    tune: true
  baselines: [pid, analytical]
  models: {kind: all}
figures: [iae_by_metric, tracking, open_loop, tuning_history, training_curves, solve_time]
resources:
  device: auto
