"""The paper's evaluation (Eqs. 4-7, Tables 5-6): per-class one-to-one matching within a distance.

Per class, predictions and ground truth of that class are matched one-to-one by
minimum total distance (Hungarian algorithm), pairs farther than `max_dist_m`
discarded; matched pairs are TP, unmatched predictions FP, unmatched ground
truth FN. P = TP/(TP+FP), R = TP/(TP+FN), F1 = 2PR/(P+R), d = mean distance of
the TPs. Averages are means over classes, as in Tables 5-6: a class with ground
truth but no TP counts 0 in P/R/F1 and is left out of the distance average. A
class with predictions but no ground truth (not in the paper's tables) gets
P = 0, F1 = 0 and counts in the P and F1 averages; its recall is undefined and
left out of the recall average.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib

import numpy as np
from scipy.optimize import linear_sum_assignment

from firebim.runtime.classes import CLASS_NAMES, UnknownClassError, class_index


class EvalError(ValueError):
    """Unusable prediction or ground-truth file; the message names it."""


@dataclasses.dataclass
class ClassRow:
    cls: str
    gt: int
    tp: int
    fp: int
    fn: int
    precision: float | None
    recall: float | None
    f1: float | None
    distance_m: float | None

    def as_dict(self) -> dict:
        return {"class": self.cls, "gt": self.gt, "tp": self.tp, "fp": self.fp, "fn": self.fn,
                "precision": self.precision, "recall": self.recall, "f1": self.f1, "distance_m": self.distance_m}


def _ratio(a: int, b: int) -> float | None:
    return a / b if b else None


def row_from_counts(cls: str, tp: int, fp: int, fn: int, distances=()) -> ClassRow:
    gt = tp + fn
    p = _ratio(tp, tp + fp)
    r = _ratio(tp, gt)
    if gt == 0 and tp + fp > 0:
        p, r = 0.0, None
    if p is None and gt:
        p = 0.0
    f1 = None
    if p is not None and (r is not None or gt == 0):
        rr = r or 0.0
        f1 = 2 * p * rr / (p + rr) if p + rr > 0 else 0.0
    d = float(np.mean(distances)) if len(distances) else None
    return ClassRow(cls, gt, tp, fp, fn, p, r, f1, d)


def _half_up_pct(v: float) -> float:
    return float(np.floor(100 * v + 0.5)) / 100


def averages(rows: list[ClassRow], paper_rounding: bool = False) -> dict:
    """Means over classes. `paper_rounding` averages the per-class values rounded to whole
    percent, as the paper's Tables 5-6 do (it reproduces their printed averages)."""
    def mean(vals):
        vals = [v for v in vals if v is not None]
        if paper_rounding:
            vals = [_half_up_pct(v) for v in vals]
        return float(np.mean(vals)) if vals else None
    return {"precision": mean(r.precision for r in rows), "recall": mean(r.recall for r in rows),
            "f1": mean(r.f1 for r in rows),
            "distance_m": (float(np.mean(d)) if (d := [r.distance_m for r in rows if r.tp]) else None)}


def match(pred: list[dict], gt: list[dict], max_dist_m: float = 1.0) -> tuple[list[ClassRow], list[dict]]:
    """Rows per class (classes in GT or predictions, in the 15-class order) and the matched pairs."""
    rows, pairs = [], []
    for cls in CLASS_NAMES:
        P = [a for a in pred if a["class"] == cls]
        G = [a for a in gt if a["class"] == cls]
        if not P and not G:
            continue
        dists = []
        if P and G:
            pp = np.array([a["position_m"] for a in P], np.float64)
            gg = np.array([a["position_m"] for a in G], np.float64)
            D = np.linalg.norm(pp[:, None, :] - gg[None, :, :], axis=2)
            cost = np.where(D <= max_dist_m, D, 1e6)
            ri, ci = linear_sum_assignment(cost)
            for i, j in zip(ri, ci):
                if D[i, j] <= max_dist_m:
                    dists.append(float(D[i, j]))
                    pairs.append({"class": cls, "pred": P[i].get("id"), "gt": G[j].get("id"), "distance_m": float(D[i, j])})
        tp = len(dists)
        rows.append(row_from_counts(cls, tp, len(P) - tp, len(G) - tp, dists))
    return rows, pairs


# Asset coordinates beyond this (metres from the model's origin) are refused: a site is a few km at most, and
# 1e30 was written into the IFC as given.
MAX_COORDINATE_M = 10_000.0


def load_assets(path: str | pathlib.Path) -> list[dict]:
    """Assets (class, position_m in metres, model coordinates) from an asset file or an enriched IFC."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise EvalError(f"{p}: no such file")
    if p.suffix.lower() == ".ifc":
        from firebim.bim_writer.readback import assets_from_ifc
        return assets_from_ifc(str(p))
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise EvalError(f"{p}: not JSON ({exc})") from None
    if not isinstance(doc, dict) or doc.get("schema") != "firebim.assets/v1":
        raise EvalError(f"{p}: not a firebim.assets/v1 asset file")
    scale = {"m": 1.0, "mm": 0.001}.get(doc.get("units", "m"))
    if scale is None:
        raise EvalError(f"{p}: unknown units {doc.get('units')!r}")
    assets = doc.get("assets", [])
    if not isinstance(assets, list):
        raise EvalError(f"{p}: 'assets' must be a list")
    out = []
    for i, a in enumerate(assets):
        if not isinstance(a, dict) or not isinstance(a.get("class"), str):
            raise EvalError(f"{p}: assets[{i}] has no class (a mapping with \"class\" and \"position_m\")")
        try:
            cls = CLASS_NAMES[class_index(a["class"])]
        except UnknownClassError as exc:
            raise EvalError(f"{p}: assets[{i}]: {exc}") from None
        pos = a.get("position_m")
        if (not isinstance(pos, list) or len(pos) != 3
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pos)):
            raise EvalError(f"{p}: assets[{i}] has no [x, y, z] position_m of numbers (got {pos!r})")
        xyz = [float(v) * scale for v in pos]
        if not all(math.isfinite(v) and abs(v) <= MAX_COORDINATE_M for v in xyz):
            raise EvalError(f"{p}: assets[{i}] position_m {pos} is not a place in a building "
                            f"(finite, within {MAX_COORDINATE_M / 1000:.0f} km of the model's origin)")
        out.append({**a, "class": cls, "position_m": xyz, "id": a.get("id", f"#{i}")})
    return out


def evaluate_files(pred_path, gt_path, max_dist_m: float = 1.0) -> dict:
    rows, pairs = match(load_assets(pred_path), load_assets(gt_path), max_dist_m)
    return {"max_dist_m": max_dist_m, "classes": [r.as_dict() for r in rows], "average": averages(rows),
            "matches": pairs}


def _pct(v):
    return "-" if v is None else f"{100 * v:.0f}%"


def format_table(result: dict, title: str = "") -> str:
    lines = [title] if title else []
    lines.append(f"{'class':<26}{'GT':>4}{'TP':>4}{'FP':>4}{'FN':>4}{'P':>7}{'R':>7}{'F1':>7}{'d (m)':>9}")
    for r in result["classes"]:
        d = "-" if r["distance_m"] is None else f"{r['distance_m']:.3f}"
        lines.append(f"{r['class']:<26}{r['gt']:>4}{r['tp']:>4}{r['fp']:>4}{r['fn']:>4}"
                     f"{_pct(r['precision']):>7}{_pct(r['recall']):>7}{_pct(r['f1']):>7}{d:>9}")
    a = result["average"]
    d = "-" if a["distance_m"] is None else f"{a['distance_m']:.3f}"
    lines.append(f"{'average':<26}{'':>16}{_pct(a['precision']):>7}{_pct(a['recall']):>7}{_pct(a['f1']):>7}{d:>9}")
    return "\n".join(lines)
