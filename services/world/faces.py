"""`firebim synth-faces`: a YOLO-seg training set of cube-map faces from random benchmark scenes.

Each scene is rendered, every frame is split into the 18 faces of the modified
cube-map (the same `split` stage the pipeline runs), and each face's instance
map is split the same way (nearest neighbour). Training images are native-scale
crops (`crop_px`, default 320) of the faces: objects keep the pixel size they have
in whole 640² faces at inference, at a quarter of the training cost. Labels are
YOLO-seg polygons (cv2.findContours of each instance mask), classes 0-14 the
Fire-ART ids and 15 `person` (the surveyor). Validation scenes are disjoint from
training scenes.
"""
from __future__ import annotations

import json
import pathlib
import tempfile

import cv2
import numpy as np

from services.runtime.classes import CLASS_NAMES, PERSON
from services.split.stage import Layout, faces as face_specs, forward_maps

from .randomscene import random_scene
from .render import SURVEYOR_ID
from .scene import parse_scene
from .synth import synth

NAMES = list(CLASS_NAMES) + [PERSON]
MIN_AREA_PX = 20


def split_instance_map(inst: np.ndarray, layout: Layout):
    h, w = inst.shape
    for face in face_specs(layout):
        mx, my = forward_maps(w, h, face)
        yield face, cv2.remap(inst, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)


def polygons(inst_face: np.ndarray, cls_of: dict[int, int], x0: int, y0: int, size: int) -> list[str]:
    crop = inst_face[y0:y0 + size, x0:x0 + size]
    lines = []
    for iid in np.unique(crop):
        if iid == 0 or iid not in cls_of:
            continue
        mask = (crop == iid).astype(np.uint8)
        if mask.sum() < MIN_AREA_PX:
            continue
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        for c in contours:
            if cv2.contourArea(c) < MIN_AREA_PX / 2 or len(c) < 3:
                continue
            pts = c.reshape(-1, 2).astype(np.float64) / size
            lines.append(f"{cls_of[iid]} " + " ".join(f"{v:.5f}" for v in pts.clip(0, 1).ravel()))
    return lines


def write_dataset(out_dir: str | pathlib.Path, n_scenes: int, seed: int = 100, val_fraction: float = 0.2,
                  crop_px: int = 320, crops_per_face: int = 2, background_keep: float = 0.08,
                  resolution=(2048, 1024), spacing_m: float = 1.2, progress=print) -> dict:
    out = pathlib.Path(out_dir)
    layout = Layout()
    rng = np.random.default_rng(seed)
    counts = {split: {n: 0 for n in NAMES} for split in ("train", "val")}
    n_images = {"train": 0, "val": 0}
    n_val = max(1, int(round(n_scenes * val_fraction))) if n_scenes > 1 else 0
    for split in ("train", "val"):
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    for k in range(n_scenes):
        split = "val" if k >= n_scenes - n_val else "train"
        raw = random_scene(seed + k, resolution=resolution, spacing_m=spacing_m)
        scene = parse_scene(raw, raw["name"])
        with tempfile.TemporaryDirectory() as tmp:
            synth(scene, tmp)
            gt = json.loads((pathlib.Path(tmp) / "gt.json").read_text())
            cls_of = {a["instance_id"]: CLASS_NAMES.index(a["class"]) for a in gt["assets"]}
            cls_of[SURVEYOR_ID] = NAMES.index(PERSON)
            for fp in sorted((pathlib.Path(tmp) / "frames").glob("*.jpg")):
                img = cv2.imread(str(fp))
                inst = cv2.imread(str(pathlib.Path(tmp) / "instances" / fp.name.replace(".jpg", ".png")),
                                  cv2.IMREAD_UNCHANGED)
                h, w = inst.shape
                for face, inst_face in split_instance_map(inst, layout):
                    mx, my = forward_maps(w, h, face)
                    face_img = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
                    has = [i for i in np.unique(inst_face) if i in cls_of and i != SURVEYOR_ID]
                    n_crops = crops_per_face if has else (1 if rng.random() < background_keep else 0)
                    for c in range(n_crops):
                        res = face.res_px
                        if has and c == 0:
                            ys, xs = np.nonzero(inst_face == has[int(rng.integers(len(has)))])
                            cy, cx = int(ys.mean()), int(xs.mean())
                            x0 = int(np.clip(cx - rng.integers(crop_px // 4, 3 * crop_px // 4), 0, res - crop_px))
                            y0 = int(np.clip(cy - rng.integers(crop_px // 4, 3 * crop_px // 4), 0, res - crop_px))
                        else:
                            x0, y0 = (int(v) for v in rng.integers(0, res - crop_px + 1, 2))
                        lines = polygons(inst_face, cls_of, x0, y0, crop_px)
                        name = f"s{seed + k}_{fp.stem}_f{face.index:02d}_c{c}"
                        cv2.imwrite(str(out / "images" / split / f"{name}.jpg"),
                                    face_img[y0:y0 + crop_px, x0:x0 + crop_px], [cv2.IMWRITE_JPEG_QUALITY, 92])
                        (out / "labels" / split / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
                        n_images[split] += 1
                        for ln in lines:
                            counts[split][NAMES[int(ln.split()[0])]] += 1
        progress(f"scene {k + 1}/{n_scenes} ({split}): {n_images['train']} train / {n_images['val']} val images")
    (out / "data.yaml").write_text(
        f"path: {out.resolve()}\ntrain: images/train\nval: images/val\n"
        f"names:\n" + "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)))
    doc = {"scenes": n_scenes, "val_scenes": n_val, "images": n_images, "instances": counts, "crop_px": crop_px,
           "seed": seed}
    (out / "counts.json").write_text(json.dumps(doc, indent=1))
    return doc
