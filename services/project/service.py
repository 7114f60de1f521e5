"""Project service: LocaliseInput -> Reconstruction whose point chunks carry labels."""
from __future__ import annotations

import numpy as np

from firebim.v1 import stages_pb2

from firebim.runtime.codec import decode_png, load_point_chunks, points_to_chunks, proto_to_matrix
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import FrameView, ProjectParams, project_labels


def load_points(recon: stages_pb2.Reconstruction, store):
    return load_point_chunks(recon.point_chunks, store)


def load_masks(refs, store) -> dict[str, stages_pb2.EquirectMask]:
    out = {}
    for ref in refs:
        m = stages_pb2.EquirectMask()
        m.ParseFromString(store.get(ref))
        out[m.frame_name] = m
    return out


def frame_views(recon: stages_pb2.Reconstruction, masks: dict[str, stages_pb2.EquirectMask]) -> list[FrameView]:
    views = []
    for pose in recon.poses:
        if pose.registered and pose.name in masks:
            cm = decode_png(masks[pose.name].class_map_png, f"mask of {pose.name}")
            views.append(FrameView(pose.name, proto_to_matrix(pose.world_from_camera), cm))
    return views


def run(msg: stages_pb2.LocaliseInput, ctx: StageContext) -> stages_pb2.Reconstruction:
    params = build(ProjectParams, dict(ctx.params.get("project", {})), "stage.project")
    xyz, rgb, track, _ = load_points(msg.reconstruction, ctx.store)
    views = frame_views(msg.reconstruction, load_masks(msg.masks, ctx.store))
    if not views:
        raise StageInputError(f"survey {msg.survey_id}: no registered frame has a mask")
    labels, _votes = project_labels(xyz, views, params)
    out = stages_pb2.Reconstruction()
    out.CopyFrom(msg.reconstruction)
    del out.point_chunks[:]
    for chunk in points_to_chunks(xyz, rgb, track, labels.astype(np.int32)):
        out.point_chunks.append(ctx.store.put(chunk.SerializeToString(), "application/x-protobuf",
                                              f"labelled-{chunk.chunk_index}"))
    return out


SPEC = StageSpec("project", stages_pb2.LocaliseInput, stages_pb2.Reconstruction, run, task_timeout_s=SURVEY_TASK_S)
