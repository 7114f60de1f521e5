"""BIM writer service: BimInput -> BimResult (enriched IFC, inventory, report in the blob store)."""
from __future__ import annotations

import json
import pathlib
import tempfile

import numpy as np

from firebim.v1 import stages_pb2

from firebim.runtime.codec import decode_image, load_point_chunks, matrix_to_proto, proto_to_matrix
from firebim.runtime.similarity import AlignmentError, Similarity
from firebim.runtime.stage import SURVEY_TASK_S, StageContext, StageInputError, StageSpec

from .stage import SURFACE_CLASSES, align, place_on_surfaces, write_outputs
from .writer import EnrichError
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


def assets_from_inventory(inv: stages_pb2.AssetInventory) -> list[dict]:
    return [{"id": a.id, "class": a.class_name, "position_m": list(a.position_m), "confidence": float(a.confidence),
             "frames": list(a.frames), "observations": len(a.frames), "method": a.method,
             "rays": np.asarray(a.rays, np.float64).reshape(-1, 6) if len(a.rays) else None} for a in inv.assets]


def run(msg: stages_pb2.BimInput, ctx: StageContext) -> stages_pb2.BimResult:
    poses = {p.name: proto_to_matrix(p.world_from_camera) for p in msg.poses if p.registered}
    xyz = load_point_chunks(msg.point_chunks, ctx.store)[0] if msg.point_chunks and not msg.alignment.accepted else None
    with tempfile.TemporaryDirectory() as tmp:
        ifc_path = pathlib.Path(tmp) / (msg.ifc.name or "model.ifc")
        ifc_path.write_bytes(ctx.store.get(msg.ifc))
        if msg.alignment.accepted:  # the align stage's answer (the pipeline's path)
            sim = Similarity.from_matrix(proto_to_matrix(msg.alignment.model_from_reconstruction))
            doc = json.loads(msg.alignment.report_json or "{}")
        else:
            try:
                sim, doc = align(str(ifc_path), poses, xyz, msg.control_frames_csv or None,
                                 msg.camera_height_m or DEFAULT_CAMERA_HEIGHT_M)
            except AlignmentError as exc:
                raise StageInputError(f"survey {msg.survey_id}: {exc}") from None
        assets = assets_from_inventory(msg.inventory)
        for a in assets:
            a["position_m"] = sim.apply(np.array([a["position_m"]]))[0].tolist()
        surface_classes = set(ctx.params.get("bim_writer", {}).get("surface_classes", SURFACE_CLASSES))
        place_on_surfaces(str(ifc_path), assets, sim, surface_classes)
        for a in assets:
            a.pop("rays", None)
        poses_model = {n: sim.apply_pose(T) for n, T in poses.items()}
        frames = {f.name: f for f in msg.frames}

        def frame_image(name):
            f = frames.get(name)
            return decode_image(ctx.store.get(f.image), name) if f is not None else None

        out_dir = pathlib.Path(tmp) / "out"
        try:
            models = [dict({"name": m.name, "sha256": m.sha256, "classes": list(m.class_names)},
                           **({"verifier": {"name": m.verifier_name, "sha256": m.verifier_sha256}}
                              if m.verifier_sha256 else {})) for m in msg.models]
            frame_rows = [{"name": p.name, "registered": p.registered, "points_observed": p.points_observed,
                           "note": p.note} for p in msg.poses]
            res = write_outputs(str(ifc_path), out_dir, assets, msg.survey_id, doc, frame_image, poses_model,
                                models=models, frames=frame_rows)
        except EnrichError as exc:
            raise StageInputError(str(exc)) from None
        out = stages_pb2.BimResult(assets_written=len(res["inventory"]), alignment_rms_m=float(doc.get("rms_m", 0.0)))
        out.enriched_ifc.CopyFrom(ctx.store.put((out_dir / "enriched.ifc").read_bytes(), "application/x-step", "enriched.ifc"))
        out.inventory_json.CopyFrom(ctx.store.put((out_dir / "inventory.json").read_bytes(), "application/json",
                                                  "inventory.json"))
        out.changes_json.CopyFrom(ctx.store.put((out_dir / "changes.json").read_bytes(), "application/json",
                                                "changes.json"))
        out.report_html.CopyFrom(ctx.store.put((out_dir / "report.html").read_bytes(), "text/html", "report.html"))
        matrix_to_proto(sim.matrix(), out.model_from_reconstruction)
    return out


SPEC = StageSpec("bim-writer", stages_pb2.BimInput, stages_pb2.BimResult, run, task_timeout_s=SURVEY_TASK_S)
