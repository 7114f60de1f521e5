"""Cluster service: LocaliseInput (labelled reconstruction + masks) -> AssetInventory.

The localiser is chosen by `stage.cluster.localiser`: "triangulation" (default:
measured best, see docs/results.md), "projection" (the paper's labelled points + DBSCAN)
or "both" (triangulated assets, plus projected ones with no triangulated asset
of their class within `merge_m`). With `arbitrate` (default) the project stage's
point labels decide the class where triangulation found two at one place
(`triangulate.arbitrate`). Every asset records the method that placed it.
"""
from __future__ import annotations

import dataclasses
import logging

import numpy as np

from firebim.v1 import stages_pb2

from firebim.project.service import load_masks, load_points
from firebim.project.stage import FrameView
from firebim.runtime.classes import CLASS_NAMES
from firebim.runtime.codec import decode_png, proto_to_matrix
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import ClusterParams, cluster_instances
from .triangulate import TriangulationParams, arbitrate, instance_rays, triangulate


log = logging.getLogger(__name__)


@dataclasses.dataclass
class LocaliseParams:
    # "triangulation", "projection" or "both".
    localiser: str = "triangulation"
    # In "both": a projected asset within this distance of a triangulated one of its class is a duplicate.
    merge_m: float = 0.5
    # Drop a triangulated asset where the labelled points on its body mostly carry another class
    # (body: half the class's typical size, at least `arbitrate_min_m`).
    arbitrate: bool = True
    arbitrate_min_m: float = 0.0
    dbscan: dict = dataclasses.field(default_factory=dict)
    triangulation: dict = dataclasses.field(default_factory=dict)


def localise(msg: stages_pb2.LocaliseInput, store, params: dict):
    p = build(LocaliseParams, dict(params.get("cluster", {})), "stage.cluster")
    if p.localiser not in ("triangulation", "projection", "both"):
        raise StageInputError(f"stage.cluster.localiser {p.localiser!r}: one of triangulation, projection, both")
    masks = load_masks(msg.masks, store)
    views, rays = [], []
    for pose in msg.reconstruction.poses:
        if not (pose.registered and pose.name in masks):
            continue
        m = masks[pose.name]
        T = proto_to_matrix(pose.world_from_camera)
        cm = decode_png(m.class_map_png, f"mask of {pose.name}")
        views.append(FrameView(pose.name, T, cm))
        if p.localiser != "projection":
            im = decode_png(m.instance_map_png, f"instances of {pose.name}")
            labels = {d.instance_id: CLASS_NAMES.index(d.class_name) + 1 for d in m.detections}
            rays += instance_rays(pose.name, T, im, labels)
    if not views:
        raise StageInputError(f"survey {msg.survey_id}: no registered frame has a mask")
    found: list[tuple[str, object]] = []
    xyz = labels = None
    if p.localiser != "triangulation" or p.arbitrate:
        xyz, _rgb, _track, labels = load_points(msg.reconstruction, store)
        if labels is None:
            raise StageInputError(f"survey {msg.survey_id}: the point cloud carries no labels (run project first)")
    if p.localiser != "projection":
        tparams = build(TriangulationParams, p.triangulation, "stage.cluster.triangulation")
        tri = triangulate(rays, views, tparams)
        if p.arbitrate:
            tri, dropped = arbitrate(tri, xyz, labels, p.arbitrate_min_m)
            if dropped:
                log.info("survey %s: %d triangulated asset(s) dropped where the point labels vote for another "
                         "class: %s", msg.survey_id, len(dropped), ", ".join(sorted(a.class_name for a in dropped)))
        found += [("triangulation", a) for a in tri]
    if p.localiser != "triangulation":
        cparams = build(ClusterParams, p.dbscan, "stage.cluster.dbscan")
        for a in cluster_instances(xyz, labels, None, views, cparams):
            dup = any(m == "triangulation" and b.class_name == a.class_name and
                      np.linalg.norm(b.centroid_m - a.centroid_m) < p.merge_m for m, b in found)
            if not dup:
                found.append(("projection", a))
    return found


def run(msg: stages_pb2.LocaliseInput, ctx: StageContext) -> stages_pb2.AssetInventory:
    found = localise(msg, ctx.store, ctx.params)
    out = stages_pb2.AssetInventory(survey_id=msg.survey_id)
    order = sorted(found, key=lambda ma: (CLASS_NAMES.index(ma[1].class_name), *np.round(ma[1].centroid_m, 3)))
    for i, (method, a) in enumerate(order):
        out.assets.add(id=f"{msg.survey_id}-{i:04d}", class_name=a.class_name, position_m=a.centroid_m.tolist(),
                       extent_m=np.asarray(a.extent_m).tolist(), support=int(a.points), frames=a.frames,
                       confidence=float(a.confidence), method=method,
                       rays=a.rays.ravel().tolist() if a.rays is not None else [])
    return out


SPEC = StageSpec("cluster", stages_pb2.LocaliseInput, stages_pb2.AssetInventory, run, task_timeout_s=SURVEY_TASK_S)
