#!/usr/bin/env bash
# One-time setup: Debian packages the wheels need, then .venv with the pinned dependencies.
#   tools/setup.sh demo   what running firebim needs (make demo): libusb (Open3D), ffmpeg, libgomp; requirements.txt
#   tools/setup.sh test   (default) also what the tests need (make test): Prometheus and PostgreSQL (their tests),
#                         Chromium and its driver (the report's review test); requirements-dev.txt
set -euo pipefail
cd "$(dirname "$0")/.."
WHAT=${1:-test}
case "$WHAT" in
  demo) debs="libusb-1.0-0 ffmpeg libgomp1"; reqs=requirements.txt;;
  test) debs="libusb-1.0-0 ffmpeg libgomp1 prometheus postgresql chromium chromium-driver"; reqs=requirements-dev.txt;;
  *) echo "usage: $0 [demo|test]" >&2; exit 2;;
esac

need=()
for pkg in $debs; do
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
echo "setup: installing pinned dependencies ($reqs)"
.venv/bin/python -m pip install -q -r "$reqs"
# the package (firebim, from services/); its build generates the protobuf code into services/v1.
# A stale .pth of the former layout (protobuf code in build/gen) would shadow it: removed.
rm -f .venv/lib/python3*/site-packages/firebim_proto_gen.pth
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
echo "setup: done"
