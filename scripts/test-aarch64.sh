#!/usr/bin/env bash
# The kernels crate for aarch64 (its NEON and portable paths), cross-compiled and run under qemu-user: its unit
# tests, then examples/paths, which prints each kernel's rate on both paths and NEON's speed against the portable
# one (under an emulator the ratios tell something, the times do not). `make test` runs this as its last pass;
# `make test-aarch64` runs it alone. Exit 3: the cross compiler or qemu is missing; 4: rustup could not add the
# aarch64 standard library; either way the reason is printed.
set -uo pipefail
cd "$(dirname "$0")/.."
read -ra cargo <<<"${CARGO:-cargo}"
target=aarch64-unknown-linux-gnu
why="" code=3
command -v qemu-aarch64 >/dev/null || why="qemu-aarch64 is missing (Debian: apt-get install qemu-user)"
command -v aarch64-linux-gnu-gcc >/dev/null ||
    why="aarch64-linux-gnu-gcc is missing (Debian: apt-get install gcc-aarch64-linux-gnu libc6-dev-arm64-cross)"
if [ -z "$why" ] && ! rustup target list --installed 2>/dev/null | grep -qx "$target"; then
    rustup target add "$target" >/dev/null 2>&1 || { why="rustup could not add the $target standard library"; code=4; }
fi
if [ -n "$why" ]; then
    echo "SKIPPED the aarch64 pass: $why"
    exit $code
fi
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L /usr/aarch64-linux-gnu"
"${cargo[@]}" test -p moldy-kernels --release --target "$target" || exit 1
QUICK=1 "${cargo[@]}" run -q -p moldy-kernels --release --target "$target" --example paths || exit 1
