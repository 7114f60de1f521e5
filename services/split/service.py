"""Split service: SplitInput (one frame) -> SplitOutput (its 18 faces, JPEG inline)."""
from __future__ import annotations

from firebim.v1 import stages_pb2

from firebim.runtime.codec import decode_image, encode_jpeg
from firebim.runtime.stage import StageContext, StageInputError, StageSpec

from .stage import Layout, split_panorama


def run(msg: stages_pb2.SplitInput, ctx: StageContext) -> stages_pb2.SplitOutput:
    layout = Layout.from_proto(msg.params)
    img = decode_image(ctx.store.get(msg.frame.image), msg.frame.name)
    h, w = img.shape[:2]
    if w != 2 * h:
        raise StageInputError(f"{msg.frame.name}: not 2:1 ({w}x{h})")
    out = stages_pb2.SplitOutput(frame_name=msg.frame.name)
    for face, im in split_panorama(img, layout):
        out.faces.add(frame_name=msg.frame.name, face_index=face.index, pitch_deg=face.pitch_deg,
                      yaw_deg=face.yaw_deg, res_px=face.res_px, fov_deg=face.fov_deg,
                      jpeg=encode_jpeg(im, int(ctx.params.get("face_jpeg_quality", 92))),
                      pano_width_px=w, pano_height_px=h)
    return out


SPEC = StageSpec("split", stages_pb2.SplitInput, stages_pb2.SplitOutput, run)
