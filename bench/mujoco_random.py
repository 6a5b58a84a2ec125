#!/usr/bin/env python3
"""The baseline of `moldy bench data`'s soft-arm row: the Python `mujoco` package doing the work of moldy's random
data generator on the same model, one thread. Each sample puts the arm at a random state (12 chamber pressures, 6
joint angles spread evenly over their hinges, 6 joint velocities likewise), holds a random command for `substeps`
MuJoCo steps, runs mj_forward and reads the 24 states back.

    python3 bench/mujoco_random.py MODEL.xml SAMPLES SUBSTEPS    # prints the seconds the loop took
"""

import sys
import time

import mujoco
import numpy as np

model = mujoco.MjModel.from_xml_path(sys.argv[1])
samples, substeps = int(sys.argv[2]), int(sys.argv[3])
data = mujoco.MjData(model)
rng = np.random.default_rng(0)
# Each fixed tendon's joints: the addresses of their qpos and dof, and their coefficients.
tendons = []
for t in range(model.ntendon):
    adr, num = model.tendon_adr[t], model.tendon_num[t]
    joints = model.wrap_objid[adr:adr + num]
    coef = model.wrap_prm[adr:adr + num]
    tendons.append((model.jnt_qposadr[joints], model.jnt_dofadr[joints], coef / np.dot(coef, coef)))
states = np.empty((samples, model.na + 2 * model.ntendon))
start = time.perf_counter()
for k in range(samples):
    mujoco.mj_resetData(model, data)
    data.act[:] = rng.uniform(0.0, 400.0, model.na)
    for qadr, dadr, share in tendons:
        data.qpos[qadr] = share * rng.uniform(-1.5, 1.5)
        data.qvel[dadr] = share * rng.uniform(-10.0, 10.0)
    mujoco.mj_forward(model, data)
    data.ctrl[:] = rng.uniform(0.0, 400.0, model.nu)
    for _ in range(substeps):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)
    states[k, :model.na] = data.act
    states[k, model.na:model.na + model.ntendon] = data.ten_velocity
    states[k, model.na + model.ntendon:] = data.ten_length
print(time.perf_counter() - start)
