"""Segment service: SegmentInput (one face) -> FaceLabelMap. The model loads once per process."""
from __future__ import annotations

import dataclasses
import functools
import json
import pathlib

from firebim.v1 import stages_pb2

from firebim import resources
from firebim.runtime.codec import decode_image, encode_png
from firebim.runtime.config import build
from firebim.runtime.stage import StageContext, StageSpec

from .stage import SegmentModel, SegmentParams, segment_face

DEFAULT_MODEL = str(resources.default_model())


@functools.lru_cache(maxsize=2)
def _model(path: str, person_path: str, params_json: str):
    params = build(SegmentParams, json.loads(params_json), "stage.segment")
    # the person model only blocks asset pixels: no verifier for it
    person = SegmentModel(person_path, dataclasses.replace(params, verifier="")) if person_path else None
    return SegmentModel(path, params), person


def load(params: dict):
    """The (model, person model) of a config's `stage.segment` section, loaded once."""
    p = dict(params.get("segment", {}))
    path = p.pop("model", DEFAULT_MODEL)
    person = p.pop("person_model", "")
    return _model(path, person, json.dumps(p, sort_keys=True))


def identity(model: SegmentModel) -> stages_pb2.ModelIdentity:
    out = stages_pb2.ModelIdentity(name=pathlib.Path(model.path).name, sha256=model.sha256,
                                   class_names=[model.names[i] for i in sorted(model.names)])
    if getattr(model, "verifier", None) is not None:
        out.verifier_name, out.verifier_sha256 = pathlib.Path(model.verifier.path).name, model.verifier.sha256
    return out


def face_label_map(face: stages_pb2.Face, res, frame_name: str, model: SegmentModel | None = None
                   ) -> stages_pb2.FaceLabelMap:
    out = stages_pb2.FaceLabelMap(frame_name=frame_name, face_index=face.face_index, res_px=face.res_px,
                                  label_map_png=encode_png(res.label_map), instance_map_png=encode_png(res.instance_map),
                                  suppressed_px=res.suppressed_px)
    if model is not None:
        out.model.CopyFrom(identity(model))
    for i, d in enumerate(res.detections):
        out.detections.add(instance_id=i + 1, class_name=d.class_name, score=d.score, x0_px=float(d.box[0]),
                           y0_px=float(d.box[1]), x1_px=float(d.box[2]), y1_px=float(d.box[3]),
                           area_px=int(d.mask.sum()))
    return out


def run(msg: stages_pb2.SegmentInput, ctx: StageContext) -> stages_pb2.FaceLabelMap:
    model, person = load(ctx.params)
    face = msg.face
    img = decode_image(face.jpeg, f"{face.frame_name} face {face.face_index}")
    res = segment_face(model, img, face.pitch_deg, face.yaw_deg, face.fov_deg or 90.0, person)
    return face_label_map(face, res, face.frame_name, model)


SPEC = StageSpec("segment", stages_pb2.SegmentInput, stages_pb2.FaceLabelMap, run)
