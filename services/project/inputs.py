"""The project stage's task: every frame's merged mask (as blobs) and the reconstruction, once both are done; one
per survey (the coordinator's DAG; pure)."""
from __future__ import annotations

from collections.abc import Iterable

from firebim.v1 import common_pb2, stages_pb2


def input(survey_id: str, reconstruction: stages_pb2.Reconstruction, masks: Iterable[common_pb2.BlobRef]
          ) -> stages_pb2.LocaliseInput:
    return stages_pb2.LocaliseInput(survey_id=survey_id, reconstruction=reconstruction, masks=list(masks))
