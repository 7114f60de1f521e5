"""The reconstruct stage's tasks, built from upstream messages (the coordinator's DAG; pure).

With per-frame tasks (the default, `stage.reconstruct.per_frame_tasks`): one "features" task per frame, then one
"matches" task per frame that has sequential partners (once every frame's features are in), then the survey's
mapping from those parts (once every match part is in); any reconstruct worker takes any of them. Without: one
task per survey that does it all.
"""
from __future__ import annotations

from firebim.v1 import stages_pb2, survey_pb2

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

# ReconstructParams' defaults that the coordinator needs to build the tasks (written here once: stage.py uses them)
PER_FRAME_TASKS = True
DEFAULT_OVERLAP = 10


def sequential_partners(names: list[str], index: int, overlap: int, quadratic: bool = True) -> list[str]:
    """The frames COLMAP's sequential matching pairs frame `names[index]` with, ahead of it in `names` (name
    order, as COLMAP sorts them): with `quadratic` (COLMAP's default, SequentialPairingOptions.quadratic_overlap)
    the frames 2^k ahead for k < overlap (1, 2, 4, ... 512 for overlap 10), without it the next `overlap`
    (tests/test_reconstruct_parts.py holds this to pycolmap.SequentialPairGenerator)."""
    ahead = [1 << k for k in range(overlap)] if quadratic else list(range(1, overlap + 1))
    return [names[index + d] for d in ahead if index + d < len(names)]


def input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput) -> stages_pb2.ReconstructInput:
    """The survey's reconstruction in one task."""
    return stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=ingest.frames,
                                       camera_height_m=request.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M)


def feature_inputs(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput
                   ) -> list[stages_pb2.ReconstructInput]:
    """One task per frame: its features."""
    return [stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=[f], part="features")
            for f in ingest.frames]


def match_inputs(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
                 features: list[stages_pb2.SfmPart], overlap: int) -> list[stages_pb2.ReconstructInput]:
    """One task per frame that has partners: the frame, its partners, and the features of all of them. A frame
    whose features are missing (its extraction failed) is left out of every window (the mapping reports it
    unregistered)."""
    by_name = {p.frame: p for p in features if p.blob.sha256}
    frames = sorted((f for f in ingest.frames if f.name in by_name), key=lambda f: f.name)
    names = [f.name for f in frames]
    out = []
    for i, f in enumerate(frames):
        partners = sequential_partners(names, i, overlap)
        if not partners:
            continue
        window = [f, *(frames[names.index(n)] for n in partners)]
        out.append(stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=window, part="matches",
                                               features=[by_name[w.name] for w in window]))
    return out


def map_input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
              features: list[stages_pb2.SfmPart], matches: list[stages_pb2.SfmPart]) -> stages_pb2.ReconstructInput:
    """The survey's mapping, from every frame's parts."""
    msg = input(request, ingest)
    msg.features.extend(sorted(features, key=lambda p: p.frame))
    msg.matches.extend(sorted(matches, key=lambda p: p.frame))
    return msg
