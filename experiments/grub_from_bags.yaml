# Your own robot, learned from its recordings: the grub joint declared by its signals (no simulator), read from a
# ROS 1 bag and a ROS 2 MCAP bag whose topics arrive at different rates with jitter and one gap, resampled onto
# 50 Hz, and validated open-loop on a held-out session. The bags are in tests/data/grub-bags/, written by the
# `rosbags` Python package (tests/data/make-grub-bags.py); swap in your own robot's bags and topics.
name: grub_from_bags
description: The grub as a robot of your own, learned from ROS bags and validated on a held-out session.
seed: 3
plant:
  kind: robot
  name: grub
  states:
    - {name: p0, unit: kPa, min: 0.0, max: 275.0}
    - {name: p1, unit: kPa, min: 0.0, max: 275.0}
    - {name: p2, unit: kPa, min: 0.0, max: 275.0}
    - {name: p3, unit: kPa, min: 0.0, max: 275.0}
    - {name: u_dot, unit: rad/s, min: -6.283, max: 6.283}
    - {name: v_dot, unit: rad/s, min: -6.283, max: 6.283}
    - {name: u, unit: rad, min: -1.5708, max: 1.5708, interest: true}
    - {name: v, unit: rad, min: -1.5708, max: 1.5708, interest: true}
  inputs:
    - {name: p0_cmd, unit: kPa, min: 0.0, max: 275.0}
    - {name: p1_cmd, unit: kPa, min: 0.0, max: 275.0}
    - {name: p2_cmd, unit: kPa, min: 0.0, max: 275.0}
    - {name: p3_cmd, unit: kPa, min: 0.0, max: 275.0}
data:
  source: recordings
  files: [../tests/data/grub-bags/*.bag, ../tests/data/grub-bags/*.mcap]
  period: 0.02
  interpolation: pchip
  max_gap: 0.1
  smoothing: {window: 7, order: 2}
  validation_sessions: [session_b]
  signals:
    u: {topic: /grub/joint_0/angle_state, field: u, stamp: header}
    v: {topic: /grub/joint_0/angle_state, field: v, stamp: header}
    u_dot: {derivative_of: u}
    v_dot: {derivative_of: v}
    p0: {topic: /grub/joint_0/pressure_state, field: "pressure[0]", stamp: header}
    p1: {topic: /grub/joint_0/pressure_state, field: "pressure[1]", stamp: header}
    p2: {topic: /grub/joint_0/pressure_state, field: "pressure[2]", stamp: header}
    p3: {topic: /grub/joint_0/pressure_state, field: "pressure[3]", stamp: header}
    p0_cmd: {topic: /grub/joint_0/pressure_command, field: "data[0]"}
    p1_cmd: {topic: /grub/joint_0/pressure_command, field: "data[1]"}
    p2_cmd: {topic: /grub/joint_0/pressure_command, field: "data[2]"}
    p3_cmd: {topic: /grub/joint_0/pressure_command, field: "data[3]"}
study:
  factor: loss
  levels: [mse, smooth_l1]
  sources: [uniform]
train:
  hidden_nodes: 256
  learning_rate: 2.0e-3
  epochs: 60
  batch_size: 128
  seeds: 4
schedule:
  duration: 600
  hold_min: 1.0
  hold_max: 5.0
  steady: 2.0
  steady_command: [200.0, 200.0, 200.0, 200.0]
figures: [training_curves, open_loop]
resources:
  device: auto
