"""Review closes the loop: a reviewer's verdicts on a survey's detections become training data.

report.html carries the survey's assets and the camera poses that saw them (model coordinates) and a
control per asset: confirm, reject, or re-label as another class. "Save review" downloads
`review-<survey>.json` (`firebim.review/v1`), offline, in the browser. `firebim review import REVIEW
--frames DIR --out DATASET` then cuts, from each reviewed asset's observing frames, the 640² view at the
cube-map faces' 90° field of view centred on the asset (the scale the model sees in a survey), and labels
in it every asset the review kept, with its reviewed class: a rejected detection becomes a hard negative
(its pixels stay unlabelled), a re-labelled one carries its new class, an asset left unreviewed keeps the
class it was detected as. The result is a YOLO segmentation dataset (boxes as rectangles) that
`firebim train --data DATASET` accepts.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

import cv2
import numpy as np

from firebim.bim_writer.review_page import SCHEMA
from firebim.runtime.classes import CLASS_NAMES, PERSON
from firebim.split.stage import FaceSpec, forward_maps

VIEW_PX = 640
VIEW_FOV_DEG = 90.0
# Typical visible size (width, height) in metres of each class, for the label box of a reviewed asset.
NOMINAL_SIZE_M = {
    "fire_extinguisher": (0.18, 0.62), "fire_exit_sign": (0.40, 0.18), "fire_door_sign": (0.28, 0.10),
    "fire_alarm": (0.17, 0.17), "emergency_light": (0.35, 0.12), "smoke_detector": (0.12, 0.12),
    "fire_hose_reel": (0.62, 0.62), "piping_system": (1.0, 0.12), "sprinkler": (0.07, 0.07),
    "fire_call_point": (0.095, 0.095), "emergency_door_release": (0.095, 0.095), "fire_blanket": (0.28, 0.32),
    "fire_equipment_sign": (0.21, 0.21), "firefighting_lift_switch": (0.12, 0.14),
    "hidden_fire_equipment": (0.65, 0.80),
}


class ReviewError(ValueError):
    """A review file that cannot be imported; the message names the file and what is wrong."""


def _view(world_from_camera: np.ndarray, p: np.ndarray):
    """The FaceSpec of a 90° view from a camera centred on world point p."""
    d = (p - world_from_camera[:3, 3]) @ world_from_camera[:3, :3]
    yaw = math.degrees(math.atan2(d[0], d[2]))
    pitch = -math.degrees(math.atan2(d[1], math.hypot(d[0], d[2])))
    return FaceSpec(0, pitch, yaw, VIEW_PX, VIEW_FOV_DEG)


def _box(face, world_from_camera: np.ndarray, p: np.ndarray, cls: str):
    """Pixel box (x0, y0, x1, y1) of an asset of class `cls` at p in the view, or None if not in front."""
    d = ((p - world_from_camera[:3, 3]) @ world_from_camera[:3, :3]) @ face.rotation
    if d[2] <= 0.05:
        return None
    w, h = NOMINAL_SIZE_M.get(cls, (0.2, 0.2))
    f, c = face.focal_px, (face.res_px - 1) / 2.0
    x, y = d[0] / d[2] * f + c, d[1] / d[2] * f + c
    hw, hh = f * w / 2 / d[2], f * h / 2 / d[2]
    x0, y0, x1, y1 = max(x - hw, 0), max(y - hh, 0), min(x + hw, face.res_px), min(y + hh, face.res_px)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    return x0, y0, x1, y1


def load_review(path: str | pathlib.Path) -> dict:
    p = pathlib.Path(path)
    try:
        doc = json.loads(p.read_text())
    except OSError as exc:
        raise ReviewError(f"{p}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReviewError(f"{p}: not a review file (not JSON: {exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
        raise ReviewError(f"{p}: not a review file (schema {doc.get('schema') if isinstance(doc, dict) else None!r},"
                          f" expected {SCHEMA!r}); save one from a survey's report.html")
    for i, a in enumerate(doc.get("assets", [])):
        if a.get("decision") not in (None, "unreviewed", "confirm", "reject", "relabel"):
            raise ReviewError(f"{p}: assets[{i}] ({a.get('id')}): unknown decision {a.get('decision')!r}")
        if a.get("decision") == "relabel" and a.get("new_class") not in CLASS_NAMES:
            raise ReviewError(f"{p}: assets[{i}] ({a.get('id')}): re-labelled as {a.get('new_class')!r}, "
                              f"not one of the 15 Fire-ART ids")
        for n in a.get("frames", []):
            if n not in doc.get("cameras", {}):
                raise ReviewError(f"{p}: assets[{i}] ({a.get('id')}): frame {n!r} has no camera pose")
    return doc


def final_class(a: dict) -> str | None:
    d = a.get("decision") or "unreviewed"
    if d == "reject":
        return None
    return a["new_class"] if d == "relabel" else a["class"]


def import_review(review: str | pathlib.Path, frames_dir: str | pathlib.Path, out: str | pathlib.Path) -> dict:
    """Write a YOLO segmentation dataset from a review; returns its counts."""
    doc = load_review(review)
    frames_dir, out = pathlib.Path(frames_dir), pathlib.Path(out)
    names = list(CLASS_NAMES) + [PERSON]
    (out / "images" / "train").mkdir(parents=True, exist_ok=True)
    (out / "labels" / "train").mkdir(parents=True, exist_ok=True)
    cams = {n: np.asarray(T, np.float64) for n, T in doc["cameras"].items()}
    assets = doc.get("assets", [])
    counts = {n: 0 for n in names}
    decisions = {"confirm": 0, "reject": 0, "relabel": 0, "unreviewed": 0}
    images, missing = 0, set()
    cache: dict[str, np.ndarray | None] = {}
    for a in assets:
        decisions[a.get("decision") or "unreviewed"] += 1
        if (a.get("decision") or "unreviewed") == "unreviewed":
            continue  # views are cut around reviewed assets only
        for fname in a.get("frames", []):
            if fname not in cache:
                img = cv2.imread(str(frames_dir / fname))
                cache[fname] = img
                if img is None:
                    missing.add(fname)
            img = cache[fname]
            if img is None:
                continue
            T = cams[fname]
            face = _view(T, np.asarray(a["position_m"], np.float64))
            mx, my = forward_maps(img.shape[1], img.shape[0], face)
            view = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            lines = []
            for b in assets:
                cls = final_class(b)
                if cls is None:
                    continue
                box = _box(face, T, np.asarray(b["position_m"], np.float64), cls)
                if box is None:
                    continue
                x0, y0, x1, y1 = (v / VIEW_PX for v in box)
                lines.append(f"{names.index(cls)} {x0:.5f} {y0:.5f} {x1:.5f} {y0:.5f} {x1:.5f} {y1:.5f} "
                             f"{x0:.5f} {y1:.5f}")
                counts[cls] += 1
            stem = f"{doc['survey_id']}_{a['id']}_{pathlib.Path(fname).stem}"
            cv2.imwrite(str(out / "images" / "train" / f"{stem}.jpg"), view, [cv2.IMWRITE_JPEG_QUALITY, 92])
            (out / "labels" / "train" / f"{stem}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
            images += 1
    if images == 0:
        raise ReviewError(f"{review}: no view could be cut: " + (
            f"frames not found in {frames_dir}: {', '.join(sorted(missing)[:5])}" if missing
            else "no asset was reviewed"))
    (out / "data.yaml").write_text("train: images/train\nval: images/train\nnames:\n" +
                                   "".join(f"  {i}: {n}\n" for i, n in enumerate(names)))
    result = {"survey_id": doc["survey_id"], "images": images, "decisions": decisions, "instances": counts,
              "frames_missing": sorted(missing)}
    (out / "review_import.json").write_text(json.dumps(result, indent=1))
    return result


def main_cli(a) -> int:
    try:
        res = import_review(a.review, a.frames, a.out)
    except ReviewError as exc:
        print(f"firebim review import: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: res[k] for k in ("images", "decisions")}))
    return 0


def register(sub) -> None:
    p = sub.add_parser("review", help="turn a reviewed survey report into training data",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    rs = p.add_subparsers(dest="review_command", metavar="ACTION", required=True)
    i = rs.add_parser("import", help="a saved review file + the survey's frames -> a YOLO dataset",
                      description="Cut a 640x640 view at 90 degrees around each reviewed asset from the frames that "
                                  "saw it, label the assets the review kept with their reviewed classes, and write a "
                                  "YOLO segmentation dataset (data.yaml, images/, labels/) for `firebim train`.")
    i.add_argument("review", help="review-<survey>.json saved from report.html")
    i.add_argument("--frames", required=True, help="the survey's frames (the folder given to firebim run/submit)")
    i.add_argument("--out", required=True, help="dataset folder to write")
    i.set_defaults(func=main_cli)
