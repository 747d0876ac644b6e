#!/usr/bin/env bash
# Set up hmr-studio in ./.venv (idempotent). torch is installed first, pinned to 2.13.0, so that
# nothing later pulls a multi-GB CUDA build: on this kind of machine pip finds the CPU wheel on disk.
# Elsewhere, point TORCH_PIP_ARGS at a CPU wheel index, e.g. TORCH_PIP_ARGS="--index-url <cpu index>".
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q ${TORCH_PIP_ARGS:-} "torch==2.13.0"
# HMR_EXTRAS=blazepose adds the optional BlazePose detector (about 500 MB: mediapipe, jax); the test
# set-up (README's "Set up and run the tests", .ci/run) adds it, so that BlazePose's tests run.
.venv/bin/python -m pip install -q -e ".[test${HMR_EXTRAS:+,$HMR_EXTRAS}]"
# Build Anny's cache once (about 50 s the first time, then about 1 s); it lives in ANNY_CACHE_DIR or ~/.cache/anny.
.venv/bin/python -c "from pipeline.body.model import BodyModel; BodyModel()" >/dev/null 2>&1 || \
  .venv/bin/python -c "from pipeline.body.model import BodyModel; BodyModel()"
