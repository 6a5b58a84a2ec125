#!/usr/bin/env python3
"""Writes the soft arm's MJCF files: three continuum joints hanging from a base, each a stack of disks on pairs of
hinges (bending about x and y) with stiffness and damping, bent by four pressure chambers (cylinder actuators with a
time constant) that pull on two fixed tendons, one per bending direction.

Facts taken from MoLDy's Baloo model (case_studies/baloo_sim): each continuum joint is 0.2 m of 19 hinge pairs
(disks 0.2/19 m apart) of stiffness 1360 N*m/rad and range +-5 degrees each, at a 1 ms timestep, and its learned
model has 24 states (12 pressures, 6 joint velocities, 6 joint angles) and 12 pressure commands. What this file
adds is ours: the disks' mass and size, the damping, the chambers' time constant and torque per kPa, the links
between the joints, and the tendons as the joint angle (the sum of its hinges) that the chambers act on.

`soft_arm_paper.xml` has Baloo's 19 hinge pairs per joint at 1 ms. `soft_arm.xml` keeps the same joint as seen from
outside (the same total stiffness, damping and range for the joint angle) with 4 hinge pairs at 2 ms, so that the
shipped study runs on two cores in minutes.

    python3 assets/soft_arm/make_soft_arm.py    # rewrites both files beside this script
"""

import math
import pathlib

HEIGHT = 0.2  # m, one continuum joint
BALOO_PAIRS = 19
BALOO_STIFFNESS = 1360.0  # N*m/rad per hinge
BALOO_RANGE = 5.0  # degrees per hinge
# The joint angle (the sum of a joint's hinges) sees the hinges in series: N hinges of stiffness k give k / N.
JOINT_STIFFNESS = BALOO_STIFFNESS / BALOO_PAIRS  # about 71.6 N*m/rad
JOINT_DAMPING = 2.0  # N*m*s/rad on the joint angle
JOINT_RANGE = BALOO_RANGE * BALOO_PAIRS  # degrees
DISK_MASS = 0.6  # kg per joint, spread over its disks
DISK_RADIUS = 0.07  # m
LINK = (0.08, 0.3)  # m, kg: the rigid piece after each joint (its end cap)
TIME_CONSTANT = 0.1  # s, a chamber's pressure following its command
TORQUE_PER_KPA = 0.27  # N*m per kPa on every hinge of a joint: 400 kPa bends a joint about 1.5 rad
MAX_PRESSURE = 400.0  # kPa


def joint_xml(j, pairs, depth):
    """The disks of continuum joint j, nested, as lines indented by `depth`."""
    spacing = HEIGHT / pairs
    mass = DISK_MASS / pairs
    lines, pad = [], "  " * depth
    for d in range(pairs):
        p = pad + "  " * d
        pos = "0 0 0" if d == 0 else f"0 0 {-spacing:.6g}"
        lines.append(f'{p}<body name="j{j}_d{d}" pos="{pos}">')
        lines.append(f'{p}  <joint name="j{j}_x{d}" axis="1 0 0"/>')
        lines.append(f'{p}  <joint name="j{j}_y{d}" axis="0 1 0"/>')
        lines.append(f'{p}  <geom class="disk" pos="0 0 {-spacing / 2:.6g}" mass="{mass:.6g}"/>')
    return lines, pad + "  " * pairs


def model(pairs, timestep, name):
    hinge_k = JOINT_STIFFNESS * pairs
    hinge_d = JOINT_DAMPING * pairs
    hinge_range = JOINT_RANGE / pairs
    spacing = HEIGHT / pairs
    out = [
        f'<!-- Written by make_soft_arm.py ({pairs} hinge pairs per continuum joint); edit the script, not this file. -->',
        f'<mujoco model="{name}">',
        '  <compiler angle="degree"/>',
        f'  <option timestep="{timestep}" integrator="implicitfast" solver="Newton" iterations="50"/>',
        "  <default>",
        f'    <joint type="hinge" limited="true" range="{-hinge_range:.6g} {hinge_range:.6g}" '
        f'stiffness="{hinge_k:.6g}" damping="{hinge_d:.6g}"/>',
        f'    <default class="disk"><geom type="cylinder" size="{DISK_RADIUS} {spacing / 4:.6g}" '
        'contype="0" conaffinity="0"/></default>',
        "  </default>",
        "  <worldbody>",
        '    <body name="base" pos="0 0 1.2">',
        f'      <geom type="cylinder" size="{DISK_RADIUS * 1.3:.6g} 0.02" contype="0" conaffinity="0"/>',
    ]
    # The base is fixed; the joints hang below it, each followed by its link.
    parent_pad, closes = "      ", []
    for j in range(3):
        lines, inner = joint_xml(j, pairs, len(parent_pad) // 2)
        if j > 0:
            lines[0] = lines[0].replace('pos="0 0 0"', f'pos="0 0 {-LINK[0]:.6g}"')
        out += lines
        out.append(f'{inner}<body name="j{j}_link" pos="0 0 {-spacing:.6g}">')
        out.append(
            f'{inner}  <geom type="capsule" fromto="0 0 0 0 0 {-LINK[0]:.6g}" size="{DISK_RADIUS * 0.6:.6g}" '
            f'mass="{LINK[1]}" contype="0" conaffinity="0"/>'
        )
        if j == 2:
            out.append(f'{inner}  <site name="tip" pos="0 0 {-LINK[0]:.6g}"/>')
        closes.append((inner, pairs))
        parent_pad = inner + "  "
    for inner, pairs_here in reversed(closes):
        out.append(f"{inner}</body>")
        depth = len(inner) // 2
        for d in reversed(range(pairs_here)):
            out.append("  " * (depth - pairs_here + d) + "</body>")
    out += ["    </body>", "  </worldbody>", "  <tendon>"]
    for j in range(3):
        for axis, hinge in (("u", "x"), ("v", "y")):
            out.append(f'    <fixed name="j{j}_{axis}">')
            out += [f'      <joint joint="j{j}_{hinge}{d}" coef="1"/>' for d in range(pairs)]
            out.append("    </fixed>")
    out += ["  </tendon>", "  <actuator>"]
    # p0 bends +u, p1 -u, p2 +v, p3 -v: an antagonistic pair per bending direction, as on the grub.
    for j in range(3):
        for c, (axis, gear) in enumerate((("u", 1), ("u", -1), ("v", 1), ("v", -1))):
            out.append(
                f'    <cylinder name="j{j}_p{c}" tendon="j{j}_{axis}" gear="{gear}" timeconst="{TIME_CONSTANT}" '
                f'area="{TORQUE_PER_KPA}" ctrlrange="0 {MAX_PRESSURE:g}"/>'
            )
    out += ["  </actuator>", "  <sensor>", '    <framepos name="tip_pos" objtype="site" objname="tip"/>', "  </sensor>"]
    out.append("</mujoco>")
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    here = pathlib.Path(__file__).resolve().parent
    (here / "soft_arm.xml").write_text(model(4, 0.002, "soft_arm"))
    (here / "soft_arm_paper.xml").write_text(model(BALOO_PAIRS, 0.001, "soft_arm_paper"))
    print(f"joint stiffness {JOINT_STIFFNESS:.2f} N*m/rad, range {math.radians(JOINT_RANGE):.2f} rad")
