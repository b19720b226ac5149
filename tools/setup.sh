#!/usr/bin/env bash
# Sets up torchtrack from nothing in ./.venv (idempotent).
#
#   bash tools/setup.sh          the package: PyTorch's CPU build first (so that no multi-GB
#                                CUDA build is pulled), then torchtrack and its dependencies
#   bash tools/setup.sh --test   also what the tests use: pytest, a BVH reader, selenium with
#                                Debian's chromium (the annotation page's browser test) and
#                                MediaPipe (auto-init); the tests that need them skip without
set -euo pipefail
cd "$(dirname "$0")/.."
want_test=0
for a in "$@"; do
  case "$a" in
    --test) want_test=1 ;;
    *) echo "setup.sh: unknown option $a (use --test)" >&2; exit 2 ;;
  esac
done
PY=${PYTHON:-python3}
quiet() { grep -vE "^WARNING: Location|BuildBackendWarning|^ *!!|^ *\*+$|^ *$|careful with folders|name as your package|WheelFile" || true; }
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
if ! .venv/bin/python -c "import torch" >/dev/null 2>&1; then
  echo "setup: installing PyTorch (CPU build)" >&2
  .venv/bin/python -m pip install -q "torch==2.13.0" 2>&1 | quiet
  .venv/bin/python -c "import torch" 2>/dev/null || { echo "setup: torch failed to install" >&2; exit 1; }
fi
if [ "$want_test" = 1 ]; then
  echo "setup: installing torchtrack with its test and autoinit extras" >&2
  .venv/bin/python -m pip install -q -e ".[test,autoinit]" 2>&1 | quiet
  # mediapipe declares opencv-contrib-python (a second cv2) and jax, which pose does not use.
  .venv/bin/python -c "import mediapipe" >/dev/null 2>&1 \
    || .venv/bin/python -m pip install -q --no-deps "mediapipe==0.10.14" 2>&1 | quiet \
    || echo "setup: mediapipe not installed; the auto-init tests will skip" >&2
  if ! command -v chromium >/dev/null 2>&1 || ! command -v chromedriver >/dev/null 2>&1; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
      echo "setup: installing Debian's chromium for the browser test" >&2
      { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
          chromium chromium-driver; } >/dev/null 2>&1 \
        || echo "setup: chromium not installed; the browser test will skip" >&2
    else
      echo "setup: no chromium (needs root and apt-get); the browser test will skip" >&2
    fi
  fi
else
  echo "setup: installing torchtrack" >&2
  .venv/bin/python -m pip install -q -e . 2>&1 | quiet
fi
.venv/bin/python -c "import torchtrack, kornia, cv2, pytorch_kinematics" \
  || { echo "setup: torchtrack failed to install" >&2; exit 1; }
echo "setup: ready (.venv)" >&2
