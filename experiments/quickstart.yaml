# The inverted pendulum, end to end in about a minute: the quickest way to see what moldy does.
name: quickstart
description: Inverted pendulum; a quick tour of moldy (two loss metrics, tuned and uniform).
seed: 1
plant:
  kind: pendulum
data:
  source: simulate
  generator: {kind: random}
  samples: 4000
  dt: 0.02
study:
  factor: loss
  levels: [mse, smooth_l1]
  sources: [tuned, uniform]
tune:
  sampler: {kind: tpe, startup_trials: 3}
  scheduler: {kind: asha, grace_period: 1, reduction_factor: 3}
  trials: 5
  max_epochs: 6
  space:
    hidden_nodes: {kind: choice, values: [16, 32, 64]}
    learning_rate: {kind: loguniform, low: 1.0e-4, high: 1.0e-2}
train:
  extra_hidden_layers: 0
  hidden_nodes: 32
  learning_rate: 3.0e-3
  epochs: 10
  batch_size: 256
  seeds: 4
figures: [tuning_history, training_curves, open_loop]
validate:
  steps: 100
control:
  rate: 50.0
  duration: 8.0
  states: [theta]
  reference:
    kind: steps
    points: [[0.0], [0.3], [-0.3], [0.0]]
    hold: 2.0
  nempc:
    population: 200
    parents: 100
    strangers: 40
    horizon: 25
    q: [1.0]
    r: [0.0]
resources:
  device: auto
