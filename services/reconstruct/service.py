"""Reconstruct service: ReconstructInput (a survey's frames) -> Reconstruction (poses, point chunks)."""
from __future__ import annotations

import hashlib
import pathlib

from firebim.v1 import stages_pb2

from firebim.runtime.codec import matrix_to_proto, points_to_chunks
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import ReconstructionError, ReconstructParams, Result, reconstruct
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


def run(msg: stages_pb2.ReconstructInput, ctx: StageContext) -> stages_pb2.Reconstruction:
    params = build(ReconstructParams, dict(ctx.params.get("reconstruct", {})), "stage.reconstruct")
    # Keyed by the frames' content: a survey redelivered to a restarted worker, or the same frames
    # submitted again, resume from the cached features and matches.
    work = pathlib.Path(ctx.work_dir) / frames_digest([(f.name, f.image.sha256) for f in msg.frames])
    frames_dir = work / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in msg.frames:
        p = frames_dir / f.name
        if not p.exists() or p.stat().st_size != f.image.size_bytes:
            p.write_bytes(ctx.store.get(f.image))
        paths.append(p)
    try:
        res = reconstruct(frames_dir, work / "sfm", msg.camera_height_m or DEFAULT_CAMERA_HEIGHT_M, params,
                          ctx.progress, paths)
    except ReconstructionError as exc:
        raise StageInputError(str(exc)) from None
    ctx.log.info("reconstructed %s: %d/%d frames, %d points, %s", msg.survey_id,
                 res.stats["frames_registered"], len(paths), len(res.xyz), res.stats["mode"])
    return to_proto(res, ctx.store)


SPEC = StageSpec("reconstruct", stages_pb2.ReconstructInput, stages_pb2.Reconstruction, run, task_timeout_s=SURVEY_TASK_S)
