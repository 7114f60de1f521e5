"""Reconstruct service: ReconstructInput (a survey's frames) -> Reconstruction (poses, point chunks)."""
from __future__ import annotations

import hashlib
import os
import pathlib

from firebim.v1 import stages_pb2

from firebim.runtime.codec import matrix_to_proto, points_to_chunks
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec
from firebim.runtime import workdir

from .stage import ReconstructionError, ReconstructParams, Result, first_mapping, reconstruct, sfm_settings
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


def _fetch_frames(frames, ctx: StageContext, folder: pathlib.Path) -> list[pathlib.Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for f in frames:
        p = folder / f.name
        if not p.exists() or p.stat().st_size != f.image.size_bytes:
            p.write_bytes(ctx.store.get(f.image))
        paths.append(p)
    return paths


def _describe(kind: str, frame: str, blob: bytes) -> stages_pb2.SfmPart:
    from . import parts

    count, verified, cpu = parts.summary(blob, kind, f"{kind} of {frame}")
    return stages_pb2.SfmPart(kind=kind, frame=frame, count=count, verified=verified, cpu_seconds=cpu)


class _Cache:
    """SfM parts by their inputs' content and the SfM settings, in the worker's work folder: a survey submitted
    again (or redelivered to a restarted worker) reuses them, as the one-task path reuses its database. A damaged
    file is computed again."""

    def __init__(self, ctx: StageContext, params: ReconstructParams):
        self.dir = pathlib.Path(ctx.work_dir) / "parts-cache"
        self.settings = sfm_settings(params)
        self.log = ctx.log

    def _path(self, *key: str) -> pathlib.Path:
        return self.dir / (hashlib.sha256("\0".join([self.settings, *key]).encode()).hexdigest()[:32] + ".npz")

    def get(self, kind: str, frame: str, *key: str) -> tuple[bytes, stages_pb2.SfmPart] | None:
        path = self._path(kind, *key)
        if not path.exists():
            return None
        blob = path.read_bytes()
        os.utime(path)   # its last use, for the work folder's limit (workdir.trim)
        try:
            return blob, _describe(kind, frame, blob)
        except ReconstructionError as exc:
            self.log.warning("cached SfM part %s unusable (%s): computing it again", path, exc)
            return None

    def put(self, kind: str, blob: bytes, *key: str) -> None:
        path = self._path(kind, *key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(blob)
        tmp.replace(path)


def _part(msg: stages_pb2.ReconstructInput, ctx: StageContext, params: ReconstructParams,
          work: pathlib.Path) -> stages_pb2.Reconstruction:
    """A part task: the features of its frames, or the matches of its pairs (parts.py); `work`: the survey's
    folder for its parts' frames and scratch files."""
    from . import parts

    if not msg.frames:
        raise StageInputError(f"{msg.survey_id}: a {msg.part} task without frames")
    cache = _Cache(ctx, params)
    out = stages_pb2.Reconstruction()
    if msg.part == "features":
        done = {f.name: cache.get("features", f.name, f"{f.name}:{f.image.sha256}") for f in msg.frames}
        todo = [f for f in msg.frames if done[f.name] is None]
        if todo:
            paths = _fetch_frames(todo, ctx, work / "frames")
            blobs, problems = parts.extract(paths, work / "scratch", params)
            for f in todo:
                if f.name in blobs:
                    cache.put("features", blobs[f.name], f"{f.name}:{f.image.sha256}")
                    done[f.name] = (blobs[f.name], _describe("features", f.name, blobs[f.name]))
                else:
                    # one bad frame does not fail the survey: it has no features, so no pairs, and the mapping
                    # reports it unregistered (as the one-task path skips it)
                    ctx.log.warning("no features for %s of %s: %s", f.name, msg.survey_id, problems.get(f.name, "?"))
        for f in msg.frames:
            if done[f.name] is None:
                out.parts.add(kind="features", frame=f.name)
                continue
            blob, part = done[f.name]
            part.blob.CopyFrom(ctx.store.put(blob, "application/x-npz", f"sfm-features-{f.name}"))
            out.parts.append(part)
        return out
    pairs = [(p.first, p.second) for p in msg.pairs]
    if not pairs:
        raise StageInputError(f"{msg.survey_id}: a matches task without pairs")
    first = pairs[0][0]
    key = ["|".join(f"{a}\0{b}" for a, b in pairs), *(f"{f.name}:{f.image.sha256}" for f in msg.frames)]
    hit = cache.get("matches", first, *key)
    if hit is None:
        have = {p.frame: p for p in msg.features if p.blob.sha256}
        missing = sorted({n for pair in pairs for n in pair} - set(have))
        if missing:
            raise StageInputError(f"{msg.survey_id}: matches without the features of {', '.join(missing[:5])}")
        _fetch_frames(msg.frames, ctx, work / "frames")
        try:
            blob = parts.match(pairs, work / "frames", {n: ctx.store.get(have[n].blob) for n in have},
                               work / "scratch", params)
        except ReconstructionError as exc:
            raise StageInputError(f"{msg.survey_id}: {exc}") from None
        cache.put("matches", blob, *key)
        hit = (blob, _describe("matches", first, blob))
    blob, part = hit
    part.blob.CopyFrom(ctx.store.put(blob, "application/x-npz", f"sfm-matches-{first}"))
    out.parts.append(part)
    return out


def work_entries(root: pathlib.Path) -> list[pathlib.Path]:
    """What the reconstruct work folder holds, as `workdir.trim` removes it: a survey's SfM folder (one per set of
    frames), a survey's parts folder, one cached part."""
    out = []
    for group in (root, root / "parts", root / "parts-cache"):
        if group.is_dir():
            out += [e for e in group.iterdir() if e not in (root / "parts", root / "parts-cache")]
    return out


def run(msg: stages_pb2.ReconstructInput, ctx: StageContext) -> stages_pb2.Reconstruction:
    params = build(ReconstructParams, dict(ctx.params.get("reconstruct", {})), "stage.reconstruct")
    if msg.part and msg.part not in ("features", "matches", "mapping"):
        raise StageInputError(f"{msg.survey_id}: unknown reconstruct part {msg.part!r} "
                              "(features, matches, mapping or none)")
    root = pathlib.Path(ctx.work_dir)
    # a survey's parts share one folder per worker, keyed by the survey; its mapping (or the one task) one keyed by
    # the frames' content: a survey redelivered to a restarted worker, or the same frames submitted again, resume
    # from the cached features and matches (and the mapping that closes the loop, on the worker that made the first
    # mapping, from its database)
    mapping = msg.part in ("", "mapping")
    work = (root / frames_digest([(f.name, f.image.sha256) for f in msg.frames]) if mapping else
            root / "parts" / msg.survey_id)
    try:
        with workdir.in_use(work):
            if msg.part == "mapping":
                return _first_mapping(msg, ctx, params, work)
            return _survey(msg, ctx, params, work) if mapping else _part(msg, ctx, params, work)
    finally:
        workdir.trim(work_entries(root), int(params.work_limit_gb * 1e9), keep={work})


def _given_parts(msg: stages_pb2.ReconstructInput, ctx: StageContext) -> tuple[dict[str, bytes], list[bytes]] | None:
    """The features and sequential matches of a mapping's per-frame tasks, fetched; None for the one-task path."""
    if not msg.features:
        return None
    return ({p.frame: ctx.store.get(p.blob) for p in msg.features if p.blob.sha256},
            [ctx.store.get(p.blob) for p in msg.matches if p.blob.sha256])


def _first_mapping(msg: stages_pb2.ReconstructInput, ctx: StageContext, params: ReconstructParams,
                   work: pathlib.Path) -> stages_pb2.Reconstruction:
    """A "mapping" task: the survey's first mapping from its parts, and the revisit pairs it calls for."""
    if not msg.features:
        raise StageInputError(f"{msg.survey_id}: a mapping task without features")
    paths = _fetch_frames(msg.frames, ctx, work / "frames")
    try:
        models, pairs, info = first_mapping(work / "frames", work / "sfm", params, ctx.progress, paths,
                                            _given_parts(msg, ctx))
    except ReconstructionError as exc:
        raise StageInputError(str(exc)) from None
    ctx.log.info("first mapping of %s: %d/%d frames, %d revisit pairs to match", msg.survey_id,
                 info["frames_registered"], len(paths), len(pairs))
    return stages_pb2.Reconstruction(
        first_mapping=ctx.store.put(models, "application/x-npz", f"sfm-first-mapping-{msg.survey_id}"),
        revisit_pairs=[stages_pb2.FramePair(first=a, second=b) for a, b in pairs],
        stats=stages_pb2.ReconstructionStats(frames_total=len(paths), frames_registered=info["frames_registered"],
                                             map_seconds=info.get("map_seconds", 0.0), mode="first mapping"))


def _survey(msg: stages_pb2.ReconstructInput, ctx: StageContext, params: ReconstructParams,
            work: pathlib.Path) -> stages_pb2.Reconstruction:
    """The mapping of a survey's parts (after its "mapping" task, the one that closes the loop with the revisit
    matches), or the whole reconstruction in one task."""
    paths = _fetch_frames(msg.frames, ctx, work / "frames")
    first = revisits = None
    if msg.first_mapping.sha256:
        first = ctx.store.get(msg.first_mapping)
        revisits = ([(p.first, p.second) for p in msg.revisit_pairs],
                    [ctx.store.get(p.blob) for p in msg.revisit_matches if p.blob.sha256])
    try:
        res = reconstruct(work / "frames", work / "sfm", msg.camera_height_m or DEFAULT_CAMERA_HEIGHT_M, params,
                          ctx.progress, paths, _given_parts(msg, ctx), first, revisits)
    except ReconstructionError as exc:
        raise StageInputError(str(exc)) from None
    if msg.features:   # the per-frame tasks' time, where the one-task path reports its own
        res.stats["extract_seconds"] = sum(p.cpu_seconds for p in msg.features)
        res.stats["match_seconds"] = sum(p.cpu_seconds for p in [*msg.matches, *msg.revisit_matches])
    ctx.log.info("reconstructed %s: %d/%d frames, %d points, %s%s", msg.survey_id,
                 res.stats["frames_registered"], len(paths), len(res.xyz), res.stats["mode"],
                 f" (from {len(msg.features)} feature and {len(msg.matches) + len(msg.revisit_matches)} match parts)"
                 if msg.features else "")
    return to_proto(res, ctx.store)


# A part (features or matches of a few frames: seconds to minutes) that runs for an hour is stuck; a survey's
# mappings (its first, and the one that closes its loops), or the whole reconstruction in one task, grow with it.
PART_TASK_S = 3600.0
SPEC = StageSpec("reconstruct", stages_pb2.ReconstructInput, stages_pb2.Reconstruction, run, task_timeout_s=SURVEY_TASK_S,
                 timeout_for=lambda msg: PART_TASK_S if msg.part in ("features", "matches") else SURVEY_TASK_S)
