#!/usr/bin/env bash
# Optional training environment (.venv-train): Ultralytics (AGPL) with a torch/torchvision pair
# that imports on this machine (both lie on disk for Python 3.11). Never imported by a service.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ ! -x .venv-train/bin/python ] || ! .venv-train/bin/python -c "import ultralytics, torchvision" 2>/dev/null; then
  python3 -m venv .venv-train
  .venv-train/bin/python -m pip install -q --upgrade pip
  .venv-train/bin/python -m pip install -q torch==2.14.1 torchvision==0.29.1
  .venv-train/bin/python -m pip install -q -r tools/train/requirements.txt
fi
