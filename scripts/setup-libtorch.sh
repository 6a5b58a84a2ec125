#!/usr/bin/env bash
# Makes sure the two native libraries moldy links are available, each installed only when missing or of the wrong
# version; idempotent and fast when done.
# - libtorch matching tch's pin: the user's own (LIBTORCH or LIBTORCH_USE_PYTORCH) if set, else PyTorch's wheel in
#   .venv.
# - MuJoCo matching mujoco-rs's pin: the user's own MUJOCO_DYNAMIC_LINK_DIR if set, else PyPI's mujoco wheel in
#   .venv, whose shared library .venv/mujoco points at.
set -euo pipefail
TORCH_VERSION="${MOLDY_TORCH_VERSION:-2.11.0}"
# mujoco-rs 7.0.0 is generated for MuJoCo 3.17.0 and links its shared library, which PyPI's wheel ships.
MUJOCO_VERSION=3.17.0
VENV="${MOLDY_VENV:-.venv}"

own_torch=""
if [ -n "${LIBTORCH:-}" ]; then
    echo "setup: using your LIBTORCH=$LIBTORCH"
    own_torch=1
elif [ -n "${LIBTORCH_USE_PYTORCH:-}" ]; then
    echo "setup: using the PyTorch of your active Python environment (LIBTORCH_USE_PYTORCH is set)"
    own_torch=1
fi
own_mujoco=""
if [ -n "${MUJOCO_DYNAMIC_LINK_DIR:-}" ]; then
    echo "setup: using your MUJOCO_DYNAMIC_LINK_DIR=$MUJOCO_DYNAMIC_LINK_DIR"
    own_mujoco=1
fi

site_has() {
    compgen -G "$VENV/lib/python3*/site-packages/$1" >/dev/null
}
torch_ready() {
    [ -n "$own_torch" ] || {
        site_has "torch-${TORCH_VERSION}*.dist-info" && site_has "numpy-*.dist-info" &&
            site_has "safetensors-*.dist-info" && [ -e "$VENV/torch/lib/libtorch_cpu.so" ]
    }
}
mujoco_ready() {
    [ -n "$own_mujoco" ] || {
        site_has "mujoco-${MUJOCO_VERSION}.dist-info" && [ -e "$VENV/mujoco/libmujoco.so" ] &&
            [ -e "$VENV/mujoco/libmujoco.so.${MUJOCO_VERSION}" ]
    }
}

if [ -x "$VENV/bin/python" ] && torch_ready && mujoco_ready; then
    exit 0
fi

start=$(date +%s)
if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV"
    python3 -m venv "$VENV"
fi
site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
if ! torch_ready; then
    # numpy and safetensors are only for the interoperability tests and users' own scripts (loading our .npy
    # datasets and .safetensors models).
    echo "setup: installing torch==$TORCH_VERSION, numpy and safetensors into $VENV (about 4.6 GB, CUDA-capable wheel that also runs on CPU)"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir "torch==$TORCH_VERSION" numpy safetensors
    # A stable path for cargo's [env] LIBTORCH, whatever the Python minor version is.
    ln -sfn "$site/torch" "$VENV/torch"
fi
if ! mujoco_ready; then
    # The wheel carries libmujoco.so.3.17.0 and its headers (about 74 MB unpacked); its Python package is what the
    # cross-checks of moldy's MuJoCo plants compare with.
    echo "setup: installing mujoco==$MUJOCO_VERSION into $VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir "mujoco==$MUJOCO_VERSION"
    # mujoco-rs's build script links `libmujoco.so` in MUJOCO_DYNAMIC_LINK_DIR (.cargo/config.toml), a name the
    # wheel does not have; the binaries find the library by its SONAME through the RUNPATH that build.rs embeds.
    mkdir -p "$VENV/mujoco"
    ln -sfn "$site/mujoco/libmujoco.so.$MUJOCO_VERSION" "$VENV/mujoco/libmujoco.so"
    ln -sfn "$site/mujoco/libmujoco.so.$MUJOCO_VERSION" "$VENV/mujoco/libmujoco.so.$MUJOCO_VERSION"
fi
echo "setup: libtorch and MuJoCo $MUJOCO_VERSION ready ($(( $(date +%s) - start )) s)"
