# The inverted pendulum, end to end in under a minute: the quickest way to see what moldy does.
name: quickstart
description: Inverted pendulum; a quick tour of moldy.
seed: 1
plant:
  kind: pendulum
data:
  source: simulate
  generator: {kind: random}
  samples: 5000
  dt: 0.02
resources:
  device: auto
train:
  extra_hidden_layers: 0
  hidden_nodes: 64
  loss: smooth_l1
  epochs: 20
  batch_size: 256
  seeds: 4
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
