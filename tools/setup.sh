#!/usr/bin/env bash
# One-time setup: Debian packages the wheels need, then .venv with the pinned dependencies.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
for pkg in libusb-1.0-0 ffmpeg libgomp1 prometheus postgresql chromium chromium-driver; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${need[*]}"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
fi

PY=${PY:-python3}
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv"
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
echo "setup: installing pinned dependencies (requirements.txt)"
.venv/bin/python -m pip install -q -r requirements.txt
# the package (firebim, from services/); its build generates the protobuf code into services/v1.
# A stale .pth of the former layout (protobuf code in build/gen) would shadow it: removed.
rm -f .venv/lib/python3*/site-packages/firebim_proto_gen.pth
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
echo "setup: done"
