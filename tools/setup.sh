#!/usr/bin/env bash
# Fresh-machine set-up: a virtual environment in .venv with mavland, its training extra
# (torch pinned to the CPU build 2.13.0), the cluster extra (Ray) and the test tools. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip >/dev/null
# torch first, pinned: a bare or open-ended "torch" would pull a multi-GB CUDA build.
.venv/bin/python -m pip install --quiet "torch==2.13.0"
.venv/bin/python -m pip install --quiet -e ".[train,cluster,dev]"
.venv/bin/python -c "import torch, jsbsim, cv2, mavsdk, pymavlink, rerun, gymnasium, onnxruntime, ray.tune; print('mavland environment ready: torch', torch.__version__)"
