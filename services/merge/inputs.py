"""The merge stage's task for one frame, once every face of it is segmented (the coordinator's DAG; pure)."""
from __future__ import annotations

from collections.abc import Iterable

from firebim.v1 import stages_pb2


def input(survey_id: str, split: stages_pb2.SplitInput, face_maps: Iterable[stages_pb2.FaceLabelMap]
          ) -> stages_pb2.MergeInput:
    """The frame and the split layout it was cut with, and its faces' label maps in face order."""
    return stages_pb2.MergeInput(survey_id=survey_id, frame=split.frame, params=split.params,
                                 face_label_maps=sorted(face_maps, key=lambda m: m.face_index))
