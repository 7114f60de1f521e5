"""A segment stage that answers with the benchmark world's ground truth (perfect recognition).

    FIREBIM_ORACLE_INDEX=index.json firebim serve segment --handler firebim.world.oracle_segment:SPEC

For tests and measurements of everything downstream of recognition on the bus (merge, SfM,
localisation, alignment, re-enrichment, portfolio history) without the model's errors. The index maps
each frame name the survey will carry to its rendered instance map and gt.json:
{"frame_0000.jpg": ["/scene/instances/frame_0000.png", "/scene/gt.json"], ...} (see `write_index`).
Each face gets the instance map resampled with the split stage's own face geometry (nearest
neighbour), the same label/instance/detection output the model's segment stage gives, and the same
nadir exclusion cone. Never part of a deployment: the production segment stage is services/segment.
"""
from __future__ import annotations

import functools
import json
import os
import pathlib

import cv2
import numpy as np

from firebim.v1 import stages_pb2

from firebim.runtime.classes import CLASS_NAMES
from firebim.runtime.stage import StageContext, StageInputError, StageSpec
from firebim.segment.service import face_label_map
from firebim.segment.stage import Detection, FaceResult, SegmentParams, nadir_cone_mask
from firebim.split.stage import FaceSpec, forward_maps

from .render import SURVEYOR_ID


def write_index(path: str | pathlib.Path, surveys: list[tuple[str | pathlib.Path, str]]) -> None:
    """Index (survey folder, frame-name prefix) pairs: frame `prefix + name` -> (instances png, gt.json)."""
    idx = {}
    for d, prefix in surveys:
        d = pathlib.Path(d)
        for p in sorted((d / "instances").glob("*.png")):
            idx[prefix + p.stem + ".jpg"] = [str(p), str(d / "gt.json")]
    pathlib.Path(path).write_text(json.dumps(idx))


@functools.lru_cache(maxsize=1)
def _index(path: str) -> dict:
    return json.loads(pathlib.Path(path).read_text())


@functools.lru_cache(maxsize=16)
def _labels(gt_path: str) -> dict:
    gt = json.loads(pathlib.Path(gt_path).read_text())
    return {a["instance_id"]: a["class"] for a in gt["assets"]}


@functools.lru_cache(maxsize=64)
def _instances(png: str) -> np.ndarray:
    inst = cv2.imread(png, cv2.IMREAD_UNCHANGED)
    return np.where(inst == SURVEYOR_ID, 0, inst).astype(np.uint16)


def oracle_face(frame_name: str, face: stages_pb2.Face, min_px: int = 6, nadir_cone_deg: float | None = None) -> FaceResult:
    path = os.environ.get("FIREBIM_ORACLE_INDEX", "")
    if not path:
        raise StageInputError("oracle segment: FIREBIM_ORACLE_INDEX is not set")
    entry = _index(path).get(frame_name)
    if entry is None:
        raise StageInputError(f"oracle segment: frame {frame_name} is not in {path}")
    pano = _instances(entry[0])
    labels = _labels(entry[1])
    h, w = pano.shape
    spec = FaceSpec(face.face_index, face.pitch_deg, face.yaw_deg, face.res_px, face.fov_deg or 90.0)
    mx, my = forward_maps(w, h, spec)
    inst = cv2.remap(pano, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP)
    cone = SegmentParams().nadir_cone_deg if nadir_cone_deg is None else nadir_cone_deg
    if cone > 0:
        inst[nadir_cone_mask(face.res_px, spec.fov_deg, spec.pitch_deg, spec.yaw_deg, cone)] = 0
    label = np.zeros(inst.shape, np.uint8)
    out = np.zeros(inst.shape, np.uint16)
    dets = []
    for iid in np.unique(inst):
        cls = labels.get(int(iid))
        m = inst == iid
        if cls is None or m.sum() < min_px:
            continue
        ys, xs = np.nonzero(m)
        dets.append(Detection(cls, 1.0, np.array([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1], np.float32), m))
        label[m] = CLASS_NAMES.index(cls) + 1
        out[m] = len(dets)
    return FaceResult(label, out, dets, dets, 0)


def run(msg: stages_pb2.SegmentInput, ctx: StageContext) -> stages_pb2.FaceLabelMap:
    res = oracle_face(msg.face.frame_name, msg.face)
    return face_label_map(msg.face, res, msg.face.frame_name)


SPEC = StageSpec("segment", stages_pb2.SegmentInput, stages_pb2.FaceLabelMap, run)
