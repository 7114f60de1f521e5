"""The reconstruct stage's task, built from ingest's output: one per survey (the coordinator's DAG; pure)."""
from __future__ import annotations

from firebim.v1 import stages_pb2, survey_pb2

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput) -> stages_pb2.ReconstructInput:
    return stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=ingest.frames,
                                       camera_height_m=request.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M)
