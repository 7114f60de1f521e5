"""Train a YOLOv8n-seg model from scratch, offline, and export it to ONNX with its metadata.

    .venv-train/bin/python tools/train/train.py --data DATASET [--epochs 30] [--imgsz 320] [--out models/]

DATASET is a `firebim synth-faces` folder or any YOLO-seg dataset with a data.yaml
(e.g. Fire-ART). No download happens: YOLO_OFFLINE=1, the model is built from
`yolov8n-seg.yaml` (pretrained=False), plots are off, AMP is off (its check
downloads weights), and a local TTF font is placed where Ultralytics looks for
Arial.ttf. This tool is optional: nothing in services/ imports it or Ultralytics.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time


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


def model_card_markdown(card: dict) -> str:
    ds = card["dataset"] if isinstance(card["dataset"], dict) else {}
    rows = "\n".join(f"| {c} | {ds.get('instances', {}).get('train', {}).get(c, '-')} | "
                     f"{ds.get('instances', {}).get('val', {}).get(c, '-')} | "
                     f"{card['per_class'].get(c, {}).get('mask_map50', float('nan')):.3f} | "
                     f"{card['per_class'].get(c, {}).get('mask_map50_95', float('nan')):.3f} |"
                     for c in card["classes"])
    return f"""# Model card: {card['model']}

- Architecture: {card['architecture']}; ONNX input {card['export_imgsz']}² (whole cube-map faces).
- Data: `firebim synth-faces` (benchmark world, random corridor scenes; {ds.get('scenes', '?')} scenes, of which
  {ds.get('val_scenes', '?')} held out for validation; {ds.get('images', {})} native-scale {ds.get('crop_px', '?')}² crops
  of 640² faces). Not trained on Fire-ART: on real photographs expect far worse results; train on Fire-ART with
  `tools/train/train.py --data FIRE_ART_DIR` for real use.
- Training: {card['epochs']} epochs (stages {card.get('stages', [card['epochs']])}, each continuing the last), batch {card['batch']}, imgsz {card['train_imgsz']}, seed {card['seed']}, CPU (2 cores),
  {card['train_seconds'] / 60:.0f} min, no pretrained weights, offline (`make model` reproduces it).
- Validation (held-out scenes, {card['train_imgsz']}² crops, Ultralytics val): mask mAP50 {card['val_mask_map50']:.3f},
  mask mAP50-95 {card['val_mask_map50_95']:.3f}, box mAP50 {card['val_box_map50']:.3f}.

| class | train instances | val instances | mask mAP50 | mask mAP50-95 |
|---|---|---|---|---|
{rows}
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder with data.yaml")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--imgsz", type=int, default=320, help="training size (native-scale crops)")
    ap.add_argument("--export-imgsz", type=int, default=640, help="ONNX input size (whole faces)")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="models", help="folder for the .onnx and the model card")
    ap.add_argument("--name", default="firebim-yolov8n-seg")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--init", help="continue from these weights (.pt of an earlier run) instead of from scratch")
    ap.add_argument("--prior-card", help="model card of the --init run: its epochs and time are added to this card's")
    ap.add_argument("--keep", help="also copy the run's best.pt here (to continue from it later)")
    a = ap.parse_args(argv)
    data = pathlib.Path(a.data).resolve() / "data.yaml"
    if not data.is_file():
        print(f"train: {data} not found", file=sys.stderr)
        return 2
    # checked before hours of training, not after
    for flag, path in (("--init", a.init), ("--prior-card", a.prior_card)):
        if path and not pathlib.Path(path).is_file():
            print(f"train: {flag} {path} not found", file=sys.stderr)
            return 2
    prior = json.loads(pathlib.Path(a.prior_card).read_text()) if a.prior_card else {}
    if prior and not prior.get("stages"):
        prior["stages"] = [prior.get("epochs", 0)]
    work = pathlib.Path(tempfile.mkdtemp(prefix="firebim-train-"))
    offline_env(work / "cfg")
    from ultralytics import YOLO

    t0 = time.time()
    model = YOLO(a.init or "yolov8n-seg.yaml")
    model.train(data=str(data), epochs=a.epochs, imgsz=a.imgsz, batch=a.batch, device="cpu", workers=a.workers,
                pretrained=bool(a.init), plots=False, amp=False, project=str(work), name="run", exist_ok=True,
                seed=a.seed, deterministic=True, verbose=False, patience=1000)
    train_s = time.time() - t0
    best = work / "run" / "weights" / "best.pt"
    if a.keep:
        pathlib.Path(a.keep).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(best, a.keep)
    model = YOLO(str(best))
    metrics = model.val(data=str(data), imgsz=a.imgsz, batch=a.batch, device="cpu", plots=False, split="val",
                        verbose=False)
    names = model.names
    per_class = {}
    seg = metrics.seg
    for i, c in enumerate(seg.ap_class_index):
        per_class[names[int(c)]] = {"mask_map50": float(seg.ap50[i]), "mask_map50_95": float(seg.ap[i])}
    onnx_path = pathlib.Path(model.export(format="onnx", imgsz=a.export_imgsz, opset=17, simplify=True,
                                          dynamic=False, device="cpu"))
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dst = out / f"{a.name}.onnx"
    shutil.copyfile(onnx_path, dst)
    counts = pathlib.Path(a.data) / "counts.json"
    card = {"model": dst.name, "architecture": "yolov8n-seg (from yolov8n-seg.yaml, no pretrained weights)",
            "classes": [names[i] for i in sorted(names)], "train_imgsz": a.imgsz, "export_imgsz": a.export_imgsz,
            "epochs": a.epochs + prior.get("epochs", 0), "stages": prior.get("stages", []) + [a.epochs],
            "batch": a.batch, "seed": a.seed, "train_seconds": round(train_s + prior.get("train_seconds", 0), 1),
            "val_mask_map50": float(seg.map50), "val_mask_map50_95": float(seg.map),
            "val_box_map50": float(metrics.box.map50), "per_class": per_class,
            "dataset": json.loads(counts.read_text()) if counts.exists() else str(a.data)}
    (out / f"{a.name}.card.json").write_text(json.dumps(card, indent=1))
    (out / f"{a.name}.md").write_text(model_card_markdown(card))
    print(json.dumps({k: card[k] for k in ("model", "train_seconds", "val_mask_map50", "val_mask_map50_95")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
