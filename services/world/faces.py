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

from firebim.runtime.classes import CLASS_NAMES, PERSON
from firebim.split.stage import Layout, faces as face_specs, forward_maps

from .randomscene import random_scene
from .render import SURVEYOR_ID
from .scene import parse_scene
from .synth import DISTRACTOR_ID0, synth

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


# Small and rarely-seen classes are drawn more often into training scenes (sprinklers are ~5 cm and
# cover a few dozen pixels of a face; a 3 m pipe shows up in many crops).
CLASS_WEIGHTS = {"sprinkler": 5.0, "smoke_detector": 3.0, "fire_alarm": 1.5, "fire_call_point": 1.5,
                 "fire_extinguisher": 2.0, "firefighting_lift_switch": 1.5, "emergency_door_release": 1.2,
                 "piping_system": 0.4, "fire_blanket": 0.7, "fire_hose_reel": 0.7}
DATA_VERSION = "v2-real"  # v1: classic look, one crop per face around a random instance


def _pick_targets(has: list[int], cls_of: dict[int, int], seen: np.ndarray, k: int,
                  rng: np.random.Generator) -> list[int]:
    """Up to k instances to centre crops on, the classes seen least so far first (class-balanced)."""
    k = min(k, len(has))
    if k == 0:
        return []
    w = np.array([1.0 / (1.0 + seen[cls_of[i]]) for i in has])
    return [has[j] for j in rng.choice(len(has), size=k, replace=False, p=w / w.sum())]


def _crop_origin(mask: np.ndarray, crop_px: int, res: int, rng) -> tuple[int, int]:
    ys, xs = np.nonzero(mask)
    cy, cx = int(ys.mean()), int(xs.mean())
    x0 = int(np.clip(cx - rng.integers(crop_px // 4, 3 * crop_px // 4), 0, res - crop_px))
    y0 = int(np.clip(cy - rng.integers(crop_px // 4, 3 * crop_px // 4), 0, res - crop_px))
    return x0, y0


# `firebim synth-faces`' share of validation scenes (4 of the campaign's 44)
DEFAULT_VAL_FRACTION = 4 / 44


def val_scene_ids(n_scenes: int, val_fraction: float = DEFAULT_VAL_FRACTION) -> list[int]:
    """The scene indices `write_dataset` makes validation scenes: the last round(n × val_fraction), at least one when
    there are two scenes or more (so that a render can do only a dataset's validation or training scenes)."""
    n_val = max(1, int(round(n_scenes * val_fraction))) if n_scenes > 1 else 0
    return list(range(n_scenes - n_val, n_scenes))


def write_dataset(out_dir: str | pathlib.Path, n_scenes: int, seed: int = 100, val_fraction: float = 0.2,
                  crop_px: int = 320, crops_per_face: int = 2, background_keep: float = 0.08,
                  resolution=(2048, 1024), spacing_m: float = 1.2, progress=print, look: str = "mix",
                  real_share: float = 0.75, hard_negative_keep: float = 0.35, val_background_keep: float = 0.1,
                  n_assets: int = 30, scene_ids: list[int] | None = None, n_clutter: int = 0,
                  clutter_crops: float = 0.0, n_household: int = 0, plain_ceilings: bool = False) -> dict:
    """Training crops and validation faces from random scenes.

    Train: native-scale `crop_px` crops of the faces, centred on the instances of the classes seen least
    so far (class-balanced), plus hard negatives (crops centred on a distractor: ceiling lights, motion
    sensors, posters, room signs) and a share of plain background. Validation: whole 640² faces of the
    last scenes (what the model sees in a survey), every face with an asset and a share of the others.
    `look`: "classic", "real" or "mix" (each scene real with probability `real_share`).
    `scene_ids` writes only those scene indices (0..n_scenes-1), so that several processes can share
    one dataset; `merge_counts` then sums their counts.
    `n_clutter` puts room-scale clutter with busy patterns in every scene (textiles, pictures, screens,
    cabinets; data version v5-clutter), and `clutter_crops` is the chance that a training face showing a
    distractor also gives a crop centred on it even when the face has assets (labelled as usual): in v4 only faces
    without assets gave hard negatives, 2 % of the crops. `n_household` adds household things in the assets'
    signal colours (red and green items, towels, cookers, laptops; data version v6-household). `plain_ceilings`
    paints the real look's ceilings plain white and lights them as a room does (data version v7-ceilings).
    """
    out = pathlib.Path(out_dir)
    layout = Layout()
    counts = {split: {n: 0 for n in NAMES} for split in ("train", "val")}
    n_images = {"train": 0, "val": 0}
    kinds = {"asset": 0, "hard_negative": 0, "background": 0}
    val_ids = set(val_scene_ids(n_scenes, val_fraction))
    n_val = len(val_ids)
    seen = np.zeros(len(NAMES), np.int64)
    looks = {}
    for split in ("train", "val"):
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    for k in (range(n_scenes) if scene_ids is None else scene_ids):
        split = "val" if k in val_ids else "train"
        rng = np.random.default_rng([seed, k])
        scene_look = look if look != "mix" else ("real" if rng.random() < real_share else "classic")
        looks[seed + k] = scene_look
        raw = random_scene(seed + k, resolution=resolution, spacing_m=spacing_m, look=scene_look, n_assets=n_assets,
                           class_weights=CLASS_WEIGHTS, n_clutter=n_clutter, n_household=n_household,
                           plain_ceilings=plain_ceilings)
        scene = parse_scene(raw, raw["name"])
        with tempfile.TemporaryDirectory() as tmp:
            synth(scene, tmp, skip_unmounted=True, distractor_ids=True)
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
                    ids = np.unique(inst_face)
                    has = [int(i) for i in ids if i in cls_of and i != SURVEYOR_ID
                           and (inst_face == i).sum() >= MIN_AREA_PX]
                    negatives = [int(i) for i in ids if DISTRACTOR_ID0 <= i < SURVEYOR_ID]
                    raw_face = inst_face
                    inst_face = np.where((inst_face >= DISTRACTOR_ID0) & (inst_face != SURVEYOR_ID), 0, inst_face)
                    res = face.res_px
                    stem = f"s{seed + k}_{fp.stem}_f{face.index:02d}"
                    if split == "val":
                        if not has and rng.random() >= val_background_keep:
                            continue
                        crops = [("face", 0, 0, res)]
                    else:
                        crops = []
                        for target in _pick_targets(has, cls_of, seen, crops_per_face, rng):
                            crops.append(("asset",) + _crop_origin(inst_face == target, crop_px, res, rng) + (crop_px,))
                        # a crop centred on a distractor: on faces without assets, and (clutter_crops) with them
                        keep_negative = clutter_crops if has else hard_negative_keep
                        if negatives and (not has or clutter_crops > 0) and rng.random() < keep_negative:
                            target = negatives[int(rng.integers(len(negatives)))]
                            x0, y0 = _crop_origin(raw_face == target, crop_px, res, rng)
                            crops.append(("hard_negative", x0, y0, crop_px))
                        elif not has and rng.random() < background_keep:
                            x0, y0 = (int(v) for v in rng.integers(0, res - crop_px + 1, 2))
                            crops.append(("background", x0, y0, crop_px))
                    for c, (kind, x0, y0, size) in enumerate(crops):
                        lines = polygons(inst_face, cls_of, x0, y0, size)
                        name = f"{stem}_c{c}"
                        cv2.imwrite(str(out / "images" / split / f"{name}.jpg"),
                                    face_img[y0:y0 + size, x0:x0 + size], [cv2.IMWRITE_JPEG_QUALITY, 92])
                        (out / "labels" / split / f"{name}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
                        n_images[split] += 1
                        if kind != "face":
                            kinds[kind] += 1
                        for ln in lines:
                            cid = int(ln.split()[0])
                            counts[split][NAMES[cid]] += 1
                            if split == "train":
                                seen[cid] += 1
        progress(f"scene {k + 1}/{n_scenes} ({split}, {scene_look}): {n_images['train']} train / "
                 f"{n_images['val']} val images")
    write_data_yaml(out)
    version = "v6-household" if n_household else "v5-clutter" if n_clutter else DATA_VERSION
    doc = {"data_version": version, "n_clutter": n_clutter, "n_household": n_household,
           "val_background_keep": val_background_keep,
           "clutter_crops": clutter_crops, "scenes": n_scenes, "val_scenes": n_val, "images": n_images,
           "instances": counts, "crop_px": crop_px, "val_image": "whole 640 faces", "train_kinds": kinds,
           "looks": looks, "seed": seed}
    name = "counts.json" if scene_ids is None else f"counts.part-{min(scene_ids)}.json"
    (out / name).write_text(json.dumps(doc, indent=1))
    return doc


def write_data_yaml(out: pathlib.Path) -> None:
    (out / "data.yaml").write_text(
        f"path: {out.resolve()}\ntrain: images/train\nval: images/val\n"
        f"names:\n" + "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)))


def merge_counts(out_dir: str | pathlib.Path) -> dict:
    """Sum the counts.part-*.json of processes that wrote one dataset into counts.json."""
    out = pathlib.Path(out_dir)
    parts = [json.loads(p.read_text()) for p in sorted(out.glob("counts.part-*.json"))]
    if not parts:
        raise FileNotFoundError(f"{out}: no counts.part-*.json to merge")
    doc = dict(parts[0])
    for key in ("images", "train_kinds"):
        doc[key] = {k: sum(p[key][k] for p in parts) for k in parts[0][key]}
    doc["instances"] = {s: {n: sum(p["instances"][s][n] for p in parts) for n in NAMES} for s in ("train", "val")}
    doc["looks"] = {k: v for p in parts for k, v in p["looks"].items()}
    write_data_yaml(out)
    (out / "counts.json").write_text(json.dumps(doc, indent=1))
    return doc
