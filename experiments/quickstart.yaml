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
