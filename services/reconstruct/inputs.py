"""The reconstruct stage's tasks, built from upstream messages (the coordinator's DAG; pure).

With per-frame tasks (the default, `stage.reconstruct.per_frame_tasks`): "features" tasks of a few frames each
(`frames_per_part`), then "matches" tasks, each the pairs of several frames with their sequential partners
(`match_frames_per_part`; once every frame's features are in), then the survey's mapping from those parts (once
every match part is in); any reconstruct worker takes any of them. A few frames per task, not one: COLMAP's
threads share the frames of one extraction and the pairs of one matching run, so a worker with several cores keeps
them busy. Without per-frame tasks: one task per survey that does it all.
"""
from __future__ import annotations

from firebim.v1 import stages_pb2, survey_pb2

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

# ReconstructParams' defaults that the coordinator needs to build the tasks (written here once: stage.py uses them)
PER_FRAME_TASKS = True
DEFAULT_OVERLAP = 6
FRAMES_PER_PART = 4
# A match task loads the features of every frame its pairs touch, and each loaded frame costs it ~0.17 CPU s beside
# ~0.14 s a pair (session 30; likely COLMAP's matcher indexing each frame's descriptors, not proven), so a frame
# whose partners fall in several tasks is paid for in each: larger match tasks share those loads (case-two's 1,321
# pairs at overlap 10, one core: 4 frames a task, 1,126 frames loaded, 367 CPU s; 16, 745 loaded, 304 s; 32, 564,
# 230 s; session 31). 16 leaves a 200-frame survey 13 match tasks to share out (at overlap 6, 543 frames loaded).
MATCH_FRAMES_PER_PART = 16
# The revisit pass's pairs, matched by "matches" tasks of their own after a "mapping" task has made the first
# mapping and chosen them, this many pairs a task; 0 (the default): chosen and matched inside the one mapping task.
# Built and tested in session 32, not the default: measured alone it moves the revisit matching out of the serial
# mapping (case-two's cached first mapping, one core: the revisit pass 57-63 CPU s matched in the task, the closure
# from given match parts 23-27 s, the 175 pairs as two match parts 42 s), but in the scale-out bench the closure
# took 43-59 s there, and the bench's mapping phase came out 128-150 s with one worker against 84 s for the one
# mapping task in the same run (`tools/bench_sfm_workers.py case-two --set revisit_pairs_per_part=96`), so it
# does not pay yet; 96 (about a match task's pairs; case-two's 177 make 2 tasks) turns it on.
REVISIT_PAIRS_PER_PART = 0
# and the stage's defaults that decide whether the mapping can be cut so (ReconstructParams)
REVISIT_RADIUS_STEPS = 12.0
MAPPER = "global"
POINTS_AFTER_MAPPING = True


def sequential_partners(names: list[str], index: int, overlap: int, quadratic: bool = True) -> list[str]:
    """The frames COLMAP's sequential matching pairs frame `names[index]` with, ahead of it in `names` (name
    order, as COLMAP sorts them): with `quadratic` (COLMAP's default, SequentialPairingOptions.quadratic_overlap)
    the frames 2^k ahead for k < overlap (1, 2, 4, ... 32 for overlap 6), without it the next `overlap`
    (tests/test_reconstruct.py holds this to pycolmap.SequentialPairGenerator)."""
    ahead = [1 << k for k in range(overlap)] if quadratic else list(range(1, overlap + 1))
    return [names[index + d] for d in ahead if index + d < len(names)]


def input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput) -> stages_pb2.ReconstructInput:
    """The survey's reconstruction in one task."""
    return stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=ingest.frames,
                                       camera_height_m=request.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M)


def _chunks(items: list, n: int) -> list[list]:
    n = max(1, int(n))
    return [items[k:k + n] for k in range(0, len(items), n)]


def feature_inputs(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
                   frames_per_part: int = FRAMES_PER_PART) -> list[stages_pb2.ReconstructInput]:
    """One task per `frames_per_part` frames (name order): their features."""
    frames = sorted(ingest.frames, key=lambda f: f.name)
    return [stages_pb2.ReconstructInput(survey_id=request.survey_id, frames=chunk, part="features")
            for chunk in _chunks(frames, frames_per_part)]


def _pair_input(request: survey_pb2.SurveyRequest, frames: dict[str, stages_pb2.Frame],
                features: dict[str, stages_pb2.SfmPart], pairs: list[tuple[str, str]]) -> stages_pb2.ReconstructInput:
    """A "matches" task: `pairs`, with every frame of them and its features."""
    involved = sorted({n for pair in pairs for n in pair})
    return stages_pb2.ReconstructInput(
        survey_id=request.survey_id, frames=[frames[n] for n in involved], part="matches",
        features=[features[n] for n in involved], pairs=[stages_pb2.FramePair(first=a, second=b) for a, b in pairs])


def match_inputs(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
                 features: list[stages_pb2.SfmPart], overlap: int = DEFAULT_OVERLAP,
                 frames_per_part: int = MATCH_FRAMES_PER_PART) -> list[stages_pb2.ReconstructInput]:
    """One task per `frames_per_part` frames that have partners: the pairs of those frames with their partners,
    every frame of them, and their features. A frame whose features are missing (its extraction failed) is in no
    pair (the mapping reports it unregistered)."""
    by_name = {p.frame: p for p in features if p.blob.sha256}
    frames = {f.name: f for f in ingest.frames if f.name in by_name}
    names = sorted(frames)
    partners = {n: sequential_partners(names, i, overlap) for i, n in enumerate(names)}
    return [_pair_input(request, frames, by_name, [(n, m) for n in chunk for m in partners[n]])
            for chunk in _chunks([n for n in names if partners[n]], frames_per_part)]


def revisits_as_tasks(settings: dict) -> bool:
    """Whether a survey's mapping is cut in two around its revisit matching ("mapping" task, "matches" tasks of
    the revisit pairs, the mapping that closes the loop), by its `stage.reconstruct` settings (`settings`; the
    stage's defaults where unset): with per-frame tasks, the revisit pass on, a first mapping of poses alone (the
    global mapper, points_after_mapping: its models travel without points) and revisit_pairs_per_part > 0."""
    get = settings.get
    return (bool(get("per_frame_tasks", PER_FRAME_TASKS)) and float(get("revisit_radius_steps", REVISIT_RADIUS_STEPS)) > 0
            and get("mapper", MAPPER) == "global" and bool(get("points_after_mapping", POINTS_AFTER_MAPPING))
            and int(get("revisit_pairs_per_part", REVISIT_PAIRS_PER_PART)) > 0)


def mapping_input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
                  features: list[stages_pb2.SfmPart], matches: list[stages_pb2.SfmPart]) -> stages_pb2.ReconstructInput:
    """The survey's first mapping ("mapping": it chooses the revisit pairs), from every frame's parts."""
    msg = map_input(request, ingest, features, matches)
    msg.part = "mapping"
    return msg


def revisit_inputs(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
                   features: list[stages_pb2.SfmPart], pairs: list[tuple[str, str]],
                   pairs_per_part: int = REVISIT_PAIRS_PER_PART) -> list[stages_pb2.ReconstructInput]:
    """The revisit pairs a "mapping" task chose, as "matches" tasks of at most `pairs_per_part` pairs each (as
    even as can be, in walk order, so that a task's frames are a few stretches of the walk): each with every
    frame of its pairs and their features. A pair with a frame that has no features is left out."""
    by_name = {p.frame: p for p in features if p.blob.sha256}
    frames = {f.name: f for f in ingest.frames if f.name in by_name}
    pairs = [(a, b) for a, b in pairs if a in frames and b in frames]
    if not pairs:
        return []
    n = -(-len(pairs) // max(1, int(pairs_per_part)))
    cuts = [round(k * len(pairs) / n) for k in range(n + 1)]
    return [_pair_input(request, frames, by_name, pairs[cuts[k]:cuts[k + 1]]) for k in range(n)]


def map_input(request: survey_pb2.SurveyRequest, ingest: stages_pb2.IngestOutput,
              features: list[stages_pb2.SfmPart], matches: list[stages_pb2.SfmPart],
              first: stages_pb2.Reconstruction | None = None,
              revisit_matches: list[stages_pb2.SfmPart] = ()) -> stages_pb2.ReconstructInput:
    """The survey's mapping, from every frame's parts; after a "mapping" task, from its result `first` (the first
    mapping and the revisit pairs it chose) and the revisit pairs' match parts."""
    msg = input(request, ingest)
    msg.features.extend(sorted(features, key=lambda p: p.frame))
    msg.matches.extend(sorted(matches, key=lambda p: p.frame))
    if first is not None:
        msg.first_mapping.CopyFrom(first.first_mapping)
        msg.revisit_pairs.extend(first.revisit_pairs)
        msg.revisit_matches.extend(sorted(revisit_matches, key=lambda p: p.frame))
    return msg
