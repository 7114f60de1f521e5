"""Reconstruct service: ReconstructInput (a survey's frames) -> Reconstruction (poses, point chunks)."""
from __future__ import annotations

import hashlib
import os
import pathlib

from firebim.v1 import stages_pb2

from firebim.runtime.codec import matrix_to_proto, points_to_chunks
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import ReconstructionError, ReconstructParams, Result, reconstruct, sfm_settings
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def to_proto(res: Result, store) -> stages_pb2.Reconstruction:
    out = stages_pb2.Reconstruction()
    seen = res.stats.get("frame_points", {})
    notes = {**{s["name"]: s["reason"] for s in res.stats.get("skipped", [])}, **res.stats.get("weak_frames", {})}
    for f in res.frames:
        fp = out.poses.add(name=f.name, registered=f.registered, points_observed=int(seen.get(f.name, 0)) if
                           f.registered else 0, note=notes.get(f.name, "" if f.registered else "not registered by SfM"))
        matrix_to_proto(f.world_from_camera, fp.world_from_camera)
    for chunk in points_to_chunks(res.xyz, res.rgb, res.track_length):
        out.point_chunks.append(store.put(chunk.SerializeToString(), "application/x-protobuf",
                                          f"points-{chunk.chunk_index}"))
    s = res.stats
    out.stats.CopyFrom(stages_pb2.ReconstructionStats(
        frames_total=s.get("frames_total", len(res.frames)), frames_registered=s.get("frames_registered", 0),
        points=len(res.xyz), mean_reprojection_error_px=s.get("mean_reprojection_error_px", 0.0),
        extract_seconds=s.get("extract_seconds", 0.0), match_seconds=s.get("match_seconds", 0.0),
        map_seconds=s.get("map_seconds", 0.0), metric_scale=s.get("metric_scale", 1.0), mode=s.get("mode", "")))
    return out


def frames_digest(frames: list[tuple[str, str]]) -> str:
    """Cache key of a survey's frames: (name, content hash) in order. Names count: the cached
    reconstruction refers to frames by name, so the same images under other names are another key."""
    return hashlib.sha256("".join(f"{n}\0{sha}\n" for n, sha in frames).encode()).hexdigest()[:16]


def _fetch_frames(msg: stages_pb2.ReconstructInput, ctx: StageContext, folder: pathlib.Path) -> list[pathlib.Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in msg.frames:
        p = folder / f.name
        if not p.exists() or p.stat().st_size != f.image.size_bytes:
            p.write_bytes(ctx.store.get(f.image))
        paths.append(p)
    return paths


def _describe(kind: str, frame: str, blob: bytes) -> stages_pb2.SfmPart:
    from . import parts

    if kind == "features":
        return stages_pb2.SfmPart(kind=kind, frame=frame, count=parts.features_count(blob, frame),
                                  cpu_seconds=parts.cpu_seconds(blob))
    pairs = parts.matched_pairs(blob, frame)
    return stages_pb2.SfmPart(kind=kind, frame=frame, count=len(pairs), cpu_seconds=parts.cpu_seconds(blob),
                              verified=sum(1 for *_, inliers in pairs if inliers >= parts.MIN_VERIFIED))


def _part(msg: stages_pb2.ReconstructInput, ctx: StageContext, params: ReconstructParams) -> stages_pb2.Reconstruction:
    """A per-frame task: one frame's features, or one frame's matches with its partners (parts.py)."""
    if not msg.frames:
        raise StageInputError(f"{msg.survey_id}: a {msg.part} task without its frame")
    frame = msg.frames[0].name
    # A part is a function of its frames' content and the SfM settings: cached by those, so a survey submitted
    # again (or redelivered to a restarted worker) reuses it, as the one-task path reuses its database.
    key = hashlib.sha256("\0".join([msg.part, sfm_settings(params), *(f"{f.name}:{f.image.sha256}"
                                                                      for f in msg.frames)]).encode()).hexdigest()
    cached = pathlib.Path(ctx.work_dir) / "parts-cache" / f"{key[:32]}.npz"
    part = None
    if cached.exists():
        blob = cached.read_bytes()
        try:
            part = _describe(msg.part, frame, blob)
        except ReconstructionError as exc:   # a damaged cache file: computed again
            ctx.log.warning("cached SfM part %s unusable (%s): computing it again", cached, exc)
    if part is None:
        try:
            blob = _compute(msg, ctx, params, frame)
        except ReconstructionError as exc:
            if msg.part != "features":
                raise StageInputError(str(exc)) from None
            # one bad frame does not fail the survey: it has no features, so no pairs, and the mapping reports it
            # unregistered (as the one-task path skips it)
            ctx.log.warning("no features for %s of %s: %s", frame, msg.survey_id, exc)
            return stages_pb2.Reconstruction(part=stages_pb2.SfmPart(kind="features", frame=frame))
        part = _describe(msg.part, frame, blob)
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(blob)
        tmp.replace(cached)
    part.blob.CopyFrom(ctx.store.put(blob, "application/x-npz", f"sfm-{msg.part}-{frame}"))
    return stages_pb2.Reconstruction(part=part)


def _compute(msg: stages_pb2.ReconstructInput, ctx: StageContext, params: ReconstructParams, frame: str) -> bytes:
    from . import parts

    # the frames and scratch files of a survey's parts share one folder per worker, keyed by the survey
    work = pathlib.Path(ctx.work_dir) / "parts" / msg.survey_id
    paths = _fetch_frames(msg, ctx, work / "frames")
    if msg.part == "features":
        return parts.extract(paths[0], work / "scratch", params)
    have = {p.frame: p for p in msg.features if p.blob.sha256}
    missing = [f.name for f in msg.frames if f.name not in have]
    if missing:
        raise ReconstructionError(f"{msg.survey_id}: matches of {frame} without the features of {', '.join(missing)}")
    features = {f.name: ctx.store.get(have[f.name].blob) for f in msg.frames}
    return parts.match(frame, work / "frames", features, work / "scratch", params)


def run(msg: stages_pb2.ReconstructInput, ctx: StageContext) -> stages_pb2.Reconstruction:
    params = build(ReconstructParams, dict(ctx.params.get("reconstruct", {})), "stage.reconstruct")
    if msg.part in ("features", "matches"):
        return _part(msg, ctx, params)
    if msg.part:
        raise StageInputError(f"{msg.survey_id}: unknown reconstruct part {msg.part!r} (features, matches or none)")
    # Keyed by the frames' content: a survey redelivered to a restarted worker, or the same frames
    # submitted again, resume from the cached features and matches.
    work = pathlib.Path(ctx.work_dir) / frames_digest([(f.name, f.image.sha256) for f in msg.frames])
    paths = _fetch_frames(msg, ctx, work / "frames")
    given = None
    if msg.features:
        given = ({p.frame: ctx.store.get(p.blob) for p in msg.features if p.blob.sha256},
                 [ctx.store.get(p.blob) for p in msg.matches if p.blob.sha256])
    try:
        res = reconstruct(work / "frames", work / "sfm", msg.camera_height_m or DEFAULT_CAMERA_HEIGHT_M, params,
                          ctx.progress, paths, given)
    except ReconstructionError as exc:
        raise StageInputError(str(exc)) from None
    if msg.features:   # the per-frame tasks' time, where the one-task path reports its own
        res.stats["extract_seconds"] = sum(p.cpu_seconds for p in msg.features)
        res.stats["match_seconds"] = sum(p.cpu_seconds for p in msg.matches)
    ctx.log.info("reconstructed %s: %d/%d frames, %d points, %s%s", msg.survey_id,
                 res.stats["frames_registered"], len(paths), len(res.xyz), res.stats["mode"],
                 f" (from {len(msg.features)} feature and {len(msg.matches)} match parts)" if msg.features else "")
    return to_proto(res, ctx.store)


SPEC = StageSpec("reconstruct", stages_pb2.ReconstructInput, stages_pb2.Reconstruction, run, task_timeout_s=SURVEY_TASK_S)
