"""Ingest service: IngestInput -> IngestOutput (frames in the blob store)."""
from __future__ import annotations

from firebim.v1 import stages_pb2

from firebim.runtime.codec import encode_jpeg
from firebim.runtime.config import build
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import IngestParams, ingest_images, ingest_video_bytes


def run(msg: stages_pb2.IngestInput, ctx: StageContext) -> stages_pb2.IngestOutput:
    params = build(IngestParams, dict(ctx.params.get("ingest", {})), "stage.ingest")
    if msg.sample_fps:
        params.sample_fps = msg.sample_fps
    params.min_sharpness = msg.min_sharpness or params.min_sharpness
    params.min_difference = msg.min_difference or params.min_difference
    out = stages_pb2.IngestOutput()
    if msg.video.sha256:
        try:
            kept, skipped, warnings = ingest_video_bytes(ctx.store.get(msg.video), params, msg.video.name or "video")
        except ValueError as exc:
            raise StageInputError(str(exc)) from None
        for i, k in enumerate(kept):
            ref = ctx.store.put(encode_jpeg(k.image, params.jpeg_quality), "image/jpeg", k.name)
            out.frames.add(name=k.name, index=i, image=ref, width_px=k.width, height_px=k.height,
                           timestamp_seconds=k.timestamp_s)
        out.warnings.extend(warnings)
    else:
        items = [(ref.name or ref.sha256[:12], ctx.store.get(ref)) for ref in msg.images]
        kept, skipped = ingest_images(items, params)
        for i, k in enumerate(kept):
            out.frames.add(name=k.name, index=i, image=msg.images[k.source_index], width_px=k.width,
                           height_px=k.height)
        ctx.progress(1.0)
    for name, why in skipped:
        out.skipped.add(name=name, reason=why)
    return out


SPEC = StageSpec("ingest", stages_pb2.IngestInput, stages_pb2.IngestOutput, run, task_timeout_s=SURVEY_TASK_S)
