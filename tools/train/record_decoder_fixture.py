"""Record Ultralytics' own predictions of the bundled ONNX model on a few faces, as a test fixture.

    .venv-train/bin/python tools/train/record_decoder_fixture.py FACE.jpg... --model models/M.onnx \
        --out tests/fixtures/decoder_fixture.npz

tests/test_decoder_equivalence.py runs firebim's decoder on the same faces and compares boxes, masks,
classes and scores. Ultralytics is only imported here (training environment).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("faces", nargs="+")
    ap.add_argument("--model", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--conf", type=float, default=0.25)
    a = ap.parse_args()
    sys.path.insert(0, str(pathlib.Path(__file__).parent))
    from train import offline_env
    offline_env(pathlib.Path(tempfile.mkdtemp()) / "cfg")
    import cv2
    from ultralytics import YOLO
    model = YOLO(a.model, task="segment")
    arrays = {}
    for i, path in enumerate(a.faces):
        data = pathlib.Path(path).read_bytes()
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        r = model.predict(img, imgsz=640, conf=a.conf, iou=0.7, device="cpu", verbose=False, retina_masks=False)[0]
        arrays[f"face{i}_jpeg"] = np.frombuffer(data, np.uint8)
        n = 0 if r.boxes is None else len(r.boxes)
        arrays[f"face{i}_boxes"] = r.boxes.xyxy.numpy().astype(np.float32) if n else np.zeros((0, 4), np.float32)
        arrays[f"face{i}_cls"] = r.boxes.cls.numpy().astype(np.int32) if n else np.zeros(0, np.int32)
        arrays[f"face{i}_conf"] = r.boxes.conf.numpy().astype(np.float32) if n else np.zeros(0, np.float32)
        masks = r.masks.data.numpy().astype(bool) if n else np.zeros((0, 640, 640), bool)
        arrays[f"face{i}_masks"] = np.packbits(masks, axis=-1)
        arrays[f"face{i}_shape"] = np.array(masks.shape, np.int32)
        print(f"{path}: {n} detections")
    arrays["n_faces"] = np.array(len(a.faces))
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(a.out, **arrays)
    print(f"wrote {a.out} ({os.path.getsize(a.out) / 1e3:.0f} kB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
