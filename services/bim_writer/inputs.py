"""The bim-writer's task: the located assets, the poses and points they were located with, the frames, the
accepted alignment and the models that labelled the faces; one per survey, once the assets are located and the
alignment accepted (the coordinator's DAG; pure)."""
from __future__ import annotations

from collections.abc import Iterable

from firebim.v1 import stages_pb2, survey_pb2

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def input(request: survey_pb2.SurveyRequest, inventory: stages_pb2.AssetInventory,
          located: stages_pb2.LocaliseInput, ingest: stages_pb2.IngestOutput, alignment: stages_pb2.AlignResult,
          models: Iterable[stages_pb2.ModelIdentity]) -> stages_pb2.BimInput:
    o = request.options
    return stages_pb2.BimInput(models=list(models), survey_id=request.survey_id, ifc=request.ifc, inventory=inventory,
                               poses=located.reconstruction.poses, control_frames_csv=o.control_frames_csv,
                               camera_height_m=o.camera_height_m or DEFAULT_CAMERA_HEIGHT_M,
                               point_chunks=located.reconstruction.point_chunks, frames=ingest.frames,
                               alignment=alignment)


def models_of(face_maps: Iterable[stages_pb2.FaceLabelMap]) -> list[stages_pb2.ModelIdentity]:
    """The distinct models (by sha256, and their verifier's) that labelled the faces, in first-seen order."""
    models: dict[tuple[str, str], stages_pb2.ModelIdentity] = {}
    for m in face_maps:
        if m.model.sha256:
            models.setdefault((m.model.sha256, m.model.verifier_sha256), m.model)
    return list(models.values())
