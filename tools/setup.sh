#!/usr/bin/env bash
# Fresh-machine set-up: a virtual environment in .venv with mavland. Safe to re-run.
#
#   bash tools/setup.sh            everything: the runtime, the training extra (torch, CPU build), the cluster
#                                  extra (Ray) and the test tools (what .ci/run and the README's tests need)
#   bash tools/setup.sh runtime    the runtime only: demo, fly, sitl, eval / benchmark of cards (no torch)
#   bash tools/setup.sh train      the runtime and the training extra
#
# The runtime goes in first, so a failure in an extra leaves a working `mavland demo`. torch comes from
# PyTorch's CPU wheel index (a plain `torch` from the default index is the multi-GB CUDA build on Linux);
# where that index cannot be reached, from the default index (on this project's machines, a CPU build on disk).
set -euo pipefail
cd "$(dirname "$0")/.."
WHAT=${1:-all}
case "$WHAT" in runtime|train|all) ;; *) echo "tools/setup.sh: error: unknown part '$WHAT' (runtime, train or all)" >&2; exit 2 ;; esac
PY=${PYTHON:-python3}
TORCH="torch==2.13.0"  # pinned: the version every card here was trained and tested with
TORCH_CPU_INDEX=${TORCH_CPU_INDEX:-https://download.pytorch.org/whl/cpu}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
PIP=(.venv/bin/python -m pip install --quiet)
"${PIP[@]}" --upgrade pip >/dev/null
"${PIP[@]}" -e .
.venv/bin/python -c "import jsbsim, cv2, mavsdk, pymavlink, rerun, gymnasium, onnxruntime, mavland; print('mavland runtime ready:', mavland.__version__)"
[ "$WHAT" = runtime ] && exit 0

if ! .venv/bin/python -c "import torch, sys; sys.exit(torch.__version__.split('+')[0] != '${TORCH#torch==}')" 2>/dev/null; then
  if ! "${PIP[@]}" --retries 1 --timeout 20 --index-url "$TORCH_CPU_INDEX" --extra-index-url https://pypi.org/simple "$TORCH"; then
    echo "tools/setup.sh: PyTorch's CPU index ($TORCH_CPU_INDEX) cannot be reached; torch from the default index" >&2
    "${PIP[@]}" "$TORCH"
  fi
fi
if [ "$WHAT" = train ]; then
  "${PIP[@]}" -e ".[train]"
else
  "${PIP[@]}" -e ".[train,cluster,dev]"
fi
.venv/bin/python -c "import torch; print('mavland training ready: torch', torch.__version__, '(CUDA build)' if torch.version.cuda else '(CPU build)')"
[ "$WHAT" = all ] && .venv/bin/python -c "import ray.tune, pytest; print('mavland cluster + test tools ready')"
exit 0
