"""Merge service: MergeInput (a frame's face label maps) -> EquirectMask."""
from __future__ import annotations

import numpy as np

from firebim.v1 import stages_pb2

from firebim.runtime.classes import CLASS_NAMES
from firebim.runtime.codec import decode_png, encode_png
from firebim.runtime.stage import StageContext, StageInputError, StageSpec
from firebim.split.stage import Layout

from .stage import FaceLabels, merge_label_maps


def run(msg: stages_pb2.MergeInput, ctx: StageContext) -> stages_pb2.EquirectMask:
    layout = Layout.from_proto(msg.params)
    w, h = msg.frame.width_px, msg.frame.height_px
    n_faces = len(layout.pitches_deg) * layout.nb_splits
    if len(msg.face_label_maps) != n_faces:
        raise StageInputError(f"{msg.frame.name}: {len(msg.face_label_maps)} face label maps, expected {n_faces}")
    maps, scores = [], {}
    for fm in msg.face_label_maps:
        name = f"{msg.frame.name} face {fm.face_index}"
        lab = decode_png(fm.label_map_png, name)
        inst = decode_png(fm.instance_map_png, name)
        if lab.shape != (layout.face_res_px, layout.face_res_px):
            raise StageInputError(f"{name}: label map {lab.shape} does not match the face size {layout.face_res_px}")
        maps.append(FaceLabels(fm.face_index, lab.astype(np.uint8), inst.astype(np.uint16)))
        for d in fm.detections:
            scores[(fm.face_index, d.instance_id)] = d
    merged = merge_label_maps(maps, w, h, layout)
    out = stages_pb2.EquirectMask(frame_name=msg.frame.name, width_px=w, height_px=h,
                                  class_map_png=encode_png(merged.classes),
                                  instance_map_png=encode_png(merged.instances))
    for k, src in enumerate(merged.sources):
        label = int(merged.instance_class[k + 1])
        dets = [scores[s] for s in src if s in scores]
        x0, y0, x1, y1 = (float(v) for v in merged.boxes[k])
        out.detections.add(instance_id=k + 1, class_name=CLASS_NAMES[label - 1],
                           score=max((d.score for d in dets), default=0.0), area_px=int(merged.areas[k]),
                           x0_px=x0, y0_px=y0, x1_px=x1, y1_px=y1)
    return out


SPEC = StageSpec("merge", stages_pb2.MergeInput, stages_pb2.EquirectMask, run)
