#!/usr/bin/env bash
# After the bundled model changed: record Ultralytics' own predictions of the new ONNX on the decoder
# fixture's faces (tests/test_decoder_equivalence.py compares firebim's decoder with them).
set -euo pipefail
cd "$(dirname "$0")/../.."
d=$(mktemp -d)
.venv/bin/python - "$d" <<'PY'
import sys, numpy as np
fx = np.load("tests/fixtures/decoder_fixture.npz")
for i in range(int(fx["n_faces"])):
    open(f"{sys.argv[1]}/face{i}.jpg", "wb").write(fx[f"face{i}_jpeg"].tobytes())
PY
.venv-train/bin/python tools/train/record_decoder_fixture.py "$d"/face*.jpg --model models/firebim-yolov8n-seg.onnx \
  --out tests/fixtures/decoder_fixture.npz
rm -rf "$d"
