"""Train the second-stage verifier (firebim.segment.verify) on patches from tools/train/verifier_data.py.

    .venv-train/bin/python tools/train/verifier.py --data build/verifier/data.npz --out models/firebim-verifier.onnx \
        [--epochs 12] [--json build/verifier/result.json]

PyTorch only (BSD; no Ultralytics). A small CNN (four stride-2 stages, 16-128 channels, about 0.3 M
parameters, a few milliseconds per batch of patches on a CPU core) learns the 15 classes, person and
background from the detector's own proposals, labelled by the ground truth they cover, plus jittered
ground-truth boxes. Class-balanced sampling; colour, exposure, noise, blur and shift augmentation.

Three disjoint sets, by scene:
  - training: the training scenes' crops but `--calib-scenes` of them, the pasted real photos and the real
    photos' train split;
  - calibration: those held-out training scenes' detector proposals. The combination of detector and
    verifier (weight w in det_score^(1-w) * p^w; relabel or not) is chosen there by mask AP50 — never on
    the validation faces and never on the reference scenes;
  - validation: the dataset's validation faces (scenes no model of ours trained on): the figures reported,
    mask AP50 per class with the detector alone (w = 0) and with the chosen combination, from the same
    proposals and the same evaluator.
The ONNX carries its class names, patch geometry and the chosen combination in its metadata.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from apmetric import ap101  # noqa: E402

N_FIRE = 15


def match(det_img, det_cls, det_score, pairs, gt_class, gt_image, images, n_classes=N_FIRE):
    """Per class: (scores, true-positive flags) of the detections in `images`, by score, and the number of
    ground-truth instances; pairs are (row, gt, iou >= 0.5). Greedy by score: a detection takes the unmatched
    ground truth of its class with the highest IoU."""
    images = set(int(i) for i in images)
    by_row: dict[int, list[tuple[int, float]]] = {}
    for r, g, v in pairs:
        by_row.setdefault(int(r), []).append((int(g), float(v)))
    in_img = np.array([int(i) in images for i in det_img])
    out = {}
    for c in range(n_classes):
        gset = {g for g in range(len(gt_class)) if gt_class[g] == c and int(gt_image[g]) in images}
        rows = np.where((det_cls == c) & in_img)[0]
        rows = rows[np.argsort(-det_score[rows], kind="stable")]
        used, tp = set(), []
        for r in rows:
            cand = [(v, g) for g, v in by_row.get(int(r), []) if g in gset and g not in used]
            if cand:
                used.add(max(cand)[1])
            tp.append(bool(cand))
        out[c] = (det_score[rows], np.array(tp, bool), len(gset))
    return out


def ap50(matched) -> dict:
    """Mask AP50 per class with ground truth (COCO's 101-point interpolation)."""
    return {c: ap101(scores, tp, n_gt) for c, (scores, tp, n_gt) in matched.items() if n_gt}


def f1_at(matched, t) -> tuple[float, int, int, int]:
    """F1 pooled over classes of the detections scoring >= t (a number, or {class: threshold}): (F1, TP, FP, FN)."""
    th = (lambda c: t.get(c, t["default"])) if isinstance(t, dict) else (lambda c: t)  # noqa: E731
    tp = sum(int(f[s >= th(c)].sum()) for c, (s, f, _) in matched.items())
    n = sum(int((s >= th(c)).sum()) for c, (s, _, _) in matched.items())
    gt = sum(g for _, _, g in matched.values())
    return 2 * tp / max(n + gt, 1), tp, n - tp, gt - tp


def class_thresholds(matched, default: float, grid, min_gt: int = 30) -> dict:
    """Per class the threshold of best F1 on `matched` (classes with at least `min_gt` instances; others keep
    `default`)."""
    out = {"default": default}
    for c, (s, f, g) in matched.items():
        if g < min_gt:
            continue
        f1s = [2 * int(f[s >= t].sum()) / max(int((s >= t).sum()) + g, 1) for t in grid]
        out[c] = float(grid[int(np.argmax(f1s))])
    return out


class Net(nn.Module):
    def __init__(self, k: int, width=(16, 32, 64, 128)):
        super().__init__()
        layers, c_in = [], 3
        for i, c in enumerate(width):
            layers += [nn.Conv2d(c_in, c, 3, 2 if i else 1, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True),
                       nn.Conv2d(c, c, 3, 1, 1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            if i:
                layers += [nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
            c_in = c
        layers += [nn.Conv2d(c_in, c_in * 2, 3, 2, 1, bias=False), nn.BatchNorm2d(c_in * 2), nn.ReLU(inplace=True)]
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Dropout(0.2), nn.Linear(c_in * 2, k))

    def forward(self, x):
        return self.head(self.features(x).mean((2, 3)))


def augment(x: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """x: (B, 3, S, S) in 0-1 RGB. Exposure, white balance, contrast, noise, blur, a small shift and scale."""
    b = x.shape[0]
    r = lambda *s: torch.rand(*s, generator=g)  # noqa: E731
    gain = torch.exp((r(b, 1, 1, 1) - 0.5) * 0.9)
    wb = torch.exp((r(b, 3, 1, 1) - 0.5) * 0.3)
    mean = x.mean((1, 2, 3), keepdim=True)
    contrast = 0.7 + 0.6 * r(b, 1, 1, 1)
    x = ((x - mean) * contrast + mean) * gain * wb
    # shift / scale by an affine grid (up to 8 % shift, 0.85-1.15 scale)
    s = 0.85 + 0.3 * r(b)
    t = (r(b, 2) - 0.5) * 0.16
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = s
    theta[:, 1, 1] = s
    theta[:, :, 2] = t
    grid = F.affine_grid(theta, x.shape, align_corners=False)
    x = F.grid_sample(x, grid, padding_mode="border", align_corners=False)
    blur = r(b) < 0.3
    if blur.any():
        k = torch.tensor([1.0, 2.0, 1.0])
        k = (k[:, None] * k[None, :]) / 16
        k = k.expand(3, 1, 3, 3)
        x[blur] = F.conv2d(F.pad(x[blur], (1, 1, 1, 1), mode="replicate"), k, groups=3)
    x = x + torch.randn(x.shape, generator=g) * (0.04 * r(b, 1, 1, 1))
    return x.clamp(0, 1)


def to_tensor(patches: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(patches[..., ::-1].transpose(0, 3, 1, 2))).float() / 255.0


def predict(net, patches, batch=512) -> np.ndarray:
    net.eval()
    out = []
    with torch.no_grad():
        for i in range(0, len(patches), batch):
            out.append(F.softmax(net(to_tensor(patches[i:i + batch])), 1).numpy())
    return np.concatenate(out) if out else np.zeros((0, 0))


def combine(det_cls, det_score, probs, weight, relabel):
    if weight <= 0:
        return det_cls.copy(), det_score.copy()
    fire = probs[:, :N_FIRE]
    if relabel:
        cls = fire.argmax(1)
    else:
        cls = det_cls.copy()
    p = fire[np.arange(len(cls)), cls]
    return cls, det_score ** (1 - weight) * np.maximum(p, 1e-9) ** weight


def load(paths: list[str]) -> dict:
    """Several patch files as one: image, row and ground-truth indices offset."""
    parts = [dict(np.load(p)) for p in paths]
    out = {k: parts[0][k] for k in ("targets", "meta")}
    for p in parts[1:]:
        if list(p["targets"]) != list(out["targets"]):
            raise SystemExit(f"verifier: {paths}: the patch files have different class lists")
    rows = imgs = gts = 0
    cat = {k: [] for k in ("patch", "target", "det_cls", "det_score", "image", "pairs", "gt_class", "gt_image",
                           "image_group", "image_name")}
    for p in parts:
        for k in cat:
            v = p[k]
            if k == "image" or k == "gt_image":
                v = v + imgs
            elif k == "pairs":
                v = v + [rows, gts, 0]
            cat[k].append(v)
        rows, imgs, gts = rows + len(p["patch"]), imgs + len(p["image_group"]), gts + len(p["gt_class"])
    out.update({k: np.concatenate(v) for k, v in cat.items()})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--data", required=True, action="append",
                    help="patches (tools/train/verifier_data.py); repeat to join several, e.g. the fresh calibration "
                         "scenes' (--val-group calib)")
    ap.add_argument("--out", required=True, help="the ONNX to write")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--lr", type=float, default=3e-3)
    ap.add_argument("--calib-scenes", type=int, default=5, help="training scenes held out for the calibration")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--weights", help="start from these weights (a .pt this tool wrote; with --epochs 0: only "
                    "calibrate, evaluate and export them)")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    pathlib.Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(a.seed)
    g = torch.Generator().manual_seed(a.seed)
    d = load(a.data)
    targets = [str(t) for t in d["targets"]]
    patches, target, det_cls, det_score, image = d["patch"], d["target"], d["det_cls"], d["det_score"], d["image"]
    group = d["image_group"]
    scenes = sorted({str(x) for x in group if str(x).startswith("s")})
    rng = np.random.default_rng(a.seed)
    img_group = np.array([str(x) for x in group])
    row_group = img_group[image]
    is_val = row_group == "val"
    if (row_group == "calib").any():  # fresh scenes neither model trained on (verifier_data.py --val-group calib)
        calib_scenes = {"calib"}
    else:  # else training scenes of the verifier's own held out (the detector has seen them: it looks better there)
        calib_scenes = set(rng.choice(scenes, size=min(a.calib_scenes, len(scenes) - 1), replace=False))
    is_cal = np.isin(row_group, list(calib_scenes))
    train_rows = np.where(~is_val & ~is_cal & (target >= 0))[0]
    k = len(targets)
    counts = np.bincount(target[train_rows], minlength=k)
    print(f"verifier: {len(patches)} patches; training {len(train_rows)} ({', '.join(f'{t} {c}' for t, c in zip(targets, counts))}); "
          f"calibration scenes {sorted(calib_scenes)}", flush=True)
    # class-balanced: each class the same mass, background three times that
    w_cls = np.where(counts > 0, 1.0 / np.maximum(counts, 1), 0.0)
    w_cls[targets.index("background")] *= 3.0
    w = w_cls[target[train_rows]]
    w /= w.sum()
    net = Net(k)
    if a.weights:
        net.load_state_dict(torch.load(a.weights, map_location="cpu"))
    print(f"verifier: {sum(p.numel() for p in net.parameters()) / 1e6:.2f} M parameters", flush=True)
    steps_per_epoch = int(math.ceil(len(train_rows) / a.batch))
    total = max(steps_per_epoch * a.epochs, 1)
    opt = torch.optim.AdamW(net.parameters(), lr=a.lr, weight_decay=5e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=a.lr, total_steps=total, pct_start=0.1)
    t0 = time.time()
    cal_rows = np.where(is_cal & (target >= 0))[0]
    curve = []
    for ep in range(a.epochs):
        net.train()
        picks = rng.choice(train_rows, size=steps_per_epoch * a.batch, p=w)
        loss_sum = 0.0
        for s in range(steps_per_epoch):
            rows = picks[s * a.batch:(s + 1) * a.batch]
            x = augment(to_tensor(patches[rows]), g)
            y = torch.from_numpy(target[rows].astype(np.int64))
            loss = F.cross_entropy(net(x), y, label_smoothing=0.05)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            loss_sum += float(loss)
        pc = predict(net, patches[cal_rows])
        acc = float((pc.argmax(1) == target[cal_rows]).mean())
        curve.append({"epoch": ep + 1, "loss": loss_sum / steps_per_epoch, "calib_accuracy": acc,
                      "seconds": time.time() - t0})
        print(f"verifier: epoch {ep + 1}/{a.epochs} loss {loss_sum / steps_per_epoch:.3f} calibration accuracy "
              f"{acc:.3f} ({time.time() - t0:.0f} s)", flush=True)
        torch.save(net.state_dict(), pathlib.Path(a.out).with_suffix(".pt"))  # each epoch: a stop loses one
    # proposals (detector rows, not ground-truth patches) of the calibration and validation images
    prop = det_cls >= 0
    probs = np.zeros((len(patches), k), np.float32)
    rows = np.where(prop & (is_cal | is_val))[0]
    probs[rows] = predict(net, patches[rows])
    pairs, gt_class, gt_image = d["pairs"], d["gt_class"], d["gt_image"]
    cal_images = np.unique(image[is_cal])
    val_images = np.unique(image[is_val])

    def matched(images, weight, relabel):
        c, s = combine(det_cls, det_score, probs, weight, relabel)
        return match(image, np.where(prop, c, -1), s, pairs, gt_class, gt_image, images)

    def mean_ap(m):
        per = ap50(m)
        return float(np.mean(list(per.values()))), per

    thresholds = np.round(np.arange(0.05, 0.91, 0.05), 2)
    grid, best_t, f1_curves = {}, {}, {}
    for relabel in (False, True):
        for weight in (0.0, 0.25, 0.5, 0.75, 1.0):
            if weight == 0 and relabel:
                continue
            m = matched(cal_images, weight, relabel)
            grid[(weight, relabel)] = mean_ap(m)[0]
            f1s = [f1_at(m, t)[0] for t in thresholds]
            f1_curves[(weight, relabel)] = [round(v, 4) for v in f1s]
            best_t[(weight, relabel)] = float(thresholds[int(np.argmax(f1s))])
            print(f"verifier: calibration weight {weight} relabel {relabel}: mask AP50 {grid[(weight, relabel)]:.4f}, "
                  f"best F1 {max(f1s):.3f} at score {best_t[(weight, relabel)]}")
    best = max(grid, key=grid.get)
    mb, mv = matched(val_images, 0.0, False), matched(val_images, *best)
    (base_val, base_per), (ver_val, ver_per) = mean_ap(mb), mean_ap(mv)
    names = targets[:N_FIRE]
    print(f"verifier: chosen weight {best[0]} relabel {best[1]} (threshold {best_t[best]}); validation mask AP50 "
          f"{base_val:.4f} (detector alone) -> {ver_val:.4f}")
    f1_base, f1_ver = f1_at(mb, 0.25), f1_at(mv, best_t[best])
    print(f"verifier: validation F1 at the stage's threshold: {f1_base[0]:.3f} (TP {f1_base[1]}, FP {f1_base[2]}, "
          f"FN {f1_base[3]}) at 0.25 -> {f1_ver[0]:.3f} (TP {f1_ver[1]}, FP {f1_ver[2]}, FN {f1_ver[3]}) at {best_t[best]}")
    per_class = class_thresholds(matched(cal_images, *best), best_t[best], thresholds)
    f1_pc = f1_at(mv, per_class)
    print(f"verifier: per-class thresholds from the calibration ({', '.join(f'{targets[c]} {t}' for c, t in per_class.items() if c != 'default')}): "
          f"validation F1 {f1_pc[0]:.3f} (TP {f1_pc[1]}, FP {f1_pc[2]}, FN {f1_pc[3]})")
    for c in sorted(base_per):
        print(f"  {names[c]:26s} {base_per[c]:.3f} -> {ver_per[c]:.3f}")
    out = pathlib.Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    net.eval()
    meta = json.loads(str(d["meta"][()] if d["meta"].shape == () else d["meta"]))
    geo = meta["geometry"]
    torch.onnx.export(net, torch.zeros(1, 3, geo["size"], geo["size"]), str(out), input_names=["patches"],
                      output_names=["logits"], dynamic_axes={"patches": {0: "n"}, "logits": {0: "n"}},
                      opset_version=17, dynamo=False)
    import onnx
    m = onnx.load(str(out))
    for key, val in {"names": repr(targets), "patch": json.dumps(geo),
                     "combine": json.dumps({"weight": best[0], "relabel": best[1], "threshold": best_t[best]}),
                     "detector_sha256": meta.get("model_sha256", ""),
                     "trained_on": " + ".join(pathlib.Path(p).name for p in a.data)}.items():
        e = m.metadata_props.add()
        e.key, e.value = key, val
    onnx.save(m, str(out))
    res = {"curve": curve, "calibration": {f"w{k_[0]}_relabel{k_[1]}": v for k_, v in grid.items()},
           "chosen": {"weight": best[0], "relabel": best[1], "threshold": best_t[best]},
           # the chosen combination's pooled F1 on the calibration scenes at each threshold: how sharp the choice is
           "calibration_f1_by_threshold": dict(zip((float(t) for t in thresholds), f1_curves[best])),
           "calibration_scenes": sorted(calib_scenes),
           "validation": {"detector": base_val, "verified": ver_val, "f1_detector": f1_base, "f1_verified": f1_ver,
                          "per_class": {names[c]: [base_per[c], ver_per[c]] for c in sorted(base_per)}},
           "train_patches": int(len(train_rows)), "seconds": time.time() - t0}
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(res, indent=1))
    print(f"verifier: wrote {out} ({out.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
