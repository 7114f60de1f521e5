"""Make a campaign dataset: a `firebim synth-faces` folder plus the training split of real labelled photos.

    .venv/bin/python tools/train/mix_data.py --faces ~/.cache/firebim/faces-v2 \
        --real ../shared/data/real/exit-signs-ccby --repeat 20 --out ~/.cache/firebim/faces-v3
    .venv/bin/python tools/train/mix_data.py --faces ~/.cache/firebim/faces-v2 \
        --real ../shared/data/real/exit-signs-ccby --repeat 10 --survey-pastes 10 --version v4-mix \
        --out ~/.cache/firebim/faces-v4

Why: training on rendered faces alone drifts away from real assets (session 7: the campaign's best face
score was the worst on real exit-sign photos), and a fine-tune on the photos alone forgets the rest. The
campaign's class-balanced sampler draws each chunk from the union, so a real photo linked `--repeat` times
is drawn about that many times more often than one rendered face of its class.

`--survey-pastes K` adds, per real photo, K composites at survey scale: the photo scaled so its median
labelled asset is 40-120 px across (a cube-map face's asset 2-3 m away is ~100 px of 640; the campaign's
training images are 320² crops of faces at their native scale, so the pasted sign has the size it would have
in a survey) and pasted at a random place onto a random rendered training crop, whose own labels the photo
covers (by 30 % of their box or more) are dropped. Why: the photos' signs are 19-75 px across (median 33)
in ~240 px photos, which the trainer letterboxes to 320 px: as linked they teach one scale (~45 px) and no
surroundings but the photo's, while a survey sees a sign at ~100 px of a 640² face beside other structure
(and `make eval-real` scores the held-out photos scaled that way); session 8's weak point was real signs at
survey scale (recall 0.53, precision 0.47).

Only the real set's *train* split is used: its valid and test splits stay held out for
tools/promote_check.py and `make eval-real`. Validation stays the rendered faces' own (the learning curve
stays comparable across data versions). Everything is linked, not copied; the real labels are mapped onto
the project's classes by `firebim train`'s own table (firebim.usertrain).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile

import cv2
import numpy as np

from firebim.usertrain import NAMES, TrainDataError, build_dataset


def _link(src: pathlib.Path, dst: pathlib.Path) -> None:
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(src.resolve())


def _polygons(text: str) -> list[tuple[int, np.ndarray]]:
    """(class, N x 2 normalised points) of a YOLO label file; a box line (5 values) becomes its 4 corners."""
    out = []
    for ln in text.splitlines():
        v = ln.split()
        if len(v) < 5:
            continue
        xy = np.array(v[1:], np.float64)
        if len(v) == 5:
            cx, cy, w, h = xy
            xy = np.array([cx - w / 2, cy - h / 2, cx + w / 2, cy - h / 2, cx + w / 2, cy + h / 2, cx - w / 2, cy + h / 2])
        out.append((int(v[0]), xy.reshape(-1, 2)))
    return out


def _line(c: int, pts: np.ndarray) -> str:
    return f"{c} " + " ".join(f"{x:.6f}" for x in np.clip(pts, 0.0, 1.0).ravel())


def _box_area(pts: np.ndarray) -> float:
    lo, hi = pts.min(0), pts.max(0)
    return float(np.prod(np.maximum(hi - lo, 0.0)))


def _clipped_area(pts: np.ndarray, lo, hi) -> float:
    a, b = np.maximum(pts.min(0), lo), np.minimum(pts.max(0), hi)
    return float(np.prod(np.maximum(b - a, 0.0)))


def survey_paste(photo: np.ndarray, photo_labels: str, bg: np.ndarray, bg_labels: str,
                 rng: np.random.Generator, px=(40.0, 120.0)) -> tuple[np.ndarray, str] | None:
    """The photo scaled so its median labelled asset is `px` (uniform) pixels across, pasted at a random place
    on the background crop; labels of both in the composite's normalised coordinates. None if no asset of the
    photo stays at least 60 % inside the crop."""
    H, W = bg.shape[:2]
    ph, pw = photo.shape[:2]
    polys = _polygons(photo_labels)
    if not polys:
        return None
    size = np.median([max(*(p.max(0) - p.min(0)) * [pw, ph]) for _, p in polys])
    s = rng.uniform(*px) / max(size, 1.0)
    img = cv2.resize(photo, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    h, w = img.shape[:2]
    # a place where the photo's first asset lies inside the crop (the photo itself may overhang it)
    c = polys[0][1].mean(0) * [w, h]
    x0 = int(rng.uniform(-c[0] + 0.1 * W, W * 0.9 - c[0]))
    y0 = int(rng.uniform(-c[1] + 0.1 * H, H * 0.9 - c[1]))
    xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + w, W), min(y0 + h, H)
    if xb <= xa or yb <= ya:
        return None
    out = bg.copy()
    out[ya:yb, xa:xb] = img[ya - y0:yb - y0, xa - x0:xb - x0]
    lo, hi = np.array([xa / W, ya / H]), np.array([xb / W, yb / H])
    lines = []
    for k, p in _polygons(bg_labels):  # the background's assets the photo does not cover
        if _clipped_area(p, lo, hi) < 0.3 * max(_box_area(p), 1e-12):
            lines.append(_line(k, p))
    kept = 0
    for k, p in polys:
        q = (p * [w, h] + [x0, y0]) / [W, H]
        if _clipped_area(q, 0.0, 1.0) >= 0.6 * max(_box_area(q), 1e-12):
            lines.append(_line(k, q))
            kept += 1
    return (out, "\n".join(lines) + "\n") if kept else None


def mix(faces: pathlib.Path, real: pathlib.Path, out: pathlib.Path, repeat: int, version: str,
        pastes: int = 0, seed: int = 0, also: list[pathlib.Path] = (), val_from: pathlib.Path | None = None) -> dict:
    """`also`: more synth-faces folders whose training crops join the training set (their validation faces do
    not: validation stays `faces`' own, so the learning curve stays comparable). `val_from`: take the validation
    faces from that synth-faces folder instead (a new look's data keeps validating on the faces the curve has)."""
    counts = json.loads((faces / "counts.json").read_text())
    if val_from is not None:
        counts = dict(counts, images=dict(counts["images"],
                                          val=json.loads((val_from / "counts.json").read_text())["images"]["val"]))
    joined = []
    for kind in ("images", "labels"):
        (out / kind / "train").mkdir(parents=True, exist_ok=True)
    for extra in also:
        n = 0
        for img in sorted((extra / "images" / "train").iterdir()):
            if (out / "images" / "train" / img.name).exists() or (faces / "images" / "train" / img.name).exists():
                raise TrainDataError(f"{extra}: {img.name} is also in {faces} or another --also folder "
                                     f"(render it with another --seed)")
            _link(img, out / "images" / "train" / img.name)
            lbl = extra / "labels" / "train" / f"{img.stem}.txt"
            if lbl.is_file():
                _link(lbl, out / "labels" / "train" / lbl.name)
            n += 1
        extra_counts = json.loads((extra / "counts.json").read_text()) if (extra / "counts.json").is_file() else {}
        joined.append({"source": str(extra.resolve()), "data_version": extra_counts.get("data_version"),
                       "seed": extra_counts.get("seed"), "images": n})
    for split in ("train", "val"):
        for kind in ("images", "labels"):
            (out / kind / split).mkdir(parents=True, exist_ok=True)
        src = val_from if (split == "val" and val_from is not None) else faces
        for img in sorted((src / "images" / split).iterdir()):
            _link(img, out / "images" / split / img.name)
            lbl = src / "labels" / split / f"{img.stem}.txt"
            if lbl.is_file():
                _link(lbl, out / "labels" / split / lbl.name)
    with tempfile.TemporaryDirectory(prefix="firebim-mix-") as tmp:
        doc = build_dataset(real, pathlib.Path(tmp) / "real")
        # build_dataset puts the source's valid/test splits into val: only its train split is mixed in
        n_real, n_paste, inst = 0, 0, {n: 0 for n in NAMES}
        rng = np.random.default_rng(seed)
        backgrounds = sorted((faces / "images" / "train").iterdir())
        for img in sorted((pathlib.Path(tmp) / "real" / "images" / "train").iterdir()):
            text = (pathlib.Path(tmp) / "real" / "labels" / "train" / f"{img.stem}.txt").read_text()
            for k in range(repeat):
                name = f"real{k:02d}_{img.stem}"
                _link(img.resolve(), out / "images" / "train" / f"{name}{img.suffix}")
                (out / "labels" / "train" / f"{name}.txt").write_text(text)
            photo = cv2.imread(str(img)) if pastes else None
            for k in range(pastes):
                bg_path = backgrounds[int(rng.integers(len(backgrounds)))]
                bg_lbl = faces / "labels" / "train" / f"{bg_path.stem}.txt"
                made = survey_paste(photo, text, cv2.imread(str(bg_path)),
                                    bg_lbl.read_text() if bg_lbl.is_file() else "", rng)
                if made is None:
                    continue
                name = f"paste{k:02d}_{img.stem}"
                cv2.imwrite(str(out / "images" / "train" / f"{name}.jpg"), made[0], [cv2.IMWRITE_JPEG_QUALITY, 92])
                (out / "labels" / "train" / f"{name}.txt").write_text(made[1])
                n_paste += 1
            for ln in text.splitlines():
                if ln.strip():
                    inst[NAMES[int(ln.split()[0])]] += 1
            n_real += 1
    (out / "data.yaml").write_text(f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n" +
                                   "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)))
    counts = dict(counts)
    counts["data_version"] = version
    counts["mixed_in"] = {"source": str(real.resolve()), "split": "train", "photos": n_real, "repeat": repeat,
                          "survey_pastes": n_paste, "paste_px": [40, 120],
                          "instances": {k: v for k, v in inst.items() if v}, "class_map": doc["class_map"]}
    if joined:
        counts["also"] = joined
    if val_from is not None:
        counts["validation_from"] = str(val_from.resolve())
    counts["images"] = dict(counts["images"], train=counts["images"]["train"] + n_real * repeat + n_paste +
                            sum(j["images"] for j in joined))
    (out / "counts.json").write_text(json.dumps(counts, indent=1))
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", required=True, help="a `firebim synth-faces` folder (images/, labels/, counts.json)")
    ap.add_argument("--real", required=True, help="a YOLO dataset of real photos (its train split is mixed in)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeat", type=int, default=20, help="links per real photo (its weight in the sampler)")
    ap.add_argument("--survey-pastes", type=int, default=0,
                    help="composites per real photo at survey scale on rendered crops (default 0)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--version", default="v3-mix", help="the data version the learning curve records")
    ap.add_argument("--also", action="append", default=[], metavar="FACES",
                    help="another synth-faces folder whose training crops join (e.g. v6's household scenes); repeat")
    ap.add_argument("--val-from", metavar="FACES",
                    help="take the validation faces from this synth-faces folder (e.g. v5's, for a new look's data: "
                         "the learning curve stays comparable); default: --faces' own")
    a = ap.parse_args(argv)
    faces, real = pathlib.Path(a.faces).expanduser(), pathlib.Path(a.real)
    also = [pathlib.Path(p).expanduser() for p in a.also]
    val_from = pathlib.Path(a.val_from).expanduser() if a.val_from else None
    for d in [faces] + also + ([val_from] if val_from else []):
        if not (d / "counts.json").is_file() or not (d / "images" / "train").is_dir():
            print(f"mix_data: {d}: no counts.json or images/train (make it with `firebim synth-faces`)", file=sys.stderr)
            return 2
    if a.repeat < 1 or a.survey_pastes < 0:
        print("mix_data: --repeat must be at least 1 and --survey-pastes at least 0", file=sys.stderr)
        return 2
    try:
        doc = mix(faces, real, pathlib.Path(a.out).expanduser(), a.repeat, a.version, a.survey_pastes, a.seed, also,
                  val_from)
    except TrainDataError as exc:
        print(f"mix_data: {exc}", file=sys.stderr)
        return 2
    print(f"{a.out}: {doc['images']['train']} training images ({doc['mixed_in']['photos']} real photos x "
          f"{a.repeat}, {doc['mixed_in']['survey_pastes']} survey-scale composites), {doc['images']['val']} "
          f"validation, {sum(j['images'] for j in doc.get('also', []))} from --also; data version {a.version}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
