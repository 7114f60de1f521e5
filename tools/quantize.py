"""Static INT8 (QDQ) variant of a YOLO-seg ONNX model, detection head kept in fp32 (DESIGN §3.3:
all-node INT8 gave wrong boxes), calibrated on whole cube-map faces of a rendered benchmark scene.

    python tools/quantize.py [--model models/firebim-yolov8n-seg.onnx] [--out build/...int8.onnx]
                             [--scene smoke] [--frames 4]

Then it compares the two on the same faces: time per face through the segment stage's own decoder
(medians of interleaved runs) and agreement of the INT8 detections with fp32 (same class, mask IoU >= 0.5).
mAP on held-out faces: tools/train/val_onnx.py (Ultralytics' evaluator, optional dependencies).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def calibration_faces(scene: str, n_frames: int):
    import cv2
    from firebim.demo import ensure_scene
    from firebim.split.stage import Layout, split_panorama
    d = ensure_scene(ROOT / "scenes" / f"{scene}.yaml")
    frames = sorted((d / "frames").glob("*.jpg"))
    pick = [frames[i] for i in np.linspace(0, len(frames) - 1, n_frames).round().astype(int)]
    out = []
    for p in pick:
        out += [(f, pix) for f, pix in split_panorama(cv2.imread(str(p)), Layout())]
    return out


def quantize(model: str, out: str, faces) -> None:
    import onnx
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process
    from firebim.segment.stage import SegmentModel
    m = SegmentModel(model)

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter([{m.input_name: m.preprocess(pix)[0]} for _, pix in faces])

        def get_next(self):
            return next(self.it, None)

    pre = pathlib.Path(out).with_suffix(".pre.onnx")
    quant_pre_process(model, str(pre), skip_symbolic_shape=True)  # static shapes: no sympy needed
    head = [n.name for n in onnx.load(str(pre)).graph.node if "/model.22/" in n.name]
    quantize_static(str(pre), out, Reader(), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8, nodes_to_exclude=head)
    pre.unlink()
    # keep the metadata (class names, imgsz) the segment stage reads
    src, dst = onnx.load(model), onnx.load(out)
    del dst.metadata_props[:]
    for p in src.metadata_props:
        dst.metadata_props.add(key=p.key, value=p.value)
    onnx.save(dst, out)
    print(f"wrote {out} ({pathlib.Path(out).stat().st_size / 1e6:.1f} MB; head: {len(head)} nodes kept fp32)")


def compare(fp32: str, int8: str, faces, rounds: int = 3) -> dict:
    from firebim.segment.stage import SegmentModel, segment_face
    a, b = SegmentModel(fp32), SegmentModel(int8)
    times = {"fp32": [], "int8": []}
    for _ in range(rounds):          # interleaved, medians: the machine is shared
        for name, model in (("fp32", a), ("int8", b)):
            t0 = time.perf_counter()
            for f, pix in faces:
                segment_face(model, pix, f.pitch_deg, f.yaw_deg, f.fov_deg)
            times[name].append((time.perf_counter() - t0) / len(faces))
    matched = total_a = total_b = 0
    for f, pix in faces:
        ra = segment_face(a, pix, f.pitch_deg, f.yaw_deg, f.fov_deg).raw
        rb = segment_face(b, pix, f.pitch_deg, f.yaw_deg, f.fov_deg).raw
        total_a += len(ra)
        total_b += len(rb)
        used = set()
        for da in ra:
            for j, db in enumerate(rb):
                if j in used or db.class_name != da.class_name:
                    continue
                inter = (da.mask & db.mask).sum()
                if inter / max((da.mask | db.mask).sum(), 1) >= 0.5:
                    used.add(j)
                    matched += 1
                    break
    ms = {k: round(1000 * float(np.median(v)), 1) for k, v in times.items()}
    return {"faces": len(faces), "ms_per_face": ms, "speedup": round(ms["fp32"] / ms["int8"], 2),
            "fp32_detections": total_a, "int8_detections": total_b, "matched": matched,
            "recall_of_fp32": round(matched / max(total_a, 1), 3), "precision_vs_fp32": round(matched / max(total_b, 1), 3)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "firebim-yolov8n-seg.onnx"))
    ap.add_argument("--out", default=str(ROOT / "build" / "firebim-yolov8n-seg.int8.onnx"))
    ap.add_argument("--scene", default="smoke", help="benchmark scene whose faces calibrate (default smoke)")
    ap.add_argument("--frames", type=int, default=4, help="frames of it (18 faces each)")
    ap.add_argument("--compare-scene", default="case-one", help="scene whose faces the comparison uses")
    a = ap.parse_args()
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    quantize(a.model, a.out, calibration_faces(a.scene, a.frames))
    res = compare(a.model, a.out, calibration_faces(a.compare_scene, 3))
    print(json.dumps(res, indent=1))
    (ROOT / "build" / "int8.json").write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
