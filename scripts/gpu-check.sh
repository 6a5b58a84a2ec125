#!/usr/bin/env bash
# The CUDA paths run for real on a machine with an NVIDIA GPU: (1) a 20-seed ensemble of the quickstart trained with
# `moldy train --device cuda`, its validation losses set beside the same training on the CPU; (2) NEMPC on CUDA with
# those 20 models in lock-step (`moldy control --device cuda`); (3) the quickstart end to end, `moldy run
# experiments/quickstart.yaml --device cuda`, whose run record must name cuda:0. Sized to finish within 8 minutes.
#
# It fails loudly (a line starting with FAIL, non-zero exit) when libtorch lacks CUDA or sees no device, rather
# than letting `--device auto` fall back to the CPU and pass. Logs go to "$OUT" when set (the lent machines of the
# device tool), else target/gpu-check: gpu-check.log holds everything, and each step has its own log beside it (at
# most 8 files, which the device tool brings back); a summary of every step is the last thing printed.
#
# The machine needs a `moldy` binary and a libtorch of the same version as the one it was built against:
#   - the binary: $MOLDY, else target/release/moldy (build it here, where the GPU machine has no network and maybe no
#     Rust; carry it along), else, with GPU_CHECK_BUILD=1, `cargo build --release` (minutes even on 16 cores);
#   - libtorch: the binary's own RUNPATH when that resolves (a CUDA-capable .venv from `make setup`), else the
#     libtorch inside the machine's Python PyTorch (`import torch`), put on LD_LIBRARY_PATH. The PyTorch wheel that
#     `make setup` installs is the CUDA build, so a binary built against it links libtorch_cuda and runs on either.
# With the device tool: build here (`make build`), then run `bash scripts/gpu-check.sh` there with carry
# ["target/release/moldy"] and a timeout of about 540 s; its logs come back from $OUT.
# GPU_CHECK_DEVICE=cpu runs the same steps on the CPU without the CUDA gate: a test of this script on any machine,
# which proves nothing about the GPU.
# Exit codes: 0 every step passed; 1 a step failed; 2 no usable moldy or libtorch; 3 no CUDA (libtorch lacks it or
# sees no device).
set -uo pipefail
cd "$(dirname "$0")/.." || exit 2
repo=$PWD
spec=experiments/quickstart.yaml
dev="${GPU_CHECK_DEVICE:-cuda}"
case "$dev" in
    cuda) recorded=cuda:0 ;;
    cpu) recorded=cpu ;;
    *) echo "gpu-check: GPU_CHECK_DEVICE is cuda (the default) or cpu, not $dev" >&2 && exit 2 ;;
esac
logs="${OUT:-$repo/target/gpu-check}"
work="$(mktemp -d "${TMPDIR:-/tmp}/moldy-gpu-check.XXXXXX")"
mkdir -p "$logs"
log="$logs/gpu-check.log"
: >"$log"
summary=()
failed=0
start=$(date +%s)
watcher=""
trap '[ -n "$watcher" ] && kill "$watcher" 2>/dev/null; rm -rf "$work"' EXIT

say() { echo "gpu-check: $*" | tee -a "$log"; }
fail() {
    local code=$1
    shift
    say "FAIL: $*"
    summary+=("FAIL  $*")
    print_summary
    exit "$code"
}
print_summary() {
    {
        echo "==== gpu-check summary ($(($(date +%s) - start)) s) ===="
        printf '%s\n' "${summary[@]}"
    } | tee -a "$log"
}
# Runs a step under a time limit, its output in its own log and the combined one; returns the command's status.
step() {
    local name=$1 limit=$2
    shift 2
    local t0 rc
    t0=$(date +%s)
    say "---- $name: $*"
    timeout --signal=INT --kill-after=15 "$limit" "$@" 2>&1 | tee "$logs/$name.log" | tee -a "$log"
    rc=${PIPESTATUS[0]}
    say "---- $name: exit $rc after $(($(date +%s) - t0)) s"
    [ "$rc" = 124 ] && say "$name ran past its limit of $limit s"
    return "$rc"
}
pass() { summary+=("ok    $*"); }
bad() {
    summary+=("FAIL  $*")
    say "FAIL: $*"
    failed=1
}

# ---- The binary and its libtorch --------------------------------------------------------------------------------
moldy="${MOLDY:-$repo/target/release/moldy}"
python_torch=no
python=$(command -v python3 || command -v python || true)
torch_lib() { [ -n "$python" ] && "$python" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))' 2>/dev/null; }
if [ ! -x "$moldy" ]; then
    if [ "${GPU_CHECK_BUILD:-}" = 1 ] && command -v cargo >/dev/null; then
        say "no moldy binary at $moldy: building one (cargo build --release)"
        lib=$(torch_lib) || lib=""
        if [ -z "${LIBTORCH:-}" ] && [ ! -e .venv/torch/lib/libtorch_cpu.so ] && [ -n "$lib" ]; then
            export LIBTORCH
            LIBTORCH=$(dirname "$lib")
        fi
        step build 420 cargo build --release || fail 2 "cargo build --release failed (see build.log)"
        moldy=$repo/target/release/moldy
    else
        fail 2 "no moldy binary at $moldy: build it (make build) and carry target/release/moldy, or set GPU_CHECK_BUILD=1 where cargo is"
    fi
fi
if ldd "$moldy" | grep -q "not found"; then
    lib=$(torch_lib) || lib=""
    if [ -n "$lib" ] && [ -e "$lib/libtorch_cpu.so" ]; then
        say "the binary's RUNPATH does not resolve here: using the libtorch of $python's PyTorch, $lib"
        export LD_LIBRARY_PATH="$lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
        python_torch=yes
    fi
fi
missing=$(ldd "$moldy" | grep "not found" | awk '{print $1}' | tr '\n' ' ')
[ -z "$missing" ] || fail 2 "moldy cannot load its libraries here: $missing(no libtorch found beside it or in python's torch)"
pass "binary $moldy loads its libraries"

# ---- CUDA, as libtorch sees it ----------------------------------------------------------------------------------
if command -v nvidia-smi >/dev/null; then
    nvidia-smi -L 2>&1 | tee -a "$log"
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>&1 | tee -a "$log"
else
    say "nvidia-smi is not on the PATH (the check goes on: libtorch's view is what counts)"
fi
step doctor 60 "$moldy" doctor || fail 1 "moldy doctor failed (see doctor.log)"
field() { sed -n "s/^$1 *//p" "$logs/doctor.log" | head -1; }
built=$(field libtorch | cut -d' ' -f1)
if [ "$python_torch" = yes ] && runtime=$("$python" -c 'import torch; print(torch.__version__)' 2>/dev/null); then
    say "moldy was built against libtorch $built; it runs on PyTorch $runtime's libtorch"
    [ "${built%%+*}" = "${runtime%%+*}" ] ||
        fail 2 "libtorch version mismatch: moldy was built against $built, this machine's PyTorch is $runtime"
fi
if [ "$dev" = cpu ]; then
    say "SELF-TEST on the CPU (GPU_CHECK_DEVICE=cpu): this tests the script, not CUDA"
    pass "SELF-TEST on the CPU: nothing below says anything of CUDA"
else
    [ "$(field 'cuda linked')" = yes ] ||
        fail 3 "libtorch lacks CUDA: libtorch_cuda.so is not linked into moldy (built against a CPU-only libtorch: rebuild against the CUDA wheel of make setup)"
    if [ "$(field 'cuda available')" != yes ] || ! [ "$(field 'cuda devices')" -ge 1 ] 2>/dev/null; then
        fail 3 "libtorch sees no CUDA device (cuda available: $(field 'cuda available'), devices: $(field 'cuda devices'))"
    fi
    pass "libtorch $built sees $(field 'cuda devices') CUDA device(s); cudnn $(field cudnn)"
fi

# Samples which processes hold GPU memory while a step runs: moldy among them shows the work reached the GPU.
watch_gpu() {
    command -v nvidia-smi >/dev/null || return 0
    while :; do
        nvidia-smi --query-compute-apps=pid,process_name,used_memory --format=csv,noheader 2>/dev/null
        sleep 0.5
    done >>"$work/gpu-apps.txt" &
    watcher=$!
}
unwatch_gpu() {
    [ -n "$watcher" ] || return 0
    kill "$watcher" 2>/dev/null
    wait "$watcher" 2>/dev/null
    watcher=""
    if grep -q moldy "$work/gpu-apps.txt" 2>/dev/null; then
        say "$1: moldy held GPU memory ($(grep moldy "$work/gpu-apps.txt" | awk -F', ' '{print $3}' | sort -n | tail -1) at most)"
    else
        say "$1: nvidia-smi never listed moldy among the GPU's processes (a container may hide them)"
    fi
    : >"$work/gpu-apps.txt"
}

# ---- 1. Training on CUDA: 20 seeds in one ensemble, beside the same training on the CPU -------------------------
train_set=(--set train.seeds=20 --set train.epochs=10)
watch_gpu
step train-cuda 90 "$moldy" train "$spec" --device "$dev" --results "$work/cuda" "${train_set[@]}"
rc=$?
unwatch_gpu train-cuda
step train-cpu 60 "$moldy" train "$spec" --device cpu --results "$work/cpu" "${train_set[@]}"
rc_cpu=$?
# The table's rows: seed, best epoch, best validation loss, open-loop IAE, state.
rows() { awk '$1 ~ /^[0-9]+$/ && NF >= 5 {print $1, $3, $NF}' "$logs/$1.log"; }
if [ "$rc" != 0 ]; then
    bad "moldy train --device $dev exited $rc (see train-cuda.log)"
elif [ "$(rows train-cuda | wc -l)" != 20 ] || rows train-cuda | awk '$3 != "ok" || $2 !~ /^[0-9.]+e?[-+0-9]*$/ {b=1} END {exit !b}'; then
    bad "moldy train --device $dev: not 20 seeds with a finite best loss and state ok (see train-cuda.log)"
else
    pass "training on $dev: 20 seeds, all ok ($(grep -o 'in [0-9.]* s ([^)]*)' "$logs/train-cuda.log" | head -1))"
    if [ "$rc_cpu" = 0 ]; then
        # Different arithmetic (libtorch on the GPU, moldy's kernels on the CPU), the same data, seeds and
        # schedule: the ensembles' median best losses agree within a factor of 1.5, or something is wrong.
        median() { rows "$1" | awk '{print $2}' | sort -g | awk '{v[NR]=$1} END {print v[int((NR+1)/2)]}'; }
        gpu=$(median train-cuda) cpu=$(median train-cpu)
        if awk -v g="$gpu" -v c="$cpu" 'BEGIN {r = g / c; exit !(r < 1.5 && r > 1 / 1.5)}'; then
            pass "$dev and CPU trainings agree: median best validation loss $gpu on $dev, $cpu on cpu"
        else
            bad "$dev and CPU trainings disagree: median best validation loss $gpu on $dev, $cpu on cpu"
        fi
    else
        say "the CPU training exited $rc_cpu: no comparison (see train-cpu.log)"
    fi
fi

# ---- 2. Lock-step NEMPC on CUDA with the 20 models --------------------------------------------------------------
mapfile -t models < <(find "$work/cuda/models" -name 'seed-*.safetensors' 2>/dev/null | sort)
if [ "${#models[@]}" -lt 2 ]; then
    bad "lock-step NEMPC on $dev not run: the $dev training left ${#models[@]} checkpoint(s)"
else
    model_args=()
    for m in "${models[@]}"; do model_args+=(--model "$m"); done
    watch_gpu
    step control-cuda 90 "$moldy" control "$spec" --device "$dev" "${model_args[@]}"
    rc=$?
    unwatch_gpu control-cuda
    ok_rows=$(awk '$NF == "ok" && $1 ~ /safetensors$/' "$logs/control-cuda.log" | wc -l)
    if [ "$rc" != 0 ]; then
        bad "moldy control --device $dev exited $rc (see control-cuda.log)"
    elif [ "$ok_rows" != "${#models[@]}" ] || ! grep -q "served all ${#models[@]} trials at once" "$logs/control-cuda.log"; then
        bad "lock-step NEMPC on $dev: $ok_rows of ${#models[@]} trials ok, or not solved in one batch (see control-cuda.log)"
    else
        pass "lock-step NEMPC on $dev: ${#models[@]} models in one batch, all ok; $(grep -o 'steps on time[^;]*' "$logs/control-cuda.log")"
    fi
fi

# ---- 3. The quickstart end to end on CUDA -----------------------------------------------------------------------
watch_gpu
step run-cuda 180 "$moldy" run "$spec" --device "$dev" --results "$work/run"
rc=$?
unwatch_gpu run-cuda
"$moldy" query runs --results "$work/run" --format csv >"$logs/query.txt" 2>&1
"$moldy" query iae --results "$work/run" >>"$logs/query.txt" 2>&1
tee -a "$log" <"$logs/query.txt" >/dev/null
if [ "$rc" != 0 ]; then
    bad "moldy run $spec --device $dev exited $rc (see run-cuda.log)"
elif ! grep -q ",$recorded," "$logs/query.txt"; then
    bad "moldy run $spec --device $dev: the run record does not name $recorded (see query.txt)"
else
    pass "moldy run $spec --device $dev: done, recorded on $recorded"
fi

print_summary
if [ "$failed" != 0 ]; then
    say "FAIL: at least one CUDA path failed (above)"
    exit 1
fi
if [ "$dev" = cpu ]; then
    say "the SELF-TEST passed on the CPU: CUDA was not checked"
else
    say "every CUDA path passed"
fi
