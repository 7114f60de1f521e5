"""Align service: AlignInput (poses, points, IFC, control frames) -> AlignResult (accepted with its evidence,
or refused with its reason).

It runs as soon as the reconstruction is done, beside segmentation, so a survey learns minutes into its run
whether it can be placed in the model; a refusal is a result, not a failure: the coordinator keeps the
survey's work and waits for control frames. The alignment itself is the bim-writer's (`bim_writer.stage.align`:
control frames by least squares, or the automatic fit to the storey's walls with its ambiguity test)."""
from __future__ import annotations

import json
import pathlib
import tempfile

from firebim.v1 import stages_pb2

from firebim.bim_writer.align import AlignmentError
from firebim.bim_writer.stage import align
from firebim.runtime.codec import load_point_chunks, matrix_to_proto, proto_to_matrix
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec
from firebim.runtime.ifcmodel import ModelError
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def run(msg: stages_pb2.AlignInput, ctx: StageContext) -> stages_pb2.AlignResult:
    poses = {p.name: proto_to_matrix(p.world_from_camera) for p in msg.poses if p.registered}
    csv = msg.control_frames_csv or None
    method = "control frames" if csv else "automatic"
    xyz = load_point_chunks(msg.point_chunks, ctx.store)[0] if msg.point_chunks and not csv else None
    with tempfile.TemporaryDirectory() as tmp:
        ifc_path = pathlib.Path(tmp) / (msg.ifc.name or "model.ifc")
        ifc_path.write_bytes(ctx.store.get(msg.ifc))
        try:
            sim, doc = align(str(ifc_path), poses, xyz, csv, msg.camera_height_m or DEFAULT_CAMERA_HEIGHT_M,
                             storey=msg.storey or None, spaces=list(msg.spaces),
                             auto_params=ctx.params.get("align") or None)
        except AlignmentError as exc:  # what control frames can mend: a refusal, the survey waits for them
            return stages_pb2.AlignResult(accepted=False, method=method, reason=str(exc))
        except (ModelError, ValueError) as exc:  # what they cannot: the model itself, a bad setting
            raise StageInputError(f"survey {msg.survey_id}: {exc}") from None
    out = stages_pb2.AlignResult(accepted=True, method=doc.get("method", method), report_json=json.dumps(doc))
    matrix_to_proto(sim.matrix(), out.model_from_reconstruction)
    return out


SPEC = StageSpec("align", stages_pb2.AlignInput, stages_pb2.AlignResult, run, task_timeout_s=SURVEY_TASK_S)
