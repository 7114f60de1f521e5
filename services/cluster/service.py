"""Cluster service: LocaliseInput (labelled reconstruction + masks) -> AssetInventory."""
from __future__ import annotations

from firebim.v1 import stages_pb2

from services.project.service import frame_views, load_masks, load_points
from services.runtime.config import build
from services.runtime.stage import StageContext, StageInputError, StageSpec

from .stage import ClusterParams, cluster_instances


def run(msg: stages_pb2.LocaliseInput, ctx: StageContext) -> stages_pb2.AssetInventory:
    params = build(ClusterParams, dict(ctx.params.get("cluster", {})), "stage.cluster")
    xyz, _rgb, _track, labels = load_points(msg.reconstruction, ctx.store)
    if labels is None:
        raise StageInputError(f"survey {msg.survey_id}: the point cloud carries no labels (run project first)")
    views = frame_views(msg.reconstruction, load_masks(msg.masks, ctx.store))
    inst = cluster_instances(xyz, labels, None, views, params)
    out = stages_pb2.AssetInventory(survey_id=msg.survey_id)
    for i, a in enumerate(inst):
        out.assets.add(id=f"{msg.survey_id}-{i:04d}", class_name=a.class_name, position_m=a.centroid_m.tolist(),
                       extent_m=a.extent_m.tolist(), support=a.points, frames=a.frames, confidence=a.confidence,
                       method="projection")
    return out


SPEC = StageSpec("cluster", stages_pb2.LocaliseInput, stages_pb2.AssetInventory, run)
