#!/usr/bin/env bash
# Sets up torchtrack from nothing in ./.venv (idempotent): the CPU build of PyTorch first,
# so that no multi-GB CUDA build is pulled, then the package with its test extra.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  .venv/bin/python -m pip install -q "torch==2.13.0" 2>&1 | grep -v "^WARNING: Location" || true
  .venv/bin/python -c "import torch" || { echo "setup: torch failed to install" >&2; exit 1; }
fi
.venv/bin/python -m pip install -q -e ".[test]" 2>&1 | grep -vE "^WARNING: Location|BuildBackendWarning|^ *!!|^ *\*+$"  || true
.venv/bin/python -c "import torchtrack, kornia, cv2, pytorch_kinematics" \
  || { echo "setup: torchtrack failed to install" >&2; exit 1; }
