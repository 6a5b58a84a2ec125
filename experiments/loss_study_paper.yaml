# The MoLDy paper's loss-metric study at the paper's own scale (150k samples at 100 Hz), for a GPU machine.
name: loss_study_paper
description: >
  Effect of the training loss metric on NEMPC control of the simulated grub continuum joint,
  at the scale of the MoLDy paper (Section IV.C.1).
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
resources:
  device: auto
