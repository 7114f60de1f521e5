"""Ground-truth masks of a benchmark-world survey (perfect recognition), to measure the localisers alone."""
from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np

from firebim.runtime.classes import CLASS_NAMES

from .render import SURVEYOR_ID


def gt_masks(survey_dir: str | pathlib.Path, min_px: int = 6) -> dict[str, tuple[np.ndarray, np.ndarray, dict]]:
    """Per frame: (class map uint8, instance map uint16, {instance id: label})."""
    d = pathlib.Path(survey_dir)
    gt = json.loads((d / "gt.json").read_text())
    label_of = {a["instance_id"]: CLASS_NAMES.index(a["class"]) + 1 for a in gt["assets"]}
    lut = np.zeros(65536, np.uint8)
    for iid, lab in label_of.items():
        lut[iid] = lab
    out = {}
    for p in sorted((d / "instances").glob("*.png")):
        inst = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        inst = np.where(inst == SURVEYOR_ID, 0, inst).astype(np.uint16)
        counts = np.bincount(inst.ravel(), minlength=1)
        small = np.flatnonzero((counts > 0) & (counts < min_px))
        if len(small):
            inst[np.isin(inst, small)] = 0
        out[p.stem + ".jpg"] = (lut[inst], inst, label_of)
    return out
