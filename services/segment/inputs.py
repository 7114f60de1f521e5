"""The segment stage's tasks, built from one frame's split output: one per face (the coordinator's DAG; pure)."""
from __future__ import annotations

from firebim.v1 import stages_pb2


def inputs(survey_id: str, split: stages_pb2.SplitOutput) -> list[stages_pb2.SegmentInput]:
    return [stages_pb2.SegmentInput(survey_id=survey_id, face=face) for face in split.faces]
