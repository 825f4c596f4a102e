#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install the project into it.
#   bash scripts/setup_env.sh        # runtime dependencies
#   bash scripts/setup_env.sh dev    # plus the test/dev extras and mediapipe (the photo detector)
# torch is installed FIRST and pinned (TORCH_SPEC, default torch==2.13.0, the CPU wheel on the
# project machines): installing the project first would let pip pull a multi-GB CUDA build.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
PY=${PYTHON:-python3}
if [ ! -x "$VENV/bin/python" ]; then
  "$PY" -m venv "$VENV"
fi
pip_q() { "$VENV/bin/python" -m pip install -q --disable-pip-version-check "$@"; }
if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
  pip_q "$TORCH_SPEC"
fi
if [ "${1:-}" = "dev" ]; then
  pip_q -e ".[dev]"
  # The built-in 2D joint detector (posebits/detector.py): mediapipe 0.10.14, whose wheel ships the
  # BlazePose models, with --no-deps so that its opencv-contrib-python / jax requirements never
  # replace opencv-python-headless or touch numpy/torch; its real runtime requirements (absl-py,
  # attrs, flatbuffers, protobuf<5, matplotlib) come with the dev extra (pyproject: detect).
  if ! "$VENV/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('mediapipe') != '0.10.14')" \
      >/dev/null 2>&1; then
    pip_q --no-deps "mediapipe==0.10.14"
  fi
else
  pip_q -e .
fi
