"""Make a campaign dataset: a `firebim synth-faces` folder plus the training split of real labelled photos.

    .venv/bin/python tools/train/mix_data.py --faces ~/.cache/firebim/faces-v2 \
        --real ../shared/data/real/exit-signs-ccby --repeat 20 --out ~/.cache/firebim/faces-v3

Why: training on rendered faces alone drifts away from real assets (session 7: the campaign's best face
score was the worst on real exit-sign photos), and a fine-tune on the photos alone forgets the rest. The
campaign's class-balanced sampler draws each chunk from the union, so a real photo linked `--repeat` times
is drawn about that many times more often than one rendered face of its class.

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

from firebim.usertrain import NAMES, TrainDataError, build_dataset


def _link(src: pathlib.Path, dst: pathlib.Path) -> None:
    if dst.is_symlink() or dst.exists():
        dst.unlink()
    dst.symlink_to(src.resolve())


def mix(faces: pathlib.Path, real: pathlib.Path, out: pathlib.Path, repeat: int, version: str) -> dict:
    counts = json.loads((faces / "counts.json").read_text())
    for split in ("train", "val"):
        for kind in ("images", "labels"):
            (out / kind / split).mkdir(parents=True, exist_ok=True)
        for img in sorted((faces / "images" / split).iterdir()):
            _link(img, out / "images" / split / img.name)
            lbl = faces / "labels" / split / f"{img.stem}.txt"
            if lbl.is_file():
                _link(lbl, out / "labels" / split / lbl.name)
    with tempfile.TemporaryDirectory(prefix="firebim-mix-") as tmp:
        doc = build_dataset(real, pathlib.Path(tmp) / "real")
        # build_dataset puts the source's valid/test splits into val: only its train split is mixed in
        n_real, inst = 0, {n: 0 for n in NAMES}
        for img in sorted((pathlib.Path(tmp) / "real" / "images" / "train").iterdir()):
            text = (pathlib.Path(tmp) / "real" / "labels" / "train" / f"{img.stem}.txt").read_text()
            for k in range(repeat):
                name = f"real{k:02d}_{img.stem}"
                _link(img.resolve(), out / "images" / "train" / f"{name}{img.suffix}")
                (out / "labels" / "train" / f"{name}.txt").write_text(text)
            for ln in text.splitlines():
                if ln.strip():
                    inst[NAMES[int(ln.split()[0])]] += 1
            n_real += 1
    (out / "data.yaml").write_text(f"path: {out.resolve()}\ntrain: images/train\nval: images/val\nnames:\n" +
                                   "".join(f"  {i}: {n}\n" for i, n in enumerate(NAMES)))
    counts = dict(counts)
    counts["data_version"] = version
    counts["mixed_in"] = {"source": str(real.resolve()), "split": "train", "photos": n_real, "repeat": repeat,
                          "instances": {k: v for k, v in inst.items() if v}, "class_map": doc["class_map"]}
    counts["images"] = dict(counts["images"], train=counts["images"]["train"] + n_real * repeat)
    (out / "counts.json").write_text(json.dumps(counts, indent=1))
    return counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", required=True, help="a `firebim synth-faces` folder (images/, labels/, counts.json)")
    ap.add_argument("--real", required=True, help="a YOLO dataset of real photos (its train split is mixed in)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--repeat", type=int, default=20, help="links per real photo (its weight in the sampler)")
    ap.add_argument("--version", default="v3-mix", help="the data version the learning curve records")
    a = ap.parse_args(argv)
    faces, real = pathlib.Path(a.faces).expanduser(), pathlib.Path(a.real)
    if not (faces / "counts.json").is_file():
        print(f"mix_data: {faces}: no counts.json (make it with `firebim synth-faces`)", file=sys.stderr)
        return 2
    if a.repeat < 1:
        print("mix_data: --repeat must be at least 1", file=sys.stderr)
        return 2
    try:
        doc = mix(faces, real, pathlib.Path(a.out).expanduser(), a.repeat, a.version)
    except TrainDataError as exc:
        print(f"mix_data: {exc}", file=sys.stderr)
        return 2
    print(f"{a.out}: {doc['images']['train']} training images ({doc['mixed_in']['photos']} real photos x "
          f"{a.repeat}), {doc['images']['val']} validation; data version {a.version}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
