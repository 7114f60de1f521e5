"""Patches for the second-stage verifier (firebim.segment.verify): what the bundled detector proposes, labelled.

    .venv/bin/python tools/train/verifier_data.py --faces ~/.cache/firebim/faces-v5 --out build/verifier/data.npz \
        [--train-images 6000] [--real ../shared/data/real/exit-signs-ccby]

Runs in the project's environment (onnxruntime; no Ultralytics). For each image the bundled detector is run
at a low score threshold (`--conf`, 0.05: the verifier must learn to judge what a threshold would otherwise
have to) and every asset detection becomes a patch (the verifier's own geometry) labelled with the class of
the ground-truth instance it covers (mask IoU >= 0.5), or `background` when it covers none (IoU < 0.3 with
every instance; detections in between are ambiguous and left out of training). Each ground-truth instance
also gives two patches of its own box, jittered in place and size, so classes the detector rarely proposes
(sprinklers) are seen too.

Images:
  - the dataset's training crops (320² at their native scale; each is placed, unscaled, in a grey 640² face
    so the detector sees assets at survey size), `--train-images` of them at random; the pasted real photos
    (`paste*`) among them;
  - the dataset's validation faces (whole 640² faces), every one: the evaluation set, never trained on;
  - the training split of the real exit-sign photos at survey scale (when `--real` exists), as
    tools/eval_real.py scores them; their valid/test splits stay held out.

For the evaluation, the mask IoU of each detection with each ground-truth instance of its image is kept
(pairs at >= 0.5), so any new class and score of the detections can be scored as mask AP50 later.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import pathlib
import random
import sys
import time

import cv2
import numpy as np

from firebim import resources
from firebim.runtime.classes import CLASS_NAMES, PERSON
from firebim.segment.stage import SegmentModel, SegmentParams
from firebim.segment.verify import BACKGROUND, PatchGeometry, patch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))
import eval_real  # noqa: E402  (tools/eval_real.py: the real set's loader and survey-scale windows)

TARGETS = list(CLASS_NAMES) + [PERSON, BACKGROUND]
S = 640


def read_labels(path: pathlib.Path, names: list[str], h: int, w: int):
    """(target index, polygon px) of a YOLO-seg label file."""
    out = []
    if not path.is_file():
        return out
    for line in path.read_text().splitlines():
        v = line.split()
        if len(v) < 7:
            continue
        name = names[int(v[0])]
        if name not in TARGETS:
            continue
        xy = np.array(v[1:], np.float64).reshape(-1, 2) * [w, h]
        out.append((TARGETS.index(name), xy))
    return out


def gt_masks(gts, h, w):
    ms = []
    for _, xy in gts:
        m = np.zeros((h, w), np.uint8)
        cv2.fillPoly(m, [np.round(xy).astype(np.int32)], 1)
        ms.append(m.astype(bool))
    return ms


def jitter(box, rng: random.Random):
    x0, y0, x1, y1 = box
    w, h = x1 - x0, y1 - y0
    s = rng.uniform(0.85, 1.2)
    cx, cy = (x0 + x1) / 2 + rng.uniform(-0.1, 0.1) * w, (y0 + y1) / 2 + rng.uniform(-0.1, 0.1) * h
    return np.array([cx - s * w / 2, cy - s * h / 2, cx + s * w / 2, cy + s * h / 2])


class Out:
    def __init__(self):
        self.patch, self.target, self.det_cls, self.det_score, self.image = [], [], [], [], []
        self.pairs = []          # (detection row, gt id, iou)
        self.gt_class, self.gt_image = [], []
        self.image_group, self.image_name = [], []

    def add_image(self, group: str, name: str) -> int:
        self.image_group.append(group)
        self.image_name.append(name)
        return len(self.image_group) - 1

    def add(self, p, target, det_cls, det_score, image):
        self.patch.append(p)
        self.target.append(target)
        self.det_cls.append(det_cls)
        self.det_score.append(det_score)
        self.image.append(image)
        return len(self.patch) - 1

    def save(self, path: pathlib.Path, meta: dict):
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(
            path, patch=np.array(self.patch, np.uint8), target=np.array(self.target, np.int16),
            det_cls=np.array(self.det_cls, np.int16), det_score=np.array(self.det_score, np.float32),
            image=np.array(self.image, np.int32), pairs=np.array(self.pairs, np.float64).reshape(-1, 3),
            gt_class=np.array(self.gt_class, np.int16), gt_image=np.array(self.gt_image, np.int32),
            image_group=np.array(self.image_group), image_name=np.array(self.image_name),
            targets=np.array(TARGETS), meta=json.dumps(meta))


def process(model: SegmentModel, out: Out, img, gts, group, name, geo, rng, with_gt_patches: bool,
            valid=None, source=None, labelled: set[int] | None = None):
    """Detections of one face (img: what the detector sees), labelled against gts (polygons in img px).
    With `valid` (x0, y0, x1, y1: where the crop `source` lies in img), detections centred outside it are left
    out and patches are cut from the crop itself, its edge repeated, as the stage cuts them from a whole face
    (not from the grey canvas). `labelled` (target indices) says which classes the image's labels cover, where
    they do not cover all: a detection of another class that covers no label is then unknown (target -1, not
    trained on), not background — the real exit-sign photos label only their signs, and their extinguishers,
    smoke detectors and call points are real assets (session 18: 556 such patches had been taught as background)."""
    def cut(box):
        if source is None:
            return patch(img, box, geo)
        return patch(source, np.asarray(box, np.float64) - [valid[0], valid[1], valid[0], valid[1]], geo)

    h, w = img.shape[:2]
    masks = gt_masks(gts, h, w)
    areas = [m.sum() for m in masks]
    im_id = out.add_image(group, name)
    gt_ids = []
    for (t, _), m in zip(gts, masks):
        out.gt_class.append(t)
        out.gt_image.append(im_id)
        gt_ids.append(len(out.gt_class) - 1)
    for c, s, box, m in model.detect(img):
        lab = int(model.label_of[c])
        if lab <= 0:
            continue
        if valid is not None:  # centre inside the real crop (not the grey padding)
            cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
            if not (valid[0] <= cx < valid[2] and valid[1] <= cy < valid[3]):
                continue
        ious = []
        ma = m.sum()
        for gm, ga in zip(masks, areas):
            inter = np.logical_and(m, gm).sum()
            ious.append(inter / max(ma + ga - inter, 1))
        ious = np.array(ious)
        best = int(np.argmax(ious)) if len(ious) else -1
        if best >= 0 and ious[best] >= 0.5:
            target = gts[best][0]
        elif labelled is not None and lab - 1 not in labelled:
            target = -1  # a class these labels do not cover: unknown, not background
        elif not len(ious) or ious.max() < 0.3:
            target = TARGETS.index(BACKGROUND)
        else:
            target = -1  # ambiguous: not for training, still scored
        row = out.add(cut(box), target, lab - 1, s, im_id)
        for g, v in zip(gt_ids, ious):
            if v >= 0.5:
                out.pairs.append((row, g, float(v)))
    if with_gt_patches:
        for (t, xy) in gts:
            b = np.array([*xy.min(0), *xy.max(0)])
            for _ in range(2):
                out.add(cut(jitter(b, rng)), t, -1, 0.0, im_id)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--faces", required=True, help="a firebim synth-faces dataset (data.yaml, images/, labels/), or "
                    "none (only the real photos, e.g. more survey scales of them: --faces none --survey-px 70,140)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--model", default=str(resources.default_model()))
    ap.add_argument("--train-images", type=int, default=6000)
    ap.add_argument("--conf", type=float, default=0.05)
    ap.add_argument("--real", default=str(eval_real.DEFAULT_DATA))
    ap.add_argument("--survey-px", default="100",
                    help="the real photos' scale: their median asset this many pixels across; a comma-separated list "
                         "gives each photo at every scale (a cube-map face sees an asset 2-3 m away at 70-140 px)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--val-group", default="val",
                    help="what the validation faces are for: val (the figures reported) or calib (fresh scenes on "
                         "which tools/train/verifier.py calibrates the combination; e.g. --train-images 0 --real none)")
    a = ap.parse_args(argv)
    import yaml
    try:
        survey_px = [int(v) for v in str(a.survey_px).split(",") if v.strip()]
    except ValueError:
        survey_px = []
    if not survey_px or min(survey_px) <= 0:
        ap.error(f"--survey-px {a.survey_px!r}: give one or more positive pixel sizes, e.g. 100 or 70,100,140")
    if a.faces == "none" and a.real == "none":
        ap.error("--faces none and --real none: no images to make patches of")
    faces = pathlib.Path(a.faces)
    if a.faces != "none":
        doc = yaml.safe_load((faces / "data.yaml").read_text())
        names = [doc["names"][i] for i in sorted(doc["names"])]
    model = SegmentModel(a.model, SegmentParams(score_threshold=a.conf, nadir_cone_deg=0, person_suppression=False))
    geo = PatchGeometry()
    rng = random.Random(a.seed)
    out = Out()
    t0 = time.time()
    train, jobs = [], []
    if a.faces != "none":
        train = sorted((faces / "images" / "train").iterdir())
        rng.shuffle(train)
        train = train[:a.train_images]
        jobs = [("train", p) for p in train] + [("val", p) for p in sorted((faces / "images" / "val").iterdir())]
    for k, (split, p) in enumerate(jobs):
        img = cv2.imread(str(p))
        if img is None:
            print(f"verifier-data: {p}: unreadable, skipped", file=sys.stderr)
            continue
        h, w = img.shape[:2]
        gts = read_labels(faces / "labels" / split / (p.stem + ".txt"), names, h, w)
        group = a.val_group if split == "val" else ("paste" if p.name.startswith("paste") else p.name.split("_")[0])
        if split == "train" and (h, w) != (S, S) and h <= S and w <= S:
            canvas = np.full((S, S, 3), 114, np.uint8)
            oy, ox = (S - h) // 2, (S - w) // 2
            canvas[oy:oy + h, ox:ox + w] = img
            gts = [(t, xy + [ox, oy]) for t, xy in gts]
            process(model, out, canvas, gts, group, p.name, geo, rng, True, valid=(ox, oy, ox + w, oy + h), source=img)
        else:
            process(model, out, img, gts, group, p.name, geo, rng, split == "train")
        if k % 250 == 0:
            print(f"verifier-data: {k}/{len(jobs)} images, {len(out.patch)} patches, {time.time() - t0:.0f} s",
                  flush=True)
    real = pathlib.Path(a.real)
    photos = []
    if a.real != "none" and (real / "data.yaml").is_file():
        labelled = {TARGETS.index(c) for c in eval_real.DEFAULT_MAP.values() if c}   # what the photos' labels cover
        photos = [(p, im, g) for p, im, g in eval_real.load_set(real, eval_real.DEFAULT_MAP, ["train"]) if g]
        for (img_path, im, gts), px in itertools.product(photos, survey_px):
            size = np.median([max(b[2] - b[0], b[3] - b[1]) for _, b in gts])
            s = px / max(size, 1.0)
            scaled = cv2.resize(im, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
            h, w = scaled.shape[:2]
            canvas = np.full((max(h, S), max(w, S), 3), 114, np.uint8)
            canvas[:h, :w] = scaled
            # boxes as polygons (the set's labels are polygons; load_set gives their boxes)
            polys = [(TARGETS.index(c), np.array([[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]]) * s)
                     for c, b in gts]
            for y in range(0, max(h - S, 0) + 1, S - 200):
                for x in range(0, max(w - S, 0) + 1, S - 200):
                    tile = canvas[y:y + S, x:x + S]
                    tp = [(t, xy - [x, y]) for t, xy in polys
                          if x <= xy[:, 0].mean() < x + S and y <= xy[:, 1].mean() < y + S]
                    process(model, out, tile, tp, "real", f"{img_path.name}@{px}", geo, rng, True, labelled=labelled)
    meta = {"faces": str(faces), "model": a.model, "model_sha256": model.sha256, "conf": a.conf,
            "train_images": len(train), "real_photos": len(photos), "survey_px": survey_px,
            "geometry": dataclasses.asdict(geo)}
    out.save(pathlib.Path(a.out), meta)
    t = np.array(out.target)
    print(f"verifier-data: {len(out.patch)} patches from {len(out.image_group)} images in {time.time() - t0:.0f} s; "
          f"per target: " + ", ".join(f"{n} {int((t == i).sum())}" for i, n in enumerate(TARGETS)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
