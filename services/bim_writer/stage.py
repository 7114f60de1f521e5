"""BIM writer stage: align the located assets to the IFC model and write the deliverables.

Outputs in the output folder: enriched.ifc, inventory.json (firebim.assets/v1 +
confidence, storey, space, GlobalId), inventory.csv, changes.json,
alignment.json, report.html.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import pathlib

import numpy as np

from firebim.cluster.surface import rays_to_model, surface_position, surface_scene
from firebim.runtime.config import build
from firebim.runtime.ifcmodel import (choose_storey, open_model, space_map, storey_elements, storey_levels,
                                      storeys as storey_list, tessellate, SHELL)

from .align import AlignmentError, AutoAlignParams, Similarity, auto_align, from_control_frames, read_control_frames
from .report import evidence_crop, floor_plan_svg, render_report, wall_footprints
from .review_page import review_data
from .writer import EnrichError, enrich
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

log = logging.getLogger(__name__)


# Storeys whose first look (the search, before ICP) scores below this share of the best storey's are not
# fitted: ICP is most of the alignment's cost, and a tower has many storeys.
STOREY_SCREEN = 0.6
# Two storeys whose best fits are this close (runner-up / best) cannot be told apart by their walls (the
# typical floors of an office block): the survey must say which it walked.
STOREY_AMBIGUITY = 0.9


def _where(sm, sim: Similarity, centres: np.ndarray, top: int = 4) -> str:
    """The spaces a placement puts the walk in, most cameras first."""
    if sm is None:
        return "?"
    idx = sm.at(sim.apply(centres))
    idx = idx[idx >= 0]
    if not len(idx):
        return "no space"
    names = [sm.names[i] for i, _ in sorted(zip(*np.unique(idx, return_counts=True)), key=lambda t: -t[1])]
    return ", ".join(names[:top]) + (f" and {len(names) - top} more" if len(names) > top else "")


def align(ifc_path: str, poses: dict[str, np.ndarray], points_xyz: np.ndarray | None, control_csv=None,
          camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M, storey: str | None = None, spaces=(),
          auto_params: dict | None = None) -> tuple[Similarity, dict]:
    """model_from_reconstruction and a report of how it was found. `auto_params`: thresholds of the
    automatic alignment (AutoAlignParams fields; an unknown or ill-typed one is a ConfigError).

    The automatic alignment fits the walk to each storey that has walls (or only to `storey`) and keeps
    the storey that explains it best; storeys that fit alike are refused as ambiguous. `spaces` (glob
    patterns of IfcSpace names or long names, e.g. "A1*") keeps the walk inside those spaces: in a
    building of mirrored flats, the only way to tell which flat was walked."""
    thresholds = dataclasses.asdict(build(AutoAlignParams, dict(auto_params or {}), "stage.align"))
    f = open_model(ifc_path)
    centres = {n: T[:3, 3] for n, T in poses.items()}
    if control_csv:
        st, z0, z1 = choose_storey(f, storey, ifc_path)
        rows = read_control_frames(control_csv, camera_height_m, z0)
        sim, res = from_control_frames(rows, centres)
        rms = float(np.sqrt(np.mean(np.square(list(res.values())))))
        return sim, {"method": "control frames", "storey": st.Name, "frames": len(rows), "rms_m": round(rms, 4),
                     "residuals_m": {k: round(v, 4) for k, v in res.items()}, "scale": round(sim.scale, 5)}
    if points_xyz is None or len(points_xyz) == 0:
        raise AlignmentError("automatic alignment needs the reconstruction's points")
    spaces = [p for p in (spaces or ()) if p.strip()]
    levels = [choose_storey(f, storey, ifc_path)] if storey else storey_levels(f)
    # one tessellation for every storey tried (a named storey: only its height range)
    span = (levels[0][1], levels[0][2]) if storey else None
    everything = tessellate(f, z_range=span)
    space_meshes = tessellate(f, classes=("IfcSpace",), z_range=span)
    C = np.array(list(centres.values()))
    looks = []
    for st, z0, z1 in levels:
        elements = storey_elements(everything, z0, z1)
        if not any(e.kind == "wall" for e in elements):
            continue
        sm = space_map(f, z0, z1, meshes=space_meshes)
        inside = None
        if spaces:
            idx = sm.select(spaces) if sm is not None else []
            if not len(idx):
                continue
            inside = sm.region(idx)
        first = (auto_align(points_xyz, C, elements, z0, inside=inside, search_only=True, **thresholds).fitness
                 if len(levels) > 1 else 1.0)
        looks.append((first, st, z0, elements, sm, inside))
    top = max((x[0] for x in looks), default=0.0)
    tried = [(st, sm, auto_align(points_xyz, C, elements, z0, inside=inside, **thresholds))
             for first, st, z0, elements, sm, inside in looks if first >= STOREY_SCREEN * top]
    if not tried:
        what = f"storey {storey!r}" if storey else "any storey"
        raise AlignmentError(f"no space of {what} matches --spaces {','.join(spaces)}" if spaces
                             else f"{ifc_path}: {what} has no walls to align to")
    tried.sort(key=lambda t: -t[2].fitness)
    st, sm, auto = tried[0]
    doc = {"method": "automatic", "storey": st.Name, "fitness": round(auto.fitness, 4), "rms_m": round(auto.rms_m, 4),
           "ambiguity": round(auto.ambiguity, 4), "accepted": auto.accepted, "reason": auto.reason,
           "storeys": {t[0].Name: round(t[2].fitness, 4) for t in tried},
           "storeys_screened_out": [x[1].Name for x in looks if x[0] < STOREY_SCREEN * top]}
    if spaces:
        doc["spaces"] = spaces
    if len(tried) > 1 and tried[1][2].fitness >= STOREY_AMBIGUITY * auto.fitness > 0:
        raise AlignmentError(f"automatic alignment refused: the walk fits storey {st.Name!r} ({auto.fitness:.2f}) "
                             f"and {tried[1][0].Name!r} ({tried[1][2].fitness:.2f}) alike: say which with --storey, "
                             f"or give control frames")
    if not auto.accepted:
        hint = ""
        other = next((c for c in auto.candidates if c.get("different")), None)
        if "ambiguous" in auto.reason and other is not None and sm is not None:
            best = Similarity.from_matrix(np.array(auto.candidates[0]["matrix"]))
            a, b = _where(sm, best, C), _where(sm, Similarity.from_matrix(np.array(other["matrix"])), C)
            if a != b:
                ids = ",".join(n.split(" ")[0] for n in a.split(", ")[:4] if n and " more" not in n)
                hint = (f"; the best placement puts the walk in {a}, the other in {b}: name the spaces walked "
                        f"with --spaces (e.g. --spaces '{ids}')")
        raise AlignmentError(f"automatic alignment refused on storey {st.Name!r}: {auto.reason}{hint}")
    doc["walk_in"] = _where(sm, auto.similarity, C)
    doc["scale"] = round(float(auto.similarity.scale), 5)
    doc["camera_height_m"] = camera_height_m
    return auto.similarity, doc


# Classes placed by BIM-surface rays (services/cluster/surface.py) instead of their triangulated
# position: none by default. Measured with ground-truth masks (`make eval-localisers`), surface rays
# were worse than triangulation for every class on case-two (mean 9.2 vs 6.0 cm) and better only for
# fire door signs on case-one (0.8 vs 1.2 cm): a ray through a protruding asset meets the wall behind
# it off-centre, by the asset's depth times the tangent of the viewing angle.
# Config: stage.bim_writer.surface_classes: [fire_door_sign, ...].
SURFACE_CLASSES: tuple = ()


def place_on_surfaces(ifc_path: str, assets: list[dict], sim, classes) -> int:
    """Move the assets of `classes` that carry detection rays to where their rays meet the model's
    surfaces (model coordinates); records method "surface-rays". Returns how many moved."""
    todo = [a for a in assets if a["class"] in classes and a.get("rays") is not None]
    if not todo:
        return 0
    f = open_model(ifc_path)
    _st, z0, z1 = choose_storey(f, None, ifc_path)
    scene = surface_scene(tessellate(f, z_range=(z0, z1)))
    moved = 0
    for a in todo:
        pos = surface_position(a["class"], rays_to_model(a["rays"], sim), scene, np.asarray(a["position_m"], np.float64))
        if pos is not None:
            a["position_m"] = pos.tolist()
            a["method"] = "surface-rays"
            moved += 1
    log.info("surface rays placed %d of %d asset(s) of %s", moved, len(todo), ", ".join(sorted(classes)))
    return moved


# Assets farther than this beyond the model's walls, slabs and ceilings are flagged: an alignment or a
# localisation gone wrong puts them hundreds of metres away, and such a result must not look like the others.
OUTSIDE_MARGIN_M = 1.0


# Where each class is mounted, as the height of its centre above its storey's floor (metres; None: no bound): wide
# ranges from common practice, so that only what no installer would do is flagged for review: an exit sign lying on
# the floor (the real flat's floor mop, 6 cm up: tools/eval_real.py), a smoke detector at knee height. Low-level exit
# signs (ISO 16069 way guidance, top edge 0.4 m or lower) and floor-standing extinguishers stay within them; piping
# and hidden equipment can be anywhere. The benchmark scenes' assets all lie within them (test).
MOUNTING_HEIGHT_M = {
    "fire_extinguisher": (None, 2.0), "fire_exit_sign": (0.15, None), "fire_door_sign": (0.5, None),
    "fire_alarm": (1.0, None), "emergency_light": (1.5, None), "smoke_detector": (1.8, None),
    "fire_hose_reel": (0.3, 2.2), "piping_system": (None, None), "sprinkler": (1.8, None),
    "fire_call_point": (0.6, 2.0), "emergency_door_release": (0.6, 2.0), "fire_blanket": (0.5, 2.2),
    "fire_equipment_sign": (0.5, None), "firefighting_lift_switch": (0.8, 2.5), "hidden_fire_equipment": (None, None),
}


def unusual_height(cls: str, height_m: float) -> str | None:
    """Why an asset of class `cls` with its centre `height_m` above the floor is worth a check (its class's
    MOUNTING_HEIGHT_M), or None where the height is usual."""
    lo, hi = MOUNTING_HEIGHT_M.get(cls, (None, None))
    if (lo is None or height_m >= lo) and (hi is None or height_m <= hi):
        return None
    usual = f"{lo:.2f} m or higher" if hi is None else f"up to {hi:.2f} m" if lo is None else f"{lo:.2f}-{hi:.2f} m"
    return f"unusual for a {cls.replace('_', ' ')} (usually {usual}); check it is one"


def flag_height(inventory: list[dict], levels: list) -> list[str]:
    """Mark (key "flag") the assets whose height above their storey's floor (`levels`: (elevation m, storey) by
    elevation, as ifcmodel.storeys gives them) is outside their class's MOUNTING_HEIGHT_M; returns their ids. An
    asset already flagged keeps its flag."""
    elevation = {st.Name: z for z, st in levels}
    ids = []
    for a in inventory:
        if a.get("flag") or a.get("storey") not in elevation:
            continue
        h = float(a["position_m"][2]) - elevation[a["storey"]]
        why = unusual_height(a["class"], h)
        if why:
            a["flag"] = f"{h:.2f} m above the floor of {a['storey']}: {why}"
            log.warning("asset %s (%s) is %.2f m above its storey's floor: %s", a["id"], a["class"], h, why)
            ids.append(a["id"])
    return ids


def flag_outside(inventory: list[dict], elements, margin_m: float = OUTSIDE_MARGIN_M) -> list[str]:
    """Mark (key "flag") the assets outside the model's extent (its walls, slabs and ceilings, plus margin_m);
    returns their ids."""
    shell = [e.verts for e in elements if e.kind in ("wall", "slab", "ceiling") and len(e.verts)]
    if not shell:
        return []
    v = np.concatenate(shell)
    lo, hi = v.min(0) - margin_m, v.max(0) + margin_m
    ids = []
    for a in inventory:
        p = np.asarray(a["position_m"], np.float64)
        d = float(np.linalg.norm(np.maximum(lo - p, 0) + np.maximum(p - hi, 0)))
        if d > 0:
            a["flag"] = f"outside the model's extent by {d:.1f} m: check the alignment"
            log.warning("asset %s (%s) is %.1f m outside the model's extent", a["id"], a["class"], d)
            ids.append(a["id"])
    return ids


def write_outputs(ifc_path: str, out_dir: str | pathlib.Path, assets_model: list[dict], survey_id: str,
                  alignment_doc: dict, frame_images: dict | None = None, poses_model: dict | None = None,
                  detected_at: str | None = None, models: list[dict] | None = None,
                  frames: list[dict] | None = None) -> dict:
    """`models`: the segmentation models' identities ({name, sha256, classes[, verifier: {name, sha256}]}); they go into
    inventory.json, the report and each element's Pset_FirebimDetection.Model. `frames`: per frame
    {name, registered, points_observed, note}, for the report's frames table."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models = list(models or [])
    label = "; ".join(f"{m['name']} sha256:{m['sha256']}" + (f" + verifier {m['verifier']['name']} sha256:"
                                                              f"{m['verifier']['sha256']}" if m.get("verifier") else "")
                      for m in models)
    if label:
        assets_model = [dict(a, model=label) for a in assets_model]
    res = enrich(ifc_path, str(out / "enriched.ifc"), assets_model, survey_id, detected_at)
    inv = res["inventory"]

    def write_inventory():
        (out / "inventory.json").write_text(json.dumps({"schema": "firebim.assets/v1", "units": "m",
                                                        "survey_id": survey_id, "models": models, "assets": inv},
                                                       indent=1))
    write_inventory()
    buf = io.StringIO()
    wr = csv.writer(buf)
    wr.writerow(["id", "class", "x_m", "y_m", "z_m", "confidence", "storey", "space", "global_id", "method"])
    for a in inv:
        wr.writerow([a["id"], a["class"], *a["position_m"], a["confidence"], a["storey"], a["space"],
                     a["global_id"], a["method"]])
    (out / "inventory.csv").write_text(buf.getvalue())
    (out / "changes.json").write_text(json.dumps({"survey_id": survey_id, "changes": res["changes"]}, indent=1))
    (out / "alignment.json").write_text(json.dumps(alignment_doc, indent=1))
    crops = {}
    if frame_images and poses_model:
        by_id = {a["id"]: a for a in assets_model}
        for a in inv:
            src = by_id.get(a["id"], {})
            names = [n for n in src.get("frames", []) if n in poses_model] or list(poses_model)
            p = np.asarray(a["position_m"])
            best = min(names, key=lambda n: np.linalg.norm(poses_model[n][:3, 3] - p))
            img = frame_images(best)
            if img is not None:
                crops[a["id"]] = evidence_crop(img, poses_model[best], p)
    f = open_model(str(out / "enriched.ifc"))
    levels = storey_list(f)
    elements = tessellate(f, classes=SHELL)   # walls for the plans, walls, slabs and ceilings for the extent
    outside = set(flag_outside(inv, elements))
    if outside | set(flag_height(inv, levels)):  # recorded in the deliverables, not only in a log
        write_inventory()
    plans = []
    for i, (z0, st) in enumerate(levels):
        z1 = levels[i + 1][0] if i + 1 < len(levels) else z0 + 4.0
        on = [a for a in inv if a["storey"] == st.Name and a["id"] not in outside]  # a far-off one would shrink it
        if not on:
            continue
        plans.append({"name": st.Name, "svg": floor_plan_svg(wall_footprints(elements, z0, z1), on)})
    by_id = {a["id"]: a for a in assets_model}
    review = review_data(survey_id, inv, {a["id"]: list(by_id.get(a["id"], {}).get("frames", [])) for a in inv},
                         poses_model or {}, models)
    html = render_report(f"firebim survey {survey_id}", plans, inv, res["changes"], crops, alignment_doc, models,
                         review, frames)
    (out / "report.html").write_text(html)
    return {"inventory": inv, "changes": res["changes"]}


__all__ = ["align", "write_outputs", "AlignmentError", "EnrichError"]
