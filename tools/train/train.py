"""The bundled model's training campaign: short resumable chunks, a learning curve in the repo, export on improvement.

    .venv-train/bin/python tools/train/train.py --data DATASET [--resume] [--hours 2] [--chunks N]

A chunk is one Ultralytics epoch over a fresh class-balanced sample (`--chunk-images`, sized so a chunk
takes about `--chunk-minutes`) of DATASET's training images, starting from the last checkpoint. After
each chunk:
  1. the weights are validated on a fixed subset of DATASET's validation images (whole 640² faces at
     imgsz 640: what the model sees in a survey) -> mask mAP50 overall and per class;
  2. the checkpoint (`models/NAME.pt`: weights only, fp16, a few MB) is replaced atomically, and a row
     goes to the learning curve (`models/training/curve.csv`: image-iterations, wall and CPU time,
     learning rate, data version, mAP50 overall and per class);
  3. if the mask mAP50 beats the best so far on this data version, the ONNX and the model card are
     exported (`models/NAME.onnx`, `.card.json`, `.md`). On a new data version, the bar is first set by
     validating the bundled ONNX on the new validation set.
So a run stopped at any moment loses at most one chunk, and `--resume` continues where the last
checkpoint left off, onto new data if DATASET changed (its counts.json names the data version).
The learning rate follows the campaign, not the chunk: a linear warm-up over the first
`--warmup-images`, then a cosine from `--lr0` to `--lr-final` over `--planned-images`.

Runs niced beside other work; `tools/train/ctl.sh pause|resume|status` stops and continues it (and its
data-loader processes) with SIGSTOP/SIGCONT while the tests or a benchmark run.

No download happens: YOLO_OFFLINE=1, the model is built from the architecture yaml (no pretrained
weights), plots are off, AMP is off (its check downloads weights), and a local TTF font is placed where
Ultralytics looks for Arial.ttf. This tool is optional: nothing in services/ imports it or Ultralytics.
"""
from __future__ import annotations

import argparse
import collections
import csv
import datetime
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
CLASS_COUNT = 16


def offline_env(cfg_dir: pathlib.Path) -> None:
    os.environ["YOLO_OFFLINE"] = "1"
    os.environ["YOLO_CONFIG_DIR"] = str(cfg_dir)
    font_dir = cfg_dir / "Ultralytics"
    font_dir.mkdir(parents=True, exist_ok=True)
    import matplotlib
    ttf = pathlib.Path(matplotlib.__file__).parent / "mpl-data" / "fonts" / "ttf" / "DejaVuSans.ttf"
    for name in ("Arial.ttf", "Arial.Unicode.ttf"):
        if not (font_dir / name).exists():
            shutil.copyfile(ttf, font_dir / name)


# --- the dataset ---------------------------------------------------------------------------------------
def read_names(data_yaml: pathlib.Path) -> list[str]:
    import yaml
    doc = yaml.safe_load(data_yaml.read_text())
    names = doc["names"]
    return [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names)


def data_version(data_dir: pathlib.Path) -> str:
    counts = data_dir / "counts.json"
    if counts.is_file():
        doc = json.loads(counts.read_text())
        return f"{doc.get('data_version', 'v1')}:{doc.get('seed', '?')}:{doc.get('scenes', '?')}"
    return f"external:{data_dir.name}"


def _labelled_images(images_dir: pathlib.Path) -> list[tuple[pathlib.Path, list[int]]]:
    """Each image in `images_dir` with the class of each instance its YOLO label file holds (none without one)."""
    rows = []
    for img in sorted(images_dir.iterdir()) if images_dir.is_dir() else []:
        if img.suffix.lower() not in (".jpg", ".jpeg", ".png"):
            continue
        lbl = pathlib.Path(str(img.parent).replace(f"{os.sep}images", f"{os.sep}labels", 1)) / (img.stem + ".txt")
        lines = lbl.read_text().splitlines() if lbl.is_file() else []
        rows.append((img, [int(line.split()[0]) for line in lines if line.strip()]))
    return rows


def image_classes(images_dir: pathlib.Path) -> list[tuple[str, set[int]]]:
    return [(str(img), set(cls)) for img, cls in _labelled_images(images_dir)]


def label_instances(images_dir: pathlib.Path, names: list[str]) -> dict[str, int]:
    """Instances per class name in the label files of the images in `images_dir` (what the card's validation column
    counts: a dataset whose validation faces come from another's, `mix_data.py --val-from`, records none itself)."""
    out = {n: 0 for n in names}
    for _img, classes in _labelled_images(images_dir):
        for c in classes:
            if 0 <= c < len(names):
                out[names[c]] += 1
    return out


def balanced_sample(rows, n: int, rng: np.random.Generator) -> list[str]:
    """n images without replacement, each weighted by its rarest class (background: like the median class)."""
    freq = np.zeros(CLASS_COUNT + 64)
    for _, cls in rows:
        for c in cls:
            freq[c] += 1
    present = freq[freq > 0]
    median_w = 1.0 / np.median(present) if len(present) else 1.0
    w = np.array([max((1.0 / freq[c] for c in cls), default=median_w) for _, cls in rows])
    n = min(n, len(rows))
    pick = rng.choice(len(rows), size=n, replace=False, p=w / w.sum())
    return [rows[i][0] for i in sorted(pick)]


def fixed_subset(rows, n: int) -> list[str]:
    """Every k-th validation image: the same subset on every call."""
    if n <= 0 or n >= len(rows):
        return [r[0] for r in rows]
    idx = np.linspace(0, len(rows) - 1, n).round().astype(int)
    return [rows[i][0] for i in sorted(set(idx.tolist()))]


def write_yaml(path: pathlib.Path, train_list: pathlib.Path, val_list: pathlib.Path, names: list[str]) -> None:
    path.write_text(f"train: {train_list}\nval: {val_list}\nnames:\n" +
                    "".join(f"  {i}: {n}\n" for i, n in enumerate(names)))


# --- the campaign state --------------------------------------------------------------------------------
def lr_at(images: float, a) -> float:
    if images < a.warmup_images:
        return a.lr0 * (0.1 + 0.9 * images / a.warmup_images)
    x = min(1.0, (images - a.warmup_images) / max(a.planned_images - a.warmup_images, 1))
    return a.lr_final + 0.5 * (a.lr0 - a.lr_final) * (1 + math.cos(math.pi * x))


def load_state(path: pathlib.Path) -> dict:
    if path.is_file():
        return json.loads(path.read_text())
    return {"image_iterations": 0, "train_seconds": 0.0, "chunks": 0, "best": {}}


def atomic_write(path: pathlib.Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data.encode() if isinstance(data, str) else data)
    os.replace(tmp, path)


def append_curve(path: pathlib.Path, row: dict, names: list[str]) -> None:
    cols = ["chunk", "utc", "data_version", "arch", "imgsz", "image_iterations", "train_hours",
            "chunk_images", "lr", "val_images", "mask_map50", "mask_map50_95", "box_map50", "exported"] + \
        [f"map50_{n}" for n in names]
    new = not path.is_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)


def validate(weights: str, data_yaml: pathlib.Path, names: list[str], imgsz: int = 640, device: str = "cpu") -> dict:
    from ultralytics import YOLO
    m = YOLO(weights, task="segment").val(data=str(data_yaml), imgsz=imgsz, batch=8, device=device, plots=False,
                                          split="val", verbose=False, workers=0)
    per = {n: float("nan") for n in names}
    for i, c in enumerate(m.seg.ap_class_index):
        per[names[int(c)]] = float(m.seg.ap50[i])
    return {"mask_map50": float(m.seg.map50), "mask_map50_95": float(m.seg.map), "box_map50": float(m.box.map50),
            "per_class": per}


def export(weights: str, out: pathlib.Path, name: str) -> pathlib.Path:
    """The checkpoint as OUT/NAME.onnx. Ultralytics writes its export beside the weights (for the committed
    checkpoint that is the bundled ONNX's own path), so it exports a copy in a folder of its own."""
    from ultralytics import YOLO
    with tempfile.TemporaryDirectory() as tmp:
        w = pathlib.Path(tmp) / pathlib.Path(weights).name
        shutil.copyfile(weights, w)
        onnx = pathlib.Path(YOLO(str(w)).export(format="onnx", imgsz=640, opset=17, simplify=True, dynamic=False,
                                                device="cpu"))
        dst = out / f"{name}.onnx"
        atomic_write(dst, onnx.read_bytes())
    return dst


def last_curve_lr(curve: pathlib.Path, default: float) -> float:
    """The learning rate of the curve's last chunk (what --export-only's checkpoint was trained at)."""
    if not curve.is_file():
        return default
    with curve.open() as fh:
        rows = list(csv.DictReader(fh))
    return float(rows[-1]["lr"]) if rows else default


def curve_table(curve: pathlib.Path, max_rows: int = 40) -> str:
    """The learning curve as a markdown table (image-iterations -> mask mAP50), thinned to max_rows."""
    if not curve.is_file():
        return "(no curve yet)"
    with curve.open() as fh:
        rows = list(csv.DictReader(fh))
    if len(rows) > max_rows:
        idx = sorted(set(np.linspace(0, len(rows) - 1, max_rows).round().astype(int).tolist()))
        rows = [rows[i] for i in idx]
    body = "\n".join(f"| {r['chunk']} | {int(r['image_iterations']):,} | {float(r['train_hours']):.2f} | {r['data_version']} | "
                     f"{float(r['lr']):.4f} | {float(r['mask_map50']):.3f} |" for r in rows)
    return ("| chunk | image-iterations | hours | data | lr | mask mAP50 |\n|---|---|---|---|---|---|\n" + body)


def dataset_credit(folder) -> str | None:
    """The credit line a dataset's licence asks for, from a Roboflow export's README.dataset.txt (its first
    lines: "# NAME", the URL, "Provided by ...", "License: ..."); None when the folder has none."""
    readme = pathlib.Path(folder) / "README.dataset.txt" if folder else None
    if readme is None or not readme.is_file():
        return None
    lines = [x.strip() for x in readme.read_text(errors="replace").splitlines() if x.strip()]
    name = next((x.lstrip("# ").split(" > ")[0] for x in lines if x.startswith("#")), readme.parent.name)
    url = next((x for x in lines if x.startswith("http")), "")
    by = next((x for x in lines if x.lower().startswith("provided by")), "")
    lic = next((x.split(":", 1)[1].strip() for x in lines if x.lower().startswith("license:")), "licence unstated")
    owner = url.rstrip("/").split("/")[-2] if url.count("/") >= 4 else ""
    who = f"{by[0].lower()}{by[1:]}" if by else "its author"
    if owner and "roboflow user" in who.lower():
        who = f"by Roboflow user {owner}"
    return f'"{name}" {who}, {lic}' + (f", {url}" if url else "")


def promotion_markdown(promo: dict) -> str:
    """The card's promotion section from tools/promote_check.py's --json (both models measured in one run)."""
    def f1(c):
        return 2 * c["tp"] / max(2 * c["tp"] + c["fp"] + c["fn"], 1)

    def counts(c):
        return f"TP {c['tp']}, FP {c['fp']}, FN {c['fn']}"

    def rp(c):
        return f"recall {c['tp'] / max(c['tp'] + c['fn'], 1):.2f}, precision {c['tp'] / max(c['tp'] + c['fp'], 1):.2f}"

    c, b = promo["candidate"], promo["bundled"]
    lines = [f"## Promotion (tools/promote_check.py, against the model it replaced, sha256 "
             f"{promo.get('bundled_sha256', '?')[:12]}, in the same run)", ""]
    for scene in promo.get("scenes", c["scenes"]):
        cs, bs = c["scenes"][scene], b["scenes"][scene]
        lines.append(f"- {scene} end to end (its masks, the default localiser, control frames): F1 {f1(cs):.3f} "
                     f"({counts(cs)}); before {f1(bs):.3f} ({counts(bs)}).")
    lines.append(f"- Synthetic pooled: {f1(c['synthetic_counts']):.3f} against {f1(b['synthetic_counts']):.3f} "
                 f"(one check allows {promo.get('tolerance', 1)} asset).")
    for scale, label in (("survey_scale", "survey scale"), ("as_photographed", "as photographed")):
        cc, bc = (c.get("real_scales") or {}).get(scale), (b.get("real_scales") or {}).get(scale)
        if cc and bc:
            lines.append(f"- Held-out real photographs, {label}: {counts(cc)}, {rp(cc)}; before {counts(bc)}, {rp(bc)}.")
    if c.get("real_counts") and b.get("real_counts"):
        lines.append(f"- Real photographs pooled over both scales: F1 {f1(c['real_counts']):.3f} against "
                     f"{f1(b['real_counts']):.3f}.")
    if c.get("real_panoramas") is not None and b.get("real_panoramas") is not None:
        lines.append(f"- Real panoramas without labels (a furnished flat whose only asset is one smoke detector): "
                     f"{c['real_panoramas']} detections on their faces; before {b['real_panoramas']}.")
        cl, bl = c.get("real_panoramas_located"), b.get("real_panoramas_located")
        if cl is not None and bl is not None:
            def listed(d):
                return ", ".join(f"{k} {v}" for k, v in d.items()) or "none"
            lines.append(f"- The assets a survey of that flat lists: {listed(cl)}; before {listed(bl)}.")
    if c.get("real_credit"):
        lines.append(f"\nPhotos: {c['real_credit']}.")
    return "\n".join(lines) + "\n"


def _mixed_in(ds: dict) -> str:
    """What real photos a campaign dataset mixes in (tools/train/mix_data.py), in the card's words."""
    m = ds.get("mixed_in")
    if not m:
        return " No real photographs."
    inst = ", ".join(f"{k} {v}" for k, v in (m.get("instances") or {}).items())
    return (f"\n  Mixed in: the {m.get('split', 'train')} split of `{m.get('source')}` ({m.get('photos')} photos, {inst}),"
            f" each linked {m.get('repeat')} times, plus {m.get('survey_pastes', 0)} survey-scale composites"
            f" (the photo scaled so its sign is {m.get('paste_px', '?')} px, pasted on a rendered crop); the set's other"
            f" splits stay held out.")


def model_card_markdown(card: dict, names: list[str], curve: pathlib.Path | None = None) -> str:
    ds = card.get("dataset") or {}
    inst = ds.get("instances", {})
    rows = "\n".join(f"| {c} | {inst.get('train', {}).get(c, '-')} | {inst.get('val', {}).get(c, '-')} | "
                     f"{card['per_class'].get(c, float('nan')):.3f} |" for c in names)
    if ds.get("source"):  # a user's dataset (firebim train)
        data = (f"- Data: `{ds['source']}` (data version `{card['data_version']}`), classes mapped "
                f"{ds.get('class_map')}, left out {ds.get('left_out') or 'none'}; "
                f"{ds.get('images', {}).get('train', '?')} training images (+{ds.get('synthetic_images', 0)} "
                f"synthetic faces), {card['val_images']} validation images.")
    else:
        data = f"""- Data: `firebim synth-faces`, data version `{card['data_version']}` (benchmark world, random corridor
  scenes, {ds.get('scenes', '?')} scenes of which {ds.get('val_scenes', '?')} held out for validation;
  looks: {card.get('looks', '?')}). Train: {ds.get('images', {}).get('train', '?')} native-scale
  {ds.get('crop_px', '?')}² crops of 640² faces (class-balanced, hard negatives); validation:
  {card['val_images']} whole 640² faces of the held-out scenes.{_mixed_in(ds)} Not trained on Fire-ART:
  see docs/recognition.md's real-photo check; `firebim train --data YOUR_DATASET` trains on your own data."""
    promo = card.get("promotion")
    promotion = "\n" + promotion_markdown(promo) if promo else ""
    credits = "".join(f"\nTraining data: {c}.\n" for c in card.get("credits") or [])
    return f"""# Model card: {card['model']}

- Architecture: {card['architecture']} (no pretrained weights); ONNX input 640² (whole cube-map faces),
  opset 17. Checkpoint to continue from: `{card['checkpoint']}` (weights only, fp16).
{data}
- Training: a campaign of {card['chunks']} resumable chunks, {card['image_iterations']:,} image-iterations
  at imgsz {card['imgsz']}, {card['train_hours']:.2f} h wall on {card.get('machine', 'a CPU')} (niced beside other work),
  SGD, learning rate {card['lr']:.4g} at the last chunk; curve in `models/training/curve.csv`.
  `make model` continues it.
- Validation (Ultralytics val, imgsz 640, whole faces): mask mAP50 **{card['mask_map50']:.3f}**,
  mask mAP50-95 {card['mask_map50_95']:.3f}, box mAP50 {card['box_map50']:.3f}.

| class | train instances | val instances | mask mAP50 |
|---|---|---|---|
{rows}

## Learning curve (`models/training/curve.csv`)

{curve_table(curve) if curve else "(not recorded)"}
{promotion}{credits}"""


def chunk_train(init: str, yaml_path: pathlib.Path, work: pathlib.Path, a, lr: float, seed: int) -> pathlib.Path:
    from ultralytics import YOLO
    model = YOLO(init)
    model.train(data=str(yaml_path), epochs=1, imgsz=a.imgsz, batch=a.batch, device=a.device, workers=a.workers,
                pretrained=init.endswith(".pt"), plots=False, amp=False, project=str(work), name="run", exist_ok=True,
                seed=seed, deterministic=False, verbose=False, val=False, optimizer="SGD", lr0=lr, lrf=1.0,
                momentum=0.937, weight_decay=5e-4, warmup_epochs=0, close_mosaic=0, cos_lr=False, patience=1000,
                cache=False)
    return work / "run" / "weights" / "last.pt"


def strip_to(src: pathlib.Path, dst: pathlib.Path) -> None:
    from ultralytics.utils.torch_utils import strip_optimizer
    tmp = dst.with_name(dst.name + ".tmp.pt")
    strip_optimizer(str(src), s=str(tmp))
    os.replace(tmp, dst)


class ActiveClock:
    """Wall time while the process runs, not while it is paused (SIGSTOP stops this thread too: a tick that
    took far longer than its second is a pause and is not counted)."""

    def __init__(self):
        import threading
        self.active = 0.0
        threading.Thread(target=self._tick, daemon=True).start()

    def _tick(self):
        while True:
            t0 = time.monotonic()
            time.sleep(1.0)
            dt = time.monotonic() - t0
            if dt < 5.0:
                self.active += dt


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--data", required=True, help="dataset folder with data.yaml (images/train, images/val)")
    ap.add_argument("--resume", action="store_true", help="continue from the checkpoint (else: from scratch)")
    ap.add_argument("--init", help="start a new campaign from these weights (e.g. the bundled models/*.pt: "
                                   "fine-tuning) instead of from scratch")
    ap.add_argument("--hours", type=float, default=None,
                    help="stop after the chunk that passes this many hours of running (paused time not counted)")
    ap.add_argument("--chunks", type=int, default=None, help="stop after this many chunks")
    ap.add_argument("--chunk-minutes", type=float, default=10.0, help="target length of a chunk (<= 15)")
    ap.add_argument("--chunk-images", type=int, default=0, help="images per chunk (0: from --chunk-minutes)")
    ap.add_argument("--val-images", type=int, default=0, help="a fixed validation subset of this many (0: all)")
    ap.add_argument("--val-imgsz", type=int, default=640,
                    help="validation size (640: whole cube-map faces; a photo dataset: its training size)")
    ap.add_argument("--arch", default="yolov8n-seg.yaml", help="architecture when starting from scratch")
    ap.add_argument("--imgsz", type=int, default=320, help="training size (native-scale crops)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--lr0", type=float, default=0.01)
    ap.add_argument("--lr-final", type=float, default=0.0005)
    ap.add_argument("--warmup-images", type=int, default=8000)
    ap.add_argument("--planned-images", type=int, default=1_500_000,
                    help="image-iterations over which the learning rate decays (the campaign's planned length)")
    ap.add_argument("--out", default=str(REPO / "models"), help="folder of the checkpoint, ONNX and card")
    ap.add_argument("--name", default="firebim-yolov8n-seg")
    ap.add_argument("--curve", default=None, help="learning curve (default OUT/training/curve.csv)")
    ap.add_argument("--no-export", action="store_true", help="never export the ONNX (dry runs, a GPU machine)")
    ap.add_argument("--export-only", action="store_true",
                    help="train nothing: validate the checkpoint (e.g. one brought back from a GPU run) and export "
                         "it if it beats the best on this data version")
    ap.add_argument("--guard-data", help="a second dataset (e.g. the classic look's validation faces): a checkpoint "
                                         "is exported only if it also scores at least the bundled ONNX there")
    ap.add_argument("--guard-tolerance", type=float, default=0.005,
                    help="how far below the bundled model's guard score a checkpoint may land and still be judged "
                         "end to end (default 0.005: chunk 32 was held back at 0.566 against 0.567 with a validation "
                         "score 0.028 above the bundled model's)")
    ap.add_argument("--promote-check", action="store_true",
                    help="before a checkpoint replaces the bundled model, tools/promote_check.py (the project's own "
                         "environment, .venv) must find it no worse end to end on the smoke scene and on the real "
                         "photographs; a refused candidate is checked again only after --promote-every images")
    ap.add_argument("--promote-every", type=int, default=20000,
                    help="image-iterations between end-to-end checks of refused candidates")
    ap.add_argument("--device", default="cpu", help="cpu, or a CUDA device index (0) on a GPU machine")
    a = ap.parse_args(argv)
    data_dir = pathlib.Path(a.data).resolve()
    data_yaml = data_dir / "data.yaml"
    if not data_yaml.is_file():
        print(f"train: {data_yaml} not found (make one with `firebim synth-faces --out {a.data}`)", file=sys.stderr)
        return 2
    if a.chunk_minutes > 15:
        print("train: --chunk-minutes above 15 would checkpoint less often than every 15 minutes", file=sys.stderr)
        return 2
    out = pathlib.Path(a.out)
    ckpt = out / f"{a.name}.pt"
    state_path = out / "training" / "campaign.json"
    curve = pathlib.Path(a.curve) if a.curve else out / "training" / "curve.csv"
    if a.resume and not ckpt.is_file():
        print(f"train: --resume: no checkpoint {ckpt}; start without --resume", file=sys.stderr)
        return 2
    if a.init and (a.resume or not pathlib.Path(a.init).is_file()):
        print(f"train: --init {a.init}: " + ("not with --resume" if a.resume else "no such file"), file=sys.stderr)
        return 2
    state = load_state(state_path) if a.resume else load_state(pathlib.Path("/nonexistent"))
    names = read_names(data_yaml)
    version = data_version(data_dir)
    train_rows = image_classes(data_dir / "images" / "train")
    val_rows = image_classes(data_dir / "images" / "val")
    if not train_rows or not val_rows:
        print(f"train: {data_dir}: needs images/train and images/val", file=sys.stderr)
        return 2
    work = pathlib.Path(tempfile.mkdtemp(prefix="firebim-train-"))
    offline_env(work / "cfg")
    val_list = work / "val.txt"
    val_list.write_text("\n".join(fixed_subset(val_rows, a.val_images)) + "\n")
    n_val = len(val_list.read_text().split())
    clock = ActiveClock()
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    init = str(ckpt) if a.resume else (str(pathlib.Path(a.init).resolve()) if a.init else a.arch)
    arch = state.get("arch", a.arch) if a.resume else a.arch
    counts = json.loads((data_dir / "counts.json").read_text()) if (data_dir / "counts.json").is_file() else {}
    counts.setdefault("instances", {})["val"] = label_instances(data_dir / "images" / "val", names)
    best = state["best"].get(version)
    onnx_path = out / f"{a.name}.onnx"
    if best is None and onnx_path.is_file() and not a.no_export:
        # a new data version: the bar is the bundled model on the new validation set
        vy = work / "bar.yaml"
        write_yaml(vy, val_list, val_list, names)
        bar = validate(str(onnx_path), vy, names)
        best = {"mask_map50": bar["mask_map50"], "source": "bundled ONNX before this data version"}
        state["best"][version] = best
        print(f"train: bar on {version}: bundled ONNX mask mAP50 {bar['mask_map50']:.3f}", flush=True)
    guard, guard_yaml = None, work / "guard.yaml"
    if a.guard_data and not a.no_export:
        gdir = pathlib.Path(a.guard_data).resolve()
        grows = image_classes(gdir / "images" / "val")
        if not grows:
            print(f"train: --guard-data {gdir}: no images/val", file=sys.stderr)
            return 2
        glist = work / "guard.txt"
        glist.write_text("\n".join(r[0] for r in grows) + "\n")
        write_yaml(guard_yaml, glist, glist, names)
        gkey = data_version(gdir)
        guard = state.setdefault("guard", {}).get(gkey)
        if guard is None and onnx_path.is_file():
            guard = {"data": gkey, "bar": validate(str(onnx_path), guard_yaml, names)["mask_map50"]}
            state["guard"][gkey] = guard
            print(f"train: guard bar on {gkey}: bundled ONNX mask mAP50 {guard['bar']:.3f}", flush=True)
    s_per_image = state.get("s_per_image", 0.2)
    done = 0
    if a.export_only and not a.resume:
        print("train: --export-only needs --resume (the checkpoint to judge)", file=sys.stderr)
        return 2
    while not stop["now"]:
        n_img = a.chunk_images or max(200, int(a.chunk_minutes * 60 / s_per_image))
        chunk = state["chunks"] + 1
        rng = np.random.default_rng([chunk, 17])
        shard = work / f"train-{chunk}.txt"
        shard.write_text("\n".join(balanced_sample(train_rows, n_img, rng)) + "\n")
        yaml_path = work / f"chunk-{chunk}.yaml"
        write_yaml(yaml_path, shard, val_list, names)
        lr = lr_at(state["image_iterations"], a)
        t0 = clock.active
        if a.export_only:  # judge the checkpoint as it is: no images trained, no new curve row's worth of work
            chunk, n_img = state["chunks"], 0
            lr = last_curve_lr(curve, lr)
            state["chunks"] -= 1
        else:
            print(f"train: chunk {chunk}: {n_img} images, lr {lr:.5f}, from {init}", flush=True)
            last = chunk_train(init, yaml_path, work / f"c{chunk}", a, lr, seed=chunk)
            s_per_image = (clock.active - t0) / n_img
            strip_to(last, ckpt)
        init = str(ckpt)
        vy = work / "val.yaml"
        write_yaml(vy, val_list, val_list, names)
        m = validate(str(ckpt), vy, names, a.val_imgsz, a.device)
        state["image_iterations"] += n_img
        if not a.export_only:  # judging is not training time
            state["train_seconds"] += clock.active - t0
        state["chunks"] = chunk
        state["arch"] = arch
        state["s_per_image"] = s_per_image
        # --export-only re-judges the checkpoint that may already be the recorded best (its export held back):
        # a tie is that same checkpoint
        improved = best is None or m["mask_map50"] > best["mask_map50"] or (
            a.export_only and m["mask_map50"] >= best["mask_map50"])
        guard_ok, guard_score = True, None
        if improved and guard is not None and not a.no_export:
            # promotion gate: the bundled model must not get worse on the guard set (the reference look)
            guard_score = validate(str(ckpt), guard_yaml, names, 640, a.device)["mask_map50"]
            guard_ok = guard_score >= guard["bar"] - a.guard_tolerance
            print(f"train: guard {guard['data']}: {guard_score:.3f} (bar {guard['bar']:.3f}, tolerance "
                  f"{a.guard_tolerance:.3f})"
                  f"{'' if guard_ok else ': not exported'}", flush=True)
        exported = improved and guard_ok and not a.no_export
        candidate = None
        if exported and a.promote_check:
            # the product's own judgement: located assets end to end and real photographs, against the bundled model
            due = state.get("promote_refused_at", -a.promote_every) + a.promote_every
            if state["image_iterations"] < due and not a.export_only:
                print(f"train: end-to-end check skipped (the last candidate was refused; next at {due:,} "
                      f"image-iterations)", flush=True)
                exported = False
            else:
                candidate = export(str(ckpt), work, "candidate")
                promo_json = work / "promotion.json"
                rc = subprocess.run([str(REPO / ".venv" / "bin" / "python"), str(REPO / "tools" / "promote_check.py"),
                                     str(candidate), "--bundled", str(out / f"{a.name}.onnx"),
                                     "--json", str(promo_json)]).returncode
                exported = rc == 0
                if not exported:
                    state["promote_refused_at"] = state["image_iterations"]
                    # kept (not in git): a refused candidate may still be promoted by hand, and the next chunk
                    # overwrites the checkpoint (session 8 lost chunk 20's .pt that way)
                    keep = REPO / "build" / "candidates"
                    keep.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(ckpt, keep / f"chunk-{chunk}.pt")
                    shutil.copyfile(candidate, keep / f"chunk-{chunk}.onnx")
                    print(f"train: refused by the end-to-end check: the bundled model stays (candidate kept in "
                          f"{keep}/chunk-{chunk}.pt, .onnx)", flush=True)
        row = {"chunk": chunk, "utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
               "data_version": version, "arch": arch, "imgsz": a.imgsz, "image_iterations": state["image_iterations"],
               "train_hours": round(state["train_seconds"] / 3600, 3),
               "chunk_images": n_img, "lr": round(lr, 6), "val_images": n_val,
               "mask_map50": round(m["mask_map50"], 4), "mask_map50_95": round(m["mask_map50_95"], 4),
               "box_map50": round(m["box_map50"], 4), "exported": int(exported)}
        row.update({f"map50_{n}": ("" if math.isnan(v) else round(v, 4)) for n, v in m["per_class"].items()})
        if exported:
            if candidate is not None:
                atomic_write(out / f"{a.name}.onnx", candidate.read_bytes())
            else:
                export(str(ckpt), out, a.name)
            if guard is not None:  # the bar is the best bundled model's own score: with the tolerance it may be
                guard["bar"] = round(max(guard_score, guard["bar"]), 4)   # met from below, never walked down
            best = {"mask_map50": m["mask_map50"], "chunk": chunk}
            state["best"][version] = best
            card = {"model": f"{a.name}.onnx", "checkpoint": ckpt.name, "architecture": arch.replace(".yaml", ""),
                    "classes": names, "data_version": version, "dataset": counts,
                    "looks": dict(sorted(collections.Counter(counts.get("looks", {}).values()).items())),
                    "imgsz": a.imgsz, "export_imgsz": 640, "chunks": chunk,
                    "image_iterations": state["image_iterations"], "train_hours": state["train_seconds"] / 3600,
                    "machine": f"{os.cpu_count()} CPU cores, no GPU", "lr": lr, "val_images": n_val,
                    "mask_map50": m["mask_map50"], "mask_map50_95": m["mask_map50_95"], "box_map50": m["box_map50"],
                    "per_class": m["per_class"],
                    "credits": [c for c in (dataset_credit((counts.get("mixed_in") or {}).get("source")),
                                            dataset_credit(counts.get("source"))) if c]}
            if candidate is not None and (work / "promotion.json").is_file():
                card["promotion"] = json.loads((work / "promotion.json").read_text())
            atomic_write(out / f"{a.name}.card.json", json.dumps(card, indent=1))
            if not a.export_only:  # the chunk's row is in the curve already
                append_curve(curve, row, names)
            atomic_write(out / f"{a.name}.md", model_card_markdown(card, names, curve))
        elif not a.export_only:
            append_curve(curve, row, names)
        atomic_write(state_path, json.dumps(state, indent=1))
        best_txt = f"{best['mask_map50']:.3f}" if best else "none yet"
        print(f"train: chunk {chunk}: mask mAP50 {m['mask_map50']:.3f} (best {best_txt}), "
              f"{s_per_image:.3f} s/image{', exported' if exported else ''}", flush=True)
        shutil.rmtree(work / f"c{chunk}", ignore_errors=True)
        done += 1
        if a.export_only or (a.chunks and done >= a.chunks):
            break
        if a.hours and clock.active > a.hours * 3600:
            break
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
