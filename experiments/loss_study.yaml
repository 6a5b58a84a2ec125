# The MoLDy paper's loss-metric study on the simulated grub, scaled to finish on a 2-core CPU.
# The paper's own scale is experiments/loss_study_paper.yaml.
name: loss_study
description: >
  Effect of the training loss metric on NEMPC control of the simulated grub continuum joint
  (MoLDy paper, Section IV), at laptop scale.
seed: 2024
plant:
  kind: grub
data:
  source: simulate
  generator: {kind: random}
  samples: 20000
  dt: 0.01
  target: delta_x
  normalization: max
  validation_fraction: 0.2
resources:
  device: auto
