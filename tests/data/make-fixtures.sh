#!/usr/bin/env bash
# Regenerates the fixtures in this folder with moldy itself: a pendulum "recording" used by the import tests.
# pendulum_commands.csv is a 0.5 Hz sine plus a ±0.8 N·m square wave at 50 Hz, written once by hand-rolled Python.
set -euo pipefail
cd "$(dirname "$0")"
../../target/debug/moldy simulate pendulum_spec.yaml --commands pendulum_commands.csv --out pendulum_log.csv
