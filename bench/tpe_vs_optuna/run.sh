#!/usr/bin/env bash
# Quality benchmark of moldy's TPE sampler against Optuna's TPESampler (see README.md beside this file).
# Not run in CI: it installs optuna and takes a few minutes.
#
#   bench/tpe_vs_optuna/run.sh [REPS] [TRIALS]        defaults: 30 repetitions of 100 trials
#
# OURS overrides how moldy's side is run (default: the cargo example) and PYTHON the interpreter.
set -euo pipefail

root="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$root"
reps="${1:-30}"
trials="${2:-100}"
ours="${OURS:-cargo run --release --quiet --example tpe_vs_optuna --}"
python="${PYTHON:-.venv/bin/python}"

if [ -z "${PYTHON:-}" ] && [ ! -x .venv/bin/python ]; then
    python3 -m venv .venv
fi
if ! "$python" -c 'import optuna' 2>/dev/null; then
    "$python" -m pip install --quiet optuna
fi

out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
$ours --reps "$reps" --trials "$trials" --out "$out/univariate.json"
$ours --reps "$reps" --trials "$trials" --multivariate --out "$out/multivariate.json"
$ours --ask-cost
"$python" bench/tpe_vs_optuna/tpe_vs_optuna.py --reps "$reps" --trials "$trials" --ask-cost \
    --ours "$out/univariate.json" --ours-multivariate "$out/multivariate.json"
