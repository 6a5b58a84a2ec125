#!/usr/bin/env bash
# Makes sure a libtorch matching tch's pin is available: the user's own (LIBTORCH or LIBTORCH_USE_PYTORCH) if set,
# else PyTorch's wheel in .venv, installed only when missing or of the wrong version. Idempotent and fast when done.
set -euo pipefail
TORCH_VERSION="${MOLDY_TORCH_VERSION:-2.11.0}"
VENV="${MOLDY_VENV:-.venv}"

if [ -n "${LIBTORCH:-}" ]; then
    echo "setup: using your LIBTORCH=$LIBTORCH (nothing installed)"
    exit 0
fi
if [ -n "${LIBTORCH_USE_PYTORCH:-}" ]; then
    echo "setup: using the PyTorch of your active Python environment (LIBTORCH_USE_PYTORCH is set; nothing installed)"
    exit 0
fi

have_version() {
    compgen -G "$VENV/lib/python3*/site-packages/torch-${TORCH_VERSION}*.dist-info" >/dev/null
}
have_extras() {
    compgen -G "$VENV/lib/python3*/site-packages/numpy-*.dist-info" >/dev/null &&
        compgen -G "$VENV/lib/python3*/site-packages/safetensors-*.dist-info" >/dev/null
}

if [ -x "$VENV/bin/python" ] && have_version && have_extras && [ -e "$VENV/torch/lib/libtorch_cpu.so" ]; then
    exit 0
fi

start=$(date +%s)
if [ ! -x "$VENV/bin/python" ]; then
    echo "setup: creating $VENV"
    python3 -m venv "$VENV"
fi
if ! have_version || ! have_extras; then
    # numpy and safetensors are only for the interoperability tests and users' own scripts (loading our .npy
    # datasets and .safetensors models).
    echo "setup: installing torch==$TORCH_VERSION, numpy and safetensors into $VENV (about 4.6 GB, CUDA-capable wheel that also runs on CPU)"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check --no-cache-dir "torch==$TORCH_VERSION" numpy safetensors
fi
site=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
# A stable path for cargo's [env] LIBTORCH, whatever the Python minor version is.
ln -sfn "$site/torch" "$VENV/torch"
echo "setup: libtorch ready at $VENV/torch ($(( $(date +%s) - start )) s)"
