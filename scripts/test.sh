#!/usr/bin/env bash
# The test passes of `make test`, each timed:
#   1. every test, with every instruction set this CPU has (MOLDY_ISA=native);
#   2. the unit tests again as an AVX2 + FMA CPU runs them (MOLDY_ISA=avx2, and libtorch's own dispatch capped
#      alike), so that an AVX-512 machine runs the fallback paths an AVX2 machine takes;
#   3. the unit tests on an emulated x86-64 CPU without AVX-512 (qemu-user's `-cpu max`), where any AVX-512
#      instruction reached without the runtime check dies with SIGILL, as it would on an AMD Zen 3;
#   4. the kernels crate cross-compiled for aarch64 and tested under qemu-user (NEON and portable paths).
# Tests that cannot run their subject append a line to a skip log; the logs are printed at the end, and a skip in
# pass 1 of a path this CPU supports fails the run.
set -uo pipefail
cd "$(dirname "$0")/.."
# CARGO may carry arguments (`make test CARGO="cargo +1.95"`).
read -ra cargo <<<"${CARGO:-cargo}"
logs="$PWD/target/skipped-tests"
rm -rf "$logs" && mkdir -p "$logs"
status=0

MOLDY_ISA=native MOLDY_SKIP_LOG="$logs/native.log" env -u MOLDY_TRAIN_KERNEL \
    bash scripts/timed.sh "cargo test" "${cargo[@]}" test --workspace || status=1

# The links crate has no kernels: its ROS tests run once, in pass 1.
MOLDY_ISA=avx2 ATEN_CPU_CAPABILITY=avx2 MOLDY_SKIP_LOG="$logs/avx2.log" env -u MOLDY_TRAIN_KERNEL \
    bash scripts/timed.sh "cargo test --lib as an AVX2 CPU (MOLDY_ISA=avx2)" \
    "${cargo[@]}" test --workspace --exclude moldy-links --lib || status=1

if [ "$(uname -m)" != x86_64 ]; then
    echo "SKIPPED the emulated AVX2 pass: this is not an x86-64 machine"
elif ! command -v qemu-x86_64 >/dev/null; then
    echo "SKIPPED the emulated AVX2 pass: qemu-x86_64 is missing (Debian: apt-get install qemu-user; .ci/run installs it)"
    [ -n "${CI:-}" ] && status=1
else
    # The unit tests' binary runs under the emulator; its CPUID reports AVX2 and FMA but no AVX-512. Live control's
    # tests keep real time, which an emulated CPU does not; they have no kernels of their own and ran in pass 1.
    MOLDY_SKIP_LOG="$logs/emulated.log" env -u MOLDY_ISA -u MOLDY_TRAIN_KERNEL \
        CARGO_TARGET_X86_64_UNKNOWN_LINUX_GNU_RUNNER="qemu-x86_64 -cpu max" \
        bash scripts/timed.sh "cargo test --lib on an emulated CPU without AVX-512 (qemu-x86_64 -cpu max)" \
        "${cargo[@]}" test --workspace --exclude moldy-links --lib -- --test-threads 2 --skip live:: || status=1
fi

MOLDY_SKIP_LOG="$logs/aarch64.log" env -u MOLDY_ISA \
    bash scripts/timed.sh "kernels for aarch64 under qemu-aarch64 (NEON)" bash scripts/test-aarch64.sh
case $? in
    0) ;;
    # .ci/run installs the cross compiler and qemu, so under CI their absence fails. The Rust standard library for
    # aarch64 comes from outside the package registries: its absence is reported, not failed.
    3) [ -n "${CI:-}" ] && status=1 ;;
    4) ;;
    *) status=1 ;;
esac

for pass in native avx2 emulated aarch64; do
    log="$logs/$pass.log"
    [ -s "$log" ] || continue
    echo "==== SKIPPED in the $pass pass: $(wc -l <"$log") test(s) could not run their subject ===="
    sort "$log"
done
# Pass 1 runs with every instruction set and the training kernel on: a kernel skipped there for any reason but
# the CPU lacking its instructions is a path this machine supports that went untested.
if [ -s "$logs/native.log" ] && grep -E "leaves it out|turns the kernel off" "$logs/native.log"; then
    echo "error: the tests above skipped a kernel path this machine supports"
    status=1
fi
exit $status
