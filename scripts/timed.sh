#!/usr/bin/env bash
# Runs a command and prints how long it took, so CI logs show where the time goes.
set -uo pipefail
label=$1; shift
start=$(date +%s)
"$@"; rc=$?
echo "timing: $label took $(( $(date +%s) - start )) s (exit $rc)"
exit $rc
