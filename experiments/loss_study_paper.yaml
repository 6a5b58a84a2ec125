# The MoLDy paper's loss-metric study at the paper's own scale (Section IV.B–C.1): 150k random samples at 100 Hz,
# 300 tuning samples per metric over Table I's ranges, 500 epochs at batch 512, 20 seeds, NEMPC at 100 Hz with a
# 0.5 s horizon. For a GPU machine (`--device cuda`); on a CPU it takes days.
name: loss_study_paper
description: >
  Effect of the training loss metric on NEMPC control of the simulated grub continuum joint, at the scale of the
  MoLDy paper (Section IV.C.1).
seed: 2024
plant:
  kind: grub
data:
  source: simulate
  generator: {kind: random}
  samples: 150000
  dt: 0.01
  target: delta_x
  normalization: max
  validation_fraction: 0.2
study:
  factor: loss
  levels: [cosine, mae, mse, rmse, smooth_l1]
  sources: [tuned, uniform]
  uniform_from: smooth_l1
tune:
  sampler: {kind: tpe}
  scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
  trials: 300
  max_epochs: 500
  space:
    # Table I. MoLDy's "hidden layers" count excludes the first hidden layer, as `extra_hidden_layers` does.
    extra_hidden_layers: {kind: choice, values: [0, 1, 2, 3]}
    hidden_nodes: {kind: choice, values: [16, 32, 64, 128, 256, 512, 1024]}
    learning_rate: {kind: loguniform, low: 1.0e-5, high: 1.0e-3}
    activation: {kind: choice, values: [relu, tanh, sigmoid, leaky_relu]}
train:
  init: xavier_uniform
  optimizer: adam
  lr_schedule: {kind: reduce_on_plateau}
  batch_size: 512
  epochs: 500
  seeds: 20
validate:
  steps: 1000
control:
  rate: 100.0
  duration: 20.0
  substeps: 2
  states: [u, v]
  reference:
    kind: steps
    points: [[0.0, 0.0], [0.5, -0.3], [-0.4, 0.6], [0.0, 0.0]]
    hold: 5.0
  nempc:
    population: 1000
    parents: 500
    strangers: 200
    horizon: 50
    knots: 1
    selection: {kind: tournament, size: 5}
    mutation_noise: {kind: absolute, value: 0.99}
    q: [1.0, 1.0]
    r: [0.0, 0.0, 0.0, 0.0]
  baselines: [pid, analytical]
figures: [iae_by_metric, tracking, open_loop, tuning_history, training_curves, solve_time]
resources:
  device: auto
