"""Mask AP50 per class on a YOLO-seg validation split, over all instances and over those at least S px across.

    .venv/bin/python tools/ap_by_size.py --data ~/.cache/firebim/faces-v7 [--model M.onnx] [--min-px 8,12,16]

The campaign's validation faces are whole 640-px cube-map faces, as a survey segments them, so they hold
assets seen from across a room: on data v7 most sprinklers are under 12 px wide there, and half the smoke
detectors. Which part of the gap to the 0.80 asked is those? This runs the product's own decoder
(firebim.segment.stage.SegmentModel, no verifier: the detector's masks, as Ultralytics' val judges them) at a
low threshold on every face, matches each detection to the unmatched ground truth of its class with the
highest mask IoU >= 0.5 (greedy by score), and computes AP50 (COCO's 101 points) per class:
- over every instance (what `train.py` records, up to the two evaluators' small differences);
- with the instances under S px (the larger side of their box) ignored, as COCO's area ranges do: they count
  neither as missed nor, when a detection matches one, as a false positive (a detection whose best match is
  an ignored instance is dropped).
A survey sees an asset from several places and keeps its best views, so the second figure is closer to what
recall end to end depends on; it is a diagnosis, not a replacement for the issue's measure.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import sys

import cv2
import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent / "train"))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from apmetric import ap101  # noqa: E402  (COCO's 101-point AP, shared with the verifier's training)
from eval_real import iou as box_iou  # noqa: E402  (IoU of two xyxy boxes, the real-photo check's)


def polygons(label: pathlib.Path) -> list[tuple[int, np.ndarray]]:
    """A YOLO-seg label file's instances: (class, polygon in 0-1 image coordinates)."""
    out = []
    for line in label.read_text().splitlines():
        v = line.split()
        if len(v) < 7:
            continue
        out.append((int(v[0]), np.array(v[1:], np.float64).reshape(-1, 2)))
    return out


def mask_ious(found: list[tuple[int, float, np.ndarray]], gts: list[tuple[int, np.ndarray, float]]) -> np.ndarray:
    """Mask IoU of each detection (rows) with each ground-truth instance (columns)."""
    return np.array([[np.logical_and(m, gm).sum() / max(np.logical_or(m, gm).sum(), 1) for _, gm, _ in gts]
                     for _, _, m in found]).reshape(len(found), len(gts))


def match_face(found: list[tuple[int, float, np.ndarray]], gts: list[tuple[int, np.ndarray, float]], min_px: float,
               ious: np.ndarray | None = None) -> list[tuple[int, float, bool]]:
    """One face's detections (class, score, mask), by score, judged against its ground truth (class, mask, size in
    px): (class, score, hit) for each detection that counts. A detection takes the unmatched instance of its
    class with the highest mask IoU >= 0.5; one that takes an instance under `min_px` is left out (ignored).
    `ious`: `mask_ious(found, gts)`, when the caller has it already."""
    ious = mask_ious(found, gts) if ious is None else ious
    used, out = set(), []
    for d in sorted(range(len(found)), key=lambda d: -found[d][1]):
        c, score, _ = found[d]
        best, at = 0.5, None
        for g, (gc, _, _) in enumerate(gts):
            if gc != c or g in used:
                continue
            if ious[d, g] >= best:
                best, at = ious[d, g], g
        if at is not None:
            used.add(at)
            if gts[at][2] < min_px:
                continue          # matched an ignored instance: neither hit nor false alarm
        out.append((c, score, at is not None))
    return out


def what_took(found: list[tuple[int, float, np.ndarray]], gts: list[tuple[int, np.ndarray, float]], threshold: float,
              ious: np.ndarray | None = None) -> list[tuple[int, int]]:
    """For each ground-truth instance (class, mask, size): (its class, the class of the detection scoring at least
    `threshold` that covers it best, at mask IoU >= 0.5, whatever its class; -1 when none does). `ious`: as for
    `match_face`."""
    ious = mask_ious(found, gts) if ious is None else ious
    out = []
    for g, (gc, _, _) in enumerate(gts):
        best, took = 0.5, -1
        for d, (c, score, _) in enumerate(found):
            if score >= threshold and ious[d, g] >= best:
                best, took = ious[d, g], c
        out.append((gc, took))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="YOLO-seg dataset with data.yaml and images/val, labels/val")
    ap.add_argument("--model", default=None, help="ONNX (default: the bundled model)")
    ap.add_argument("--min-px", default="8,12,16", help="sizes under which instances are ignored, comma-separated")
    ap.add_argument("--conf", type=float, default=0.001, help="lowest detector score kept (without --verifier)")
    ap.add_argument("--verifier", action="store_true",
                    help="the detections as a survey judges them: the bundled verifier re-scores (and may relabel) "
                         "the detector's candidates above its candidate threshold (0.05)")
    ap.add_argument("--candidates", type=float, default=None,
                    help="with --verifier: the lowest detector score it re-judges (default: the stage's, 0.05)")
    ap.add_argument("--json", help="write the table here")
    a = ap.parse_args()
    import yaml
    from firebim import resources
    from firebim.runtime.classes import CLASS_NAMES, PERSON
    from firebim.segment.stage import SegmentModel, SegmentParams, judged
    data = pathlib.Path(a.data).expanduser()
    if not (data / "data.yaml").is_file():
        print(f"{data}: no data.yaml, not a YOLO dataset (`make faces-v7` renders the campaign's)", file=sys.stderr)
        return 2
    names = yaml.safe_load((data / "data.yaml").read_text())["names"]
    names = [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names)
    params = SegmentParams(verifier="auto" if a.verifier else "")
    if a.candidates is not None:
        params = dataclasses.replace(params, verifier_candidates=a.candidates)
    model = SegmentModel(str(a.model or resources.default_model()), params)
    if a.verifier and model.verifier is None:
        print("--verifier: the bundled verifier does not apply to this model", file=sys.stderr)
        return 2
    # the model's classes in the dataset's order, by name (label_of: a Fire-ART id + 1, person -1, neither 0)
    named = [CLASS_NAMES[lab - 1] if lab > 0 else (PERSON if lab < 0 else None) for lab in model.label_of.tolist()]
    ds_of = [names.index(n) if n in names else -1 for n in named]
    fire = np.array([n != PERSON for n in names])
    sizes = [0] + [int(s) for s in a.min_px.split(",") if s]
    dets = {s: {c: ([], []) for c in range(len(names))} for s in sizes}   # size -> class -> (scores, tp)
    n_gt = {s: np.zeros(len(names), int) for s in sizes}
    # who takes each instance at the score a survey keeps (the detector's threshold, or the verifier's): confusions
    threshold = model.verify_threshold if a.verifier else model.params.score_threshold
    took = np.zeros((len(names), len(names) + 1), int)   # [instance class, detection class or the last: missed]
    unseen = np.zeros(len(names), int)                    # instances no detection covers at any score kept
    boxed = np.zeros(len(names), int)                     # ... of them, those a detection's box covers
    faces = sorted(p for p in (data / "images" / "val").iterdir() if p.suffix.lower() in (".jpg", ".png"))
    if not faces:
        print(f"{data}/images/val: no faces", file=sys.stderr)
        return 2
    for i, f in enumerate(faces):
        img = cv2.imread(str(f))
        if img is None:
            print(f"{f}: unreadable, skipped", file=sys.stderr)
            continue
        h, w = img.shape[:2]
        lab = data / "labels" / "val" / (f.stem + ".txt")
        gts = []
        for c, xy in (polygons(lab) if lab.exists() else []):
            xy = xy * [w, h]
            m = np.zeros((h, w), np.uint8)
            cv2.fillPoly(m, [np.round(xy).astype(np.int32)], 1)
            side = float(max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1])))
            gts.append((c, m.astype(bool), side))
        if a.verifier:   # (a class the dataset does not have, e.g. person, is dropped)
            raw = [(names.index(n), s, b, m) for n, s, b, m in judged(model, img)[0] if n in names]
        else:
            raw = [(ds_of[c], s, b, m) for c, s, b, m in model.detect(img, a.conf) if ds_of[c] >= 0]
        found = [(c, s, m) for c, s, _, m in raw]
        ious = mask_ious(found, gts)   # once per face: every judgement below reads it
        for gc, tc in what_took(found, gts, threshold, ious):
            took[gc, tc] += 1
        for (gc, gm, _), (_, tc) in zip(gts, what_took(found, gts, -np.inf, ious)):
            if tc >= 0:
                continue
            unseen[gc] += 1
            # no mask covers it, but a box may (IoU >= 0.5): found, its mask too coarse (the model's masks are 1/4
            # of the input's resolution)
            ys, xs = np.nonzero(gm)
            gb = np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], float) if len(xs) else None
            boxed[gc] += gb is not None and any(box_iou(np.asarray(b, float), gb) >= 0.5 for _, _, b, _ in raw)
        for s in sizes:
            for c, _, side in gts:
                n_gt[s][c] += side >= s
            for c, score, hit in match_face(found, gts, s, ious):
                dets[s][c][0].append(score)
                dets[s][c][1].append(hit)
        if (i + 1) % 100 == 0:
            print(f"{i + 1}/{len(faces)} faces", file=sys.stderr, flush=True)
    table = {}
    for s in sizes:
        per = {names[c]: ap101(np.array(dets[s][c][0]), np.array(dets[s][c][1], bool), int(n_gt[s][c]))
               for c in range(len(names))}
        aps = [v for k, v in per.items() if k != PERSON and np.isfinite(v)]
        table[f">= {s} px" if s else "all"] = {"mask_ap50": round(float(np.mean(aps)), 4),
                                                "instances": int(n_gt[s][fire].sum()),
                                                "by_class": {k: (round(v, 4) if np.isfinite(v) else None)
                                                             for k, v in per.items()}}
    cols = list(table)
    print(f"{'class':26s}" + "".join(f"{c:>12s}" for c in cols))
    for k in names:
        print(f"{k:26s}" + "".join(f"{table[c]['by_class'][k] if table[c]['by_class'][k] is not None else float('nan'):12.3f}"
                                  for c in cols))
    print(f"{'mean, asset classes':26s}" + "".join(f"{table[c]['mask_ap50']:12.3f}" for c in cols))
    print(f"{'instances, asset classes':26s}" + "".join(f"{table[c]['instances']:12d}" for c in cols))
    lowest = min(model.params.score_threshold, model.params.verifier_candidates) if a.verifier else a.conf
    print(f"\nwho takes each instance at score >= {threshold:.2f} (mask IoU >= 0.5, any class; 'of them unseen': "
          f"covered by no detection's mask at all, the detector's score >= {lowest:g}; 'boxed': of those, covered by a "
          f"detection's box, IoU >= 0.5):")
    confusion = {}
    for c, k in enumerate(names):
        n = int(took[c].sum())
        if not n:
            continue
        others = sorted(((int(took[c, o]), names[o]) for o in range(len(names)) if o != c and took[c, o]), reverse=True)
        confusion[k] = {"instances": n, "right": int(took[c, c]), "missed": int(took[c, -1]),
                        "unseen": int(unseen[c]), "boxed": int(boxed[c]), "as": {o: v for v, o in others}}
        print(f"  {k:26s} {n:4d}: right {took[c, c]:4d}, missed {took[c, -1]:4d} (of them unseen {unseen[c]:4d}, boxed {boxed[c]:3d})"
              + "".join(f", as {o} {v}" for v, o in others[:3]))
    table["confusion"] = {"threshold": threshold, "by_class": confusion}
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(table, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
