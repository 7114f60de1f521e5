"""`firebim train --data YOLO_DIR`: train your own segmentation model on your own labelled photos.

Any Ultralytics YOLO dataset (detection or segmentation; e.g. a Roboflow "YOLOv8" export, Fire-ART, or
`firebim review import` output) is converted into a training set with the project's 16 classes (the 15
Fire-ART ids and `person`): class names are mapped by an editable table (`--map MAP.yaml`, `their_name:
fire_art_id`, or `null` to leave a class out), boxes become rectangular polygons, images are linked, not
copied. Optionally synthetic faces (`firebim synth-faces`) are mixed in. Training itself runs the optional
training environment (`.venv-train`, Ultralytics: AGPL, never imported by this package) as a separate
process: tools/train/train.py, the same campaign tool that trains the bundled model, so the result is an
ONNX with a model card, usable by `firebim run --model OUT/NAME.onnx` and `firebim model check`.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import yaml

from firebim import resources
from firebim.runtime.classes import CLASS_NAMES, PERSON, normalise

NAMES = list(CLASS_NAMES) + [PERSON]
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")

# Names seen in public datasets -> Fire-ART ids. Anything whose normalised name is already a Fire-ART id
# maps to itself; a name in neither is left out (and listed), unless --map says otherwise.
DEFAULT_MAP = {
    "extinguisher": "fire_extinguisher", "fire_extinguishers": "fire_extinguisher",
    "exit_sign": "fire_exit_sign", "lit_exit_sign": "fire_exit_sign", "unlit_exit_sign": "fire_exit_sign",
    "emergency_exit_sign": "fire_exit_sign", "exit_signs": "fire_exit_sign",
    "smoke_alarm": "smoke_detector", "smoke_detectors": "smoke_detector", "sprinkler_head": "sprinkler",
    "sprinklers": "sprinkler", "call_point": "fire_call_point", "manual_call_point": "fire_call_point",
    "hose_reel": "fire_hose_reel", "fire_hose": "fire_hose_reel", "fire_alarm_bell": "fire_alarm",
    "alarm": "fire_alarm", "fire_blankets": "fire_blanket", "people": PERSON, "human": PERSON,
    # "exit" is ambiguous: in the Exit-Sign v1 set it marks the exit door, not a sign
    "exit": None,
}


class TrainDataError(ValueError):
    """A dataset that cannot be trained on; the message names the file."""


def map_classes(names: list[str], overrides: dict | None = None) -> tuple[dict[int, int], list[str]]:
    """Their class index -> our index (0-15), and the names left out."""
    table = {normalise(k): v for k, v in DEFAULT_MAP.items()}
    for k, v in (overrides or {}).items():
        if v is not None and normalise(str(v)) not in NAMES:
            raise TrainDataError(f"--map: {k!r} -> {v!r}: not one of {', '.join(NAMES)} (or null to leave it out)")
        table[normalise(str(k))] = None if v is None else normalise(str(v))
    out, dropped = {}, []
    for i, n in enumerate(names):
        key = normalise(str(n))
        target = table[key] if key in table else (key if key in NAMES else None)
        if target is None:
            dropped.append(str(n))
        else:
            out[i] = NAMES.index(target)
    return out, dropped


def _split_dirs(root: pathlib.Path, doc: dict) -> dict[str, list[pathlib.Path]]:
    base = pathlib.Path(doc.get("path") or root)
    if not base.is_absolute():
        base = root / base
    found = {}
    for split, keys in (("train", ("train",)), ("val", ("val", "valid")), ("test", ("test",))):
        for key in keys:
            v = doc.get(key)
            if not v:
                continue
            dirs = []
            for entry in (v if isinstance(v, list) else [v]):
                cands = [base / entry, root / entry, root / str(entry).lstrip("./").replace("../", "", 1)]
                hit = next((c for c in cands if c.is_dir()), None)
                if hit is None:
                    raise TrainDataError(f"{root / 'data.yaml'}: {key}: {entry!r} is not a folder "
                                         f"(tried {', '.join(str(c) for c in cands)})")
                dirs.append(hit.resolve())
            found[split] = dirs
            break
    if "train" not in found:
        raise TrainDataError(f"{root / 'data.yaml'}: no 'train' split")
    return found


def _convert_label(path: pathlib.Path, mapping: dict[int, int]) -> list[str]:
    lines = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        v = line.split()
        if not v:
            continue
        try:
            cls, vals = int(v[0]), [float(x) for x in v[1:]]
        except ValueError:
            raise TrainDataError(f"{path}:{n}: not a YOLO label line: {line[:60]!r}") from None
        if cls not in mapping:
            continue
        if len(vals) == 4:  # detection: a box -> its rectangle
            x, y, w, h = vals
            vals = [x - w / 2, y - h / 2, x + w / 2, y - h / 2, x + w / 2, y + h / 2, x - w / 2, y + h / 2]
        if len(vals) < 6 or len(vals) % 2:
            raise TrainDataError(f"{path}:{n}: expected 4 box values or a polygon of >= 3 points")
        pts = np.clip(np.array(vals), 0.0, 1.0)
        lines.append(f"{mapping[cls]} " + " ".join(f"{p:.6f}" for p in pts))
    return lines


def build_dataset(src: str | pathlib.Path, out: str | pathlib.Path, overrides: dict | None = None,
                  synthetic: str | pathlib.Path | None = None, synthetic_images: int = 0, val_share: float = 0.2,
                  seed: int = 0) -> dict:
    """Write a training set with the project's classes into `out`; returns its counts.json document."""
    src, out = pathlib.Path(src), pathlib.Path(out)
    if not (src / "data.yaml").is_file():
        raise TrainDataError(f"{src}: no data.yaml (expected an Ultralytics YOLO dataset folder)")
    try:
        doc = yaml.safe_load((src / "data.yaml").read_text()) or {}
    except yaml.YAMLError as exc:
        raise TrainDataError(f"{src / 'data.yaml'}: not valid YAML: {exc}") from None
    names = doc.get("names")
    if isinstance(names, dict):
        names = [names[k] for k in sorted(names)]
    if not names:
        raise TrainDataError(f"{src / 'data.yaml'}: no class names ('names')")
    mapping, dropped = map_classes(list(names), overrides)
    if not mapping:
        raise TrainDataError(f"{src / 'data.yaml'}: none of its classes ({', '.join(map(str, names))}) maps to a "
                             f"Fire-ART id; give a --map table")
    splits = _split_dirs(src, doc)
    rng = np.random.default_rng(seed)
    items = {"train": [], "val": []}
    for split, dirs in splits.items():
        target = "val" if split in ("val", "test") else "train"
        for d in dirs:
            for img in sorted(d.iterdir()):
                if img.suffix.lower() in IMAGE_SUFFIXES:
                    lbl = pathlib.Path(str(img.parent).replace(f"{os.sep}images", f"{os.sep}labels")) / f"{img.stem}.txt"
                    items[target].append((img, lbl))
    if not items["train"]:
        raise TrainDataError(f"{src}: no training images")
    if not items["val"]:  # hold out a share of the training images
        k = max(1, int(round(len(items["train"]) * val_share)))
        idx = set(rng.choice(len(items["train"]), k, replace=False).tolist())
        items["val"] = [it for i, it in enumerate(items["train"]) if i in idx]
        items["train"] = [it for i, it in enumerate(items["train"]) if i not in idx]
    counts = {s: {n: 0 for n in NAMES} for s in ("train", "val")}
    digest = hashlib.sha256()
    for split, rows in items.items():
        (out / "images" / split).mkdir(parents=True, exist_ok=True)
        (out / "labels" / split).mkdir(parents=True, exist_ok=True)
        for i, (img, lbl) in enumerate(rows):
            lines = _convert_label(lbl, mapping) if lbl.is_file() else []
            name = f"u{i:05d}_{img.stem[:40]}"
            link = out / "images" / split / f"{name}{img.suffix.lower()}"
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(img.resolve())
            text = "\n".join(lines) + ("\n" if lines else "")
            (out / "labels" / split / f"{name}.txt").write_text(text)
            digest.update(text.encode())
            for ln in lines:
                counts[split][NAMES[int(ln.split()[0])]] += 1
    n_syn = 0
    if synthetic and synthetic_images > 0:
        syn = pathlib.Path(synthetic)
        imgs = sorted((syn / "images" / "train").glob("*.jpg"))
        if not imgs:
            raise TrainDataError(f"{syn}: no images/train (make it with `firebim synth-faces --out {syn}`)")
        for img in [imgs[i] for i in sorted(rng.choice(len(imgs), min(synthetic_images, len(imgs)), replace=False))]:
            link = out / "images" / "train" / f"syn_{img.name}"
            if not link.exists():
                link.symlink_to(img.resolve())
            lbl = syn / "labels" / "train" / f"{img.stem}.txt"
            text = lbl.read_text() if lbl.is_file() else ""
            (out / "labels" / "train" / f"syn_{img.stem}.txt").write_text(text)
            for ln in text.splitlines():
                if ln.strip():
                    counts["train"][NAMES[int(ln.split()[0])]] += 1
            n_syn += 1
    (out / "data.yaml").write_text(f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n" +
                                   "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)))
    result = {"data_version": f"user-{digest.hexdigest()[:12]}", "source": str(src.resolve()),
              "images": {s: len(r) for s, r in items.items()}, "synthetic_images": n_syn,
              "class_map": {str(names[i]): NAMES[j] for i, j in mapping.items()}, "left_out": dropped,
              "instances": counts, "scenes": "-", "val_scenes": "-", "seed": seed}
    (out / "counts.json").write_text(json.dumps(result, indent=1))
    return result




def main_cli(a) -> int:
    overrides = None
    if a.map:
        try:
            overrides = yaml.safe_load(pathlib.Path(a.map).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            print(f"firebim train: --map {a.map}: {exc}", file=sys.stderr)
            return 2
        if not isinstance(overrides, dict):
            print(f"firebim train: --map {a.map}: expected a mapping their_name: fire_art_id", file=sys.stderr)
            return 2
    out = pathlib.Path(a.out)
    try:
        doc = build_dataset(a.data, out / "dataset", overrides, a.synthetic, a.synthetic_images)
    except TrainDataError as exc:
        print(f"firebim train: {exc}", file=sys.stderr)
        return 2
    print(f"dataset: {doc['images']['train']} train / {doc['images']['val']} val images "
          f"(+{doc['synthetic_images']} synthetic); classes {doc['class_map']}", file=sys.stderr)
    if doc["left_out"]:
        print(f"left out (not Fire-ART classes; map them with --map): {', '.join(doc['left_out'])}", file=sys.stderr)
    if a.prepare_only:
        print(out / "dataset")
        return 0
    try:
        script, py = resources.train_tool()
    except FileNotFoundError as exc:
        print(f"firebim train: {exc}", file=sys.stderr)
        return 2
    if not py.exists():
        print("firebim train: the training environment is not installed: run `make train-setup` "
              f"(creates {py.parent.parent}; Ultralytics and PyTorch, about 6 GB)", file=sys.stderr)
        return 2
    cmd = [str(py), str(script), "--data", str(out / "dataset"), "--out", str(out),
           "--name", a.name, "--imgsz", str(a.imgsz), "--val-imgsz", str(a.imgsz), "--hours", str(a.hours),
           "--val-images", "0"]
    if a.chunks:
        cmd += ["--chunks", str(a.chunks)]
    if a.chunk_images:
        cmd += ["--chunk-images", str(a.chunk_images)]
    if a.start == "bundled":
        cmd += ["--init", str(resources.checkpoint()), "--warmup-images", "0",
                "--lr0", str(a.lr0 or 0.002)]
    elif a.start != "scratch":
        cmd += ["--init", a.start]
    if a.lr0 and a.start == "scratch":
        cmd += ["--lr0", str(a.lr0)]
    print("running: " + " ".join(cmd), file=sys.stderr)
    rc = subprocess.call(cmd)
    if rc == 0 and (out / f"{a.name}.onnx").is_file():
        print(out / f"{a.name}.onnx")
    return rc


def register(sub) -> None:
    p = sub.add_parser("train", help="train your own segmentation model on a YOLO dataset (e.g. a Roboflow export)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a YOLO dataset folder with data.yaml (detection or segmentation)")
    p.add_argument("--out", required=True, help="output folder: dataset/, NAME.onnx, NAME.pt, the card and curve")
    p.add_argument("--map", help="YAML table their_class: fire_art_id (or null) overriding the built-in names")
    p.add_argument("--synthetic", help="a `firebim synth-faces` folder to mix in")
    p.add_argument("--synthetic-images", type=int, default=0, help="how many synthetic training images to mix in")
    p.add_argument("--start", default="bundled",
                   help="'bundled' (fine-tune the bundled model; default), 'scratch', or a .pt checkpoint")
    p.add_argument("--name", default="my-model")
    p.add_argument("--imgsz", type=int, default=320, help="training size (photos are resized to it)")
    p.add_argument("--hours", type=float, default=1.0)
    p.add_argument("--chunks", type=int, default=0, help="stop after this many chunks (0: after --hours)")
    p.add_argument("--chunk-images", type=int, default=0)
    p.add_argument("--lr0", type=float, default=None)
    p.add_argument("--prepare-only", action="store_true", help="write the converted dataset and stop")
    p.set_defaults(func=main_cli)
