"""The split stage's tasks, built from ingest's output: one per frame (the coordinator's DAG calls this; pure)."""
from __future__ import annotations

from firebim.v1 import stages_pb2


def inputs(survey_id: str, ingest: stages_pb2.IngestOutput, params: stages_pb2.SplitParams
           ) -> list[stages_pb2.SplitInput]:
    return [stages_pb2.SplitInput(survey_id=survey_id, frame=f, params=params) for f in ingest.frames]
