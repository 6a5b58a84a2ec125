#!/usr/bin/env bash
# The third-party tools the tests check moldy against, installed into .venv when missing (make test runs this):
#   rosbags     reads the MCAP sessions moldy writes, and wrote the bag fixtures;
#   cyclonedds  a real DDS (the one ROS 2 ships) standing in for a ROS 2 robot.
# ROS 1 comes from Debian (.ci/run installs ros-core, python3-rospy, python3-std-msgs, python3-sensor-msgs).
set -euo pipefail
VENV="${MOLDY_VENV:-.venv}"
[ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
if ! "$VENV/bin/python" -c 'import rosbags, cyclonedds' 2>/dev/null; then
    echo "setup: installing rosbags and cyclonedds into $VENV (test tools)"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir rosbags cyclonedds
fi
