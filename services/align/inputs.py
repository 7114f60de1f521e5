"""The align stage's task, built from the reconstruction and what the survey says about where it was (control
frames, storey, spaces): one per survey and set of control frames (the coordinator's DAG; pure)."""
from __future__ import annotations

from firebim.v1 import stages_pb2, survey_pb2

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def input(request: survey_pb2.SurveyRequest, reconstruction: stages_pb2.Reconstruction) -> stages_pb2.AlignInput:
    o = request.options
    return stages_pb2.AlignInput(survey_id=request.survey_id, ifc=request.ifc, poses=reconstruction.poses,
                                 point_chunks=reconstruction.point_chunks, control_frames_csv=o.control_frames_csv,
                                 camera_height_m=o.camera_height_m or DEFAULT_CAMERA_HEIGHT_M, storey=o.storey,
                                 spaces=o.spaces)
