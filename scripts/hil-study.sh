#!/usr/bin/env bash
# The hardware-in-the-loop study of experiments/hil_grub.yaml, from a clean clone: the emulated grub stands in for
# the robot behind a UDP link. Data are collected through the link (a recorded MCAP bag), a model is learned from
# them, then NEMPC and the PID control the emulator live at 25 Hz; the results go into results/hil_grub/.
#   make hil            (or: bash scripts/hil-study.sh [SPEC])
set -euo pipefail
cd "$(dirname "$0")/.."
SPEC="${1:-experiments/hil_grub.yaml}"
MOLDY="${MOLDY:-target/release/moldy}"
OUT=results/hil_grub
mkdir -p "$OUT/bags"

emulator=""
stop_emulator() {
    if [ -n "$emulator" ]; then
        kill -TERM "$emulator" 2>/dev/null || true
        wait "$emulator" 2>/dev/null || true
        emulator=""
    fi
}
trap stop_emulator EXIT
start_emulator() {
    stop_emulator
    "$MOLDY" emulate "$SPEC" --duration 0 >"$OUT/emulator-$1.log" 2>&1 &
    emulator=$!
    sleep 1
}

echo "== 1. the data-collection schedule"
[ -f "$OUT/schedule.csv" ] || "$MOLDY" schedule "$SPEC" --out "$OUT/schedule.csv"
echo "== 2. collecting through the link (real time)"
if [ -f "$OUT/bags/collect.mcap" ]; then
    echo "(kept: $OUT/bags/collect.mcap from an earlier run; delete it to collect again)"
else
    start_emulator collect
    "$MOLDY" live "$SPEC" --schedule "$OUT/schedule.csv" --out "$OUT/bags/collect.mcap"
    stop_emulator
fi
echo "== 3. learning from the bag"
"$MOLDY" run "$SPEC"
echo "== 4. live control: NEMPC with the learned model, then the PID"
start_emulator nempc
"$MOLDY" live "$SPEC" --configuration default/uniform || echo "(the NEMPC trial stopped early: see above)"
start_emulator pid
"$MOLDY" live "$SPEC" --pid || echo "(the PID trial stopped early: see above)"
stop_emulator
echo "== 5. results"
"$MOLDY" query iae --experiment hil_grub
"$MOLDY" figures live_tracking tracking iae_by_metric --experiment hil_grub --out "$OUT/figures"
