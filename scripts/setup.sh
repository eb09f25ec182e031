#!/usr/bin/env bash
# Set-up on a fresh machine: the system library open3d needs, torch (CPU build), the toolkit.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}

# open3d loads libusb-1.0 at import time.
if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null
  elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then
    sudo apt-get update -qq && sudo apt-get install -y -qq libusb-1.0-0 >/dev/null
  else
    echo "open3d needs the system library libusb-1.0. Install it, then run this again:" >&2
    echo "    sudo apt-get install -y libusb-1.0-0      (Debian/Ubuntu)" >&2
    exit 1
  fi
fi

# torch first, so that pip does not pull a multi-GB CUDA build to satisfy 'torch>=...'.
if ! "$PY" -c "import torch" 2>/dev/null; then
  "$PY" -m pip install -q "$TORCH_SPEC"
fi
# ray: offroad-data build --executor ray; deploy: offroad-irl export --format onnx and
# costmap (onnxruntime, rasterio)
"$PY" -m pip install -q -e ".[dev,ray,deploy,tensorboard]"
"$PY" -c "import open3d, torch, rosbags; print('set-up done: open3d', open3d.__version__, '| torch', torch.__version__)"
