"""BIM enrichment: valid typed IFC out for IFC4X3/IFC4/IFC2X3, exact placement, re-enrichment, alignment, IDS."""
from __future__ import annotations

import collections
import json
import pathlib

import ifcopenshell
import ifcopenshell.api.root
import ifcopenshell.validate
import numpy as np
import pytest

from firebim.bim_writer.align import AlignmentError, from_control_frames, read_control_frames
from firebim.bim_writer.readback import assets_from_ifc
from firebim.bim_writer.writer import EnrichError, enrich
from firebim.runtime.classes import CLASS_NAMES
from firebim.world.ifcgen import corridor_loop
from firebim.world.scene import Generate

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data" / "ifc"


def all_classes(offset=(2.0, 0.1, 1.5)):
    return [{"id": f"x{i:02d}", "class": c, "position_m": [offset[0] + 0.7 * i, offset[1], offset[2]],
             "confidence": 0.9, "frames": ["f1", "f2", "f3"], "method": "triangulation"}
            for i, c in enumerate(CLASS_NAMES)]


def errors(path) -> collections.Counter:
    f = ifcopenshell.open(str(path))
    log = ifcopenshell.validate.json_logger()
    ifcopenshell.validate.validate(f, log, express_rules=True)
    return collections.Counter((s["message"].split("\n")[0], str(s.get("instance", "")).split("(")[0].split("=")[-1])
                               for s in log.statements)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp("models")
    out = {}
    for units in ("m", "mm"):
        p = d / f"generated-{units}.ifc"
        corridor_loop(Generate(length_m=24, units=units), seed=3).write(str(p))
        out[units] = p
    p = d / "generated-ifc4.ifc"
    corridor_loop(Generate(length_m=24), seed=3, schema="IFC4").write(str(p))
    out["ifc4"] = p
    return out


@pytest.mark.parametrize("key", ["m", "mm", "ifc4"])
def test_enriched_generated_models_are_valid_and_exact(tmp_path, models, key):
    src = models[key]
    before = src.read_bytes()
    res = enrich(str(src), str(tmp_path / "out.ifc"), all_classes(), "survey-1")
    assert src.read_bytes() == before  # the input is never modified
    assert not (errors(tmp_path / "out.ifc") - errors(src))
    back = {a["id"]: a for a in assets_from_ifc(str(tmp_path / "out.ifc"))}
    for a in all_classes():
        assert np.linalg.norm(np.array(back[a["id"]]["position_m"]) - a["position_m"]) < 1e-3
        assert back[a["id"]]["storey"] == "Level 1"
        assert back[a["id"]]["space"] == "Corridor"
    f = ifcopenshell.open(str(tmp_path / "out.ifc"))
    ext = [e for e in f.by_type("IfcFireSuppressionTerminal")]
    assert len(ext) == 4
    types = {e.Name: e for e in f.by_type("IfcFireSuppressionTerminalType")}
    assert types["firebim fire_extinguisher"].PredefinedType == "USERDEFINED"
    assert types["firebim fire_extinguisher"].ElementType == "FIREEXTINGUISHER"
    signs = f.by_type("IfcSign") if key != "ifc4" else []
    assert len(signs) == (3 if key != "ifc4" else 0)
    system = [s for s in f.by_type("IfcDistributionSystem") if s.Name == "Fire protection (firebim)"][0]
    assert system.PredefinedType == "FIREPROTECTION"
    members = {o for rel in system.IsGroupedBy for o in rel.RelatedObjects}
    assert len(members) == 15
    assert len(res["changes"]) == 15 and all(c["kind"] == "added" for c in res["changes"])


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is absent")
@pytest.mark.parametrize("name,offset", [("AC20-FZK-Haus.ifc", (2.0, 5.0, 1.5)), ("duplex.ifc", (1.0, -15.0, 1.5))])
@pytest.mark.heavy
def test_enriched_real_models_add_no_errors(tmp_path, name, offset):
    src = SHARED / name
    enrich(str(src), str(tmp_path / "out.ifc"), all_classes(offset), "survey-1")
    new = errors(tmp_path / "out.ifc") - errors(src)
    assert not new, new
    back = {a["id"]: a for a in assets_from_ifc(str(tmp_path / "out.ifc"))}
    assert len(back) == 15
    for a in all_classes(offset):
        assert np.linalg.norm(np.array(back[a["id"]]["position_m"]) - a["position_m"]) < 1e-3
    f = ifcopenshell.open(str(tmp_path / "out.ifc"))
    if f.schema == "IFC2X3":
        assert len(f.by_type("IfcFlowTerminal")) >= 4 and f.by_type("IfcSystem")


def test_second_survey_reports_exactly_the_changes(tmp_path, models):
    first = all_classes()
    enrich(str(models["m"]), str(tmp_path / "s1.ifc"), first, "survey-1")
    second = [dict(a) for a in first if a["id"] != "x03"]               # x03 removed
    moved = next(a for a in second if a["id"] == "x05")
    moved["position_m"] = [moved["position_m"][0] + 1.0, moved["position_m"][1], moved["position_m"][2]]  # 1 m
    for a in second:
        a["id"] = "new-" + a["id"]                                       # a new survey's own ids
    res = enrich(str(tmp_path / "s1.ifc"), str(tmp_path / "s2.ifc"), second, "survey-2")
    kinds = collections.Counter(c["kind"] for c in res["changes"])
    assert kinds == {"unchanged": 13, "removed": 1, "moved": 1}
    removed = next(c for c in res["changes"] if c["kind"] == "removed")
    assert removed["asset_id"] == "x03"
    mv = next(c for c in res["changes"] if c["kind"] == "moved")
    assert mv["asset_id"] == "x05" and mv["distance_m"] == pytest.approx(1.0, abs=1e-6)
    assert len(res["inventory"]) == 14  # the removed one is kept in the model, marked MISSING


def test_model_without_storeys_is_refused(tmp_path):
    f = ifcopenshell.file(schema="IFC4")
    ifcopenshell.api.root.create_entity(f, ifc_class="IfcProject", name="empty")
    f.write(str(tmp_path / "empty.ifc"))
    with pytest.raises(EnrichError, match="no IfcBuildingStorey"):
        enrich(str(tmp_path / "empty.ifc"), str(tmp_path / "o.ifc"), all_classes(), "s")
    with pytest.raises(EnrichError, match="unknown class 'fire_hydrant'"):
        enrich(str(tmp_path / "empty.ifc"), str(tmp_path / "o.ifc"),
               [{"id": "a", "class": "fire_hydrant", "position_m": [0, 0, 0]}], "s")


def test_control_frames_with_2cm_noise_give_5cm_at_assets():
    rng = np.random.default_rng(4)
    # a reconstruction frame: arbitrary similarity of the model frame
    a = np.radians(37.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    s, t = 0.8, np.array([3.0, -2.0, 0.4])
    true_c = np.stack([np.linspace(1, 22, 40), np.full(40, 1.1), np.full(40, 1.6)], 1)
    true_c[20:, 1] = np.linspace(1.1, 9.0, 20)
    true_c[20:, 0] = 22.9
    rec_c = ((true_c - t) / s) @ R   # inverse of model = s R rec + t
    names = [f"frame_{i:04d}.jpg" for i in range(40)]
    rows = [(names[i][:-4], true_c[i] + np.r_[rng.normal(0, 0.02, 2), 0]) for i in (0, 13, 26, 39)]
    csv = "frame,x_m,y_m\n" + "".join(f"{n},{p[0]:.4f},{p[1]:.4f}\n" for n, p in rows)
    sim, res = from_control_frames(read_control_frames(csv, 1.6), dict(zip(names, rec_c)), gravity_aligned=False)
    assets_true = np.array([[5.0, 0.1, 0.7], [12.0, 2.1, 2.3], [22.9, 5.0, 2.7]])
    assets_rec = ((assets_true - t) / s) @ R
    err = np.linalg.norm(sim.apply(assets_rec) - assets_true, axis=1)
    assert err.max() <= 0.05, err
    assert max(res.values()) < 0.05
    # gravity-aligned (reconstruct's output frame): rotation about z only, collinear frames are fine
    R_up = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rec_up = ((true_c - t) / s) @ R_up
    line = [(names[i][:-4], true_c[i] + np.r_[rng.normal(0, 0.02, 2), 0]) for i in (0, 6, 12, 19)]  # collinear
    csv_line = "frame,x_m,y_m\n" + "".join(f"{n},{p[0]:.4f},{p[1]:.4f}\n" for n, p in line)
    assets_up = ((assets_true - t) / s) @ R_up
    sim_up, _ = from_control_frames(read_control_frames(csv, 1.6), dict(zip(names, rec_up)))
    assert np.linalg.norm(sim_up.apply(assets_up) - assets_true, axis=1).max() <= 0.05
    # frames along one straight corridor: determined with gravity known (near the line: within 5 cm)
    sim_line, _ = from_control_frames(read_control_frames(csv_line, 1.6), dict(zip(names, rec_up)))
    assert np.linalg.norm(sim_line.apply(assets_up[:1]) - assets_true[:1]) <= 0.05
    with pytest.raises(AlignmentError, match="collinear"):
        from_control_frames(read_control_frames(csv_line, 1.6), dict(zip(names, rec_up)), gravity_aligned=False)
    with pytest.raises(AlignmentError, match="not a registered frame"):
        from_control_frames(read_control_frames("frame_9999,1,1\nframe_0000,1,1\nframe_0001,2,2\n", 1.6),
                            dict(zip(names, rec_c)))


def test_ids_requirements_pass(tmp_path, models):
    pytest.importorskip("ifctester")
    from ifctester import ids, reporter
    enrich(str(models["m"]), str(tmp_path / "out.ifc"), all_classes(), "survey-1")
    spec = ids.open(str(ROOT / "deploy" / "ids" / "firebim.ids"))
    model = ifcopenshell.open(str(tmp_path / "out.ifc"))  # keep a reference: the report reads its entities
    spec.validate(model)
    rep = reporter.Json(spec).report()
    assert rep["status"] is True, json.dumps([(s["name"], s["status"]) for s in rep["specifications"]])
    assert len(rep["specifications"]) >= 3


def _box(x0, y0, x1, y1, h=2.8):
    from firebim.runtime.ifcmodel import ElementMesh
    v = np.array([[x, y, z] for z in (0.0, h) for y in (y0, y1) for x in (x0, x1)], float)
    t = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], np.int32)
    return ElementMesh(f"w{x0}{y0}", "IfcWall", "wall", v, t)


def _seen_from_inside(walls, rng):
    """What SfM sees of the 10 x 6 m room of `walls`: their samples inside it, with 5 mm noise (model frame)."""
    from firebim.bim_writer.align import _sample_walls
    pts = _sample_walls(walls, 0.0, spacing_m=0.08)
    inside = (pts[:, 0] > 0.19) & (pts[:, 0] < 9.81) & (pts[:, 1] > 0.19) & (pts[:, 1] < 5.81)
    return pts[inside] + rng.normal(0, 0.005, (inside.sum(), 3))


@pytest.mark.parametrize("stub,clutter", [(True, False), (True, True), (False, False), (False, True)])
def test_automatic_alignment_recovers_an_asymmetric_room_and_refuses_a_symmetric_one(stub, clutter):
    """The reconstruction is the room's own walls seen from inside, turned by 30° and moved: with a wall
    stub in one corner the placement is recovered; a plain rectangle fits equally well turned by 180°
    and must be refused, not guessed. Clutter the model does not hold (a fifth of the points on
    free-standing furniture) must not change either answer: it is unexplained under every placement."""
    from firebim.bim_writer.align import auto_align
    from firebim.runtime.similarity import Similarity
    walls = [_box(0, 0, 10, 0.2), _box(0, 5.8, 10, 6), _box(0, 0, 0.2, 6), _box(9.8, 0, 10, 6)]
    if stub:
        walls.append(_box(7.0, 0.2, 7.2, 2.2))
    rng = np.random.default_rng(0)
    model_pts = _seen_from_inside(walls, rng)
    if clutter:  # free-standing shelves and desks in the room
        n = len(model_pts) // 4
        model_pts = np.concatenate([model_pts, np.c_[rng.uniform(2.5, 6.0, n), rng.choice([2.0, 2.6, 3.9], n),
                                                     rng.uniform(0.4, 1.8, n)]])
    cams_model = np.array([[x, 3.0, 1.6] for x in np.linspace(1.5, 8.5, 8)])
    a = np.radians(30.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    true = Similarity(1.0, R, np.array([3.0, -2.0, 0.0]))           # model_from_reconstruction
    inv = Similarity(1.0, R.T, -R.T @ true.translation)
    res = auto_align(inv.apply(model_pts), inv.apply(cams_model), walls, 0.0)
    if stub:
        assert res.accepted, res.reason
        err = np.linalg.norm(res.similarity.apply(inv.apply(cams_model)) - cams_model, axis=1)
        assert err.max() < 0.05, err
        assert "favour" in res.reason
    else:
        assert not res.accepted and "ambiguous" in res.reason, res.reason


@pytest.mark.parametrize("scale_error", [1.06, 0.94])
def test_automatic_alignment_survives_a_wrong_camera_height(scale_error):
    """The reconstruction's metric scale comes from the camera height the survey gives: a guess 10 cm off
    (1.6 m for 1.7 m) makes it 6 % too large or small. The walk is still placed, the scale corrected, and the
    cameras at the right height (ICP with scale scales about the points' centroid: unchecked, the floor moves)."""
    from firebim.bim_writer.align import auto_align
    from firebim.runtime.similarity import Similarity
    walls = [_box(0, 0, 10, 0.2), _box(0, 5.8, 10, 6), _box(0, 0, 0.2, 6), _box(9.8, 0, 10, 6),
             _box(7.0, 0.2, 7.2, 2.2), _box(2.0, 3.8, 2.2, 5.8)]
    model_pts = _seen_from_inside(walls, np.random.default_rng(1))
    cams_model = np.array([[x, 3.0, 1.6] for x in np.linspace(1.5, 8.5, 8)])
    a = np.radians(30.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    # reconstruction = model turned, moved and scaled, the floor still at z = 0 (reconstruct's own frame)
    to_rec = Similarity(scale_error, R.T, np.array([-4.0, 1.5, 0.0]))
    res = auto_align(to_rec.apply(model_pts), to_rec.apply(cams_model), walls, 0.0)
    assert res.accepted, res.reason
    assert abs(res.similarity.scale * scale_error - 1.0) < 0.005, res.similarity.scale
    err = res.similarity.apply(to_rec.apply(cams_model)) - cams_model
    assert np.abs(err[:, 2]).max() < 0.02, err[:, 2]           # the cameras' height
    assert np.linalg.norm(err, axis=1).max() < 0.03, err


def test_report_reads_as_a_manager_expects():
    import numpy as np
    from firebim.bim_writer.report import alignment_summary, floor_plan_svg, scale_bar_m
    assert [scale_bar_m(w) for w in (3.0, 12.0, 30.0, 130.0)] == [0.5, 2, 5, 20]
    svg = floor_plan_svg([np.array([[0, 0], [24, 0], [24, 0.2], [0, 0.2]])],
                         [{"id": "A7", "class": "sprinkler", "position_m": [3.0, 1.0, 2.7]}])
    assert ">A7</text>" in svg and "scale-bar" in svg and ">5 m</text>" in svg
    auto = alignment_summary({"method": "automatic", "fitness": 0.41, "rms_m": 0.0123, "ambiguity": 0.95,
                              "accepted": True, "reason": "ok"})
    assert "automatically" in auto and "41 %" in auto and "1.2 cm RMS" in auto and "fits 95 % as well" in auto
    assert "corrected" not in auto
    wrong = alignment_summary({"method": "automatic", "fitness": 0.7, "rms_m": 0.017, "ambiguity": 0.2, "accepted": True,
                               "reason": "ok", "scale": 1.0667, "camera_height_m": 1.5})
    assert "corrected by +6.7 %" in wrong and "about 1.60 m above the floor, not the 1.50 m given" in wrong
    cf = alignment_summary({"method": "control frames", "frames": 5, "rms_m": 0.034, "scale": 1.0012})
    assert cf.startswith("Placed in the model by 5 control frames") and "3.4 cm (RMS)" in cf


def test_an_asset_far_outside_the_model_is_flagged_in_the_deliverables(tmp_path):
    """#20: an asset 500 m outside the building was written as given, looking like every other."""
    from firebim.bim_writer.stage import write_outputs
    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import Generate
    corridor_loop(Generate(length_m=14.0, depth_m=8.0, rooms=2)).write(str(tmp_path / "m.ifc"))
    assets = [{"id": "in1", "class": "sprinkler", "position_m": [3.0, 1.1, 2.7], "confidence": 0.9},
              {"id": "far1", "class": "sprinkler", "position_m": [500.0, 1.1, 2.7], "confidence": 0.9}]
    write_outputs(str(tmp_path / "m.ifc"), tmp_path / "out", assets, "s1", {"method": "control frames"})
    inv = {a["id"]: a for a in json.loads((tmp_path / "out" / "inventory.json").read_text())["assets"]}
    assert "flag" not in inv["in1"] and "outside the model's extent by 48" in inv["far1"]["flag"]
    assert "outside the model&#x27;s extent by 48" in (tmp_path / "out" / "report.html").read_text()


def _simulated_walk(ifc: pathlib.Path, storey: str, path_m, clutter: bool = True, seed: int = 1):
    """What SfM gives for a walk in a real model, without the SfM: the points the cameras' rays meet on the
    storey's surfaces (1 cm noise), a quarter more on clutter the model does not hold (boxes, people by the
    walk), all in an arbitrary frame (turned 70°, moved) with the floor at z = 0. Returns (poses in that
    frame, points, true camera centres in the model)."""
    import open3d as o3d
    from firebim.runtime.similarity import Similarity
    from firebim.runtime.ifcmodel import choose_storey, open_model, tessellate
    from firebim.world.synth import walk_poses
    f = open_model(str(ifc))
    _st, z0, z1 = choose_storey(f, storey)
    scene = o3d.t.geometry.RaycastingScene()
    for e in tessellate(f, z_range=(z0, z1)):
        scene.add_triangles(o3d.core.Tensor(e.verts.astype(np.float32)), o3d.core.Tensor(e.tris.astype(np.uint32)))
    C = np.array([T[:3, 3] for T in walk_poses(path_m, 1.0, z0, 1.6, 0.0, 0.0, np.random.default_rng(0))])
    rng = np.random.default_rng(seed)
    pts = []
    for c in C:
        d = rng.normal(size=(1200, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t = scene.cast_rays(o3d.core.Tensor(np.c_[np.repeat(c[None], len(d), 0), d].astype(np.float32)))["t_hit"].numpy()
        ok = np.isfinite(t) & (t < 8)
        pts.append(c + d[ok] * t[ok, None])
    P = np.concatenate(pts) + rng.normal(0, 0.01, (sum(map(len, pts)), 3))
    if clutter:
        n, centres = len(P) // 4, C[rng.integers(0, len(C), 12), :2] + rng.normal(0, 0.8, (12, 2))
        j = rng.integers(0, 12, n)
        P = np.concatenate([P, np.c_[centres[j] + rng.uniform(-0.4, 0.4, (n, 2)), z0 + rng.uniform(0, 1.8, n)]])
    a = np.radians(70.0)
    D = Similarity(1.0, np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]),
                   np.array([5.0, 3.0, -z0]))
    poses = {f"frame_{i:04d}": np.r_[np.c_[np.eye(3), D.apply(C[i:i + 1])[0]], [[0, 0, 0, 1]]] for i in range(len(C))}
    return poses, D.apply(P), C


REAL_WALKS = {  # the walks of scenes/shared/*.yaml, through four to six rooms each
    "fzk": ("AC20-FZK-Haus.ifc", "Erdgeschoss", [[1.5, 1.5], [3.0, 2.5], [4.6, 3.3], [5.66, 4.9], [5.66, 7.6],
                                                 [5.66, 4.9], [2.05, 4.9], [2.05, 7.9], [2.05, 4.9], [8.0, 5.0],
                                                 [9.6, 7.0]]),
    "duplex-1": ("duplex.ifc", "Level 1", [[2.0, -16.0], [4.5, -15.0], [5.5, -13.3], [6.9, -13.0], [6.9, -9.67],
                                           [5.4, -9.2], [6.9, -9.67], [6.9, -11.5], [1.5, -11.5]]),
    "duplex-2": ("duplex.ifc", "Level 2", [[6.0, -14.5], [6.89, -12.4], [6.89, -11.0], [6.85, -8.38], [5.6, -8.38],
                                           [5.6, -9.8], [5.6, -8.38], [6.85, -8.38], [6.91, -6.9], [6.91, -6.19],
                                           [6.6, -4.0], [6.0, -2.0]]),
}


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is absent")
@pytest.mark.parametrize("walk,given,expect", [
    ("fzk", {}, "accepted"),                            # six rooms; the storey found among both by the fit
    ("duplex-2", {"storey": "Level 2"}, "mirrored"),    # flat A's upper floor is flat B's turned 180°: refused
    ("duplex-1", {"spaces": ["A1*"]}, "accepted"),      # ... and accepted once the survey names the spaces walked
    ("duplex-2", {"spaces": ["A2*"]}, "accepted"),      # (the storey follows from the spaces)
])
@pytest.mark.heavy
def test_automatic_alignment_in_real_models(walk, given, expect):
    """The automatic alignment on the shared real models: the walk is found on its storey to within 5 cm
    despite clutter the model does not hold; in the duplex, whose two flats mirror each other, it is
    refused with both candidate flats named and the --spaces that would settle it."""
    from firebim.bim_writer.stage import align
    name, storey, path = REAL_WALKS[walk]
    poses, pts, C = _simulated_walk(SHARED / name, storey, path)
    spaces = given.get("spaces", [])
    if expect == "mirrored":
        with pytest.raises(AlignmentError) as e:
            align(str(SHARED / name), poses, pts, **given)
        msg = str(e.value)
        assert "ambiguous" in msg and "A201 Hallway" in msg and "B201 Hallway" in msg and "--spaces" in msg, msg
        return
    sim, doc = align(str(SHARED / name), poses, pts, **given)
    err = np.linalg.norm(sim.apply(np.array([T[:3, 3] for T in poses.values()])) - C, axis=1)
    assert doc["storey"] == storey and err.max() < 0.05, (doc, err.max())
    assert doc["walk_in"] and (not spaces or all(n.startswith(spaces[0][0]) for n in doc["walk_in"].split(", "))), doc


def test_an_asset_at_a_height_no_installer_would_mount_it_is_flagged_for_review_and_stays_on_the_plan(tmp_path):
    """The real flat's one located asset was a floor mop taken for an exit sign, 6 cm above the floor: written as
    given, it read like every other. Such an asset is now flagged in the inventory and the report (and kept, on
    the plan too: it may be real), while assets at their usual heights, a floor-standing extinguisher and a
    low-level exit sign included, are not."""
    from firebim.bim_writer.stage import write_outputs
    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import Generate
    corridor_loop(Generate(length_m=14.0, depth_m=8.0, rooms=2)).write(str(tmp_path / "m.ifc"))
    at = {"mop": ("fire_exit_sign", 0.06), "low": ("smoke_detector", 0.8), "sign": ("fire_exit_sign", 2.3),
          "lowsign": ("fire_exit_sign", 0.3), "stand": ("fire_extinguisher", 0.3), "det": ("smoke_detector", 2.7)}
    assets = [{"id": k, "class": c, "position_m": [1.0 + i, 1.1, z], "confidence": 0.9}
              for i, (k, (c, z)) in enumerate(at.items())]
    write_outputs(str(tmp_path / "m.ifc"), tmp_path / "out", assets, "s1", {"method": "control frames"})
    inv = {a["id"]: a for a in json.loads((tmp_path / "out" / "inventory.json").read_text())["assets"]}
    assert set(inv) == set(at)
    assert "0.06 m above the floor" in inv["mop"]["flag"] and "unusual for a fire exit sign" in inv["mop"]["flag"]
    assert "0.80 m above the floor" in inv["low"]["flag"] and "1.80 m or higher" in inv["low"]["flag"]
    assert not any("flag" in inv[k] for k in ("sign", "lowsign", "stand", "det"))
    html = (tmp_path / "out" / "report.html").read_text()
    assert "unusual for a fire exit sign" in html
    assert "<title>mop: fire_exit_sign</title>" in html     # on the floor plan all the same


def test_the_benchmark_worlds_assets_all_lie_at_heights_the_review_flag_accepts():
    """The mounting-height flag must not fire on the truth: every asset of the bundled scenes, and of random
    scenes as the training data draws them, lies within its class's MOUNTING_HEIGHT_M."""
    import yaml
    from firebim.bim_writer.stage import MOUNTING_HEIGHT_M
    from firebim.runtime.classes import CLASS_NAMES
    from firebim.world.randomscene import random_scene
    assert set(MOUNTING_HEIGHT_M) == set(CLASS_NAMES)
    docs = [yaml.safe_load(p.read_text()) for p in sorted((ROOT / "scenes").glob("*.yaml"))]
    docs += [random_scene(seed, look=look) for seed in range(6) for look in ("classic", "real")]
    seen = 0
    for doc in docs:
        for a in doc["assets"]:
            lo, hi = MOUNTING_HEIGHT_M[a["class"]]
            z = float(a["position_m"][2])
            assert (lo is None or z >= lo) and (hi is None or z <= hi), (a, lo, hi)
            seen += 1
    assert seen > 300
