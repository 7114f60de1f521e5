"""Mask mAP of ONNX exports on a YOLO-seg validation split with Ultralytics' own evaluator.

    .venv-train/bin/python tools/train/val_onnx.py --data DATASET MODEL.onnx [MODEL2.onnx ...]

Optional tool (Ultralytics, AGPL; never imported by a service). Used to check that the INT8 variant
(tools/quantize.py) keeps the fp32 model's accuracy: both run in the same call on the same images
at the ONNX input size.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


def main() -> int:
    from train import offline_env
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder with data.yaml (e.g. firebim synth-faces output)")
    ap.add_argument("models", nargs="+")
    a = ap.parse_args()
    offline_env(pathlib.Path(tempfile.mkdtemp(prefix="yolo-cfg-")))
    from ultralytics import YOLO
    rows = {}
    for m in a.models:
        r = YOLO(m, task="segment").val(data=str(pathlib.Path(a.data) / "data.yaml"), imgsz=640, batch=1,
                                        plots=False, device="cpu", verbose=False)
        rows[pathlib.Path(m).name] = {"mask_map50": round(float(r.seg.map50), 4), "mask_map50_95": round(float(r.seg.map), 4),
                                      "box_map50": round(float(r.box.map50), 4)}
        print(m, rows[pathlib.Path(m).name], flush=True)
    print(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
