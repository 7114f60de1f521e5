"""SfM with pycolmap: registration, accuracy after Sim(3), metric scale, bad frames, failure with a reason."""
from __future__ import annotations

import collections
import dataclasses
import io
import json
import pathlib

import cv2
import numpy as np
import pytest

from firebim.runtime.similarity import residuals, umeyama
from firebim.reconstruct import parts
from firebim.reconstruct.inputs import sequential_partners
from firebim.reconstruct.stage import ReconstructionError, ReconstructParams, reconstruct, write_outputs
from firebim.world.scene import load_scene, quick_smoke
from firebim.world.synth import synth

ROOT = pathlib.Path(__file__).resolve().parent.parent
FLAT = ROOT.parent / "shared" / "data" / "pano" / "openmvg-360-flat"


@pytest.fixture(scope="module")
def small_survey(tmp_path_factory):
    d = tmp_path_factory.mktemp("survey")
    synth(quick_smoke(9.0, 0.6), d)
    return d


@pytest.mark.heavy
def test_synthetic_survey_registers_accurately_with_metric_scale(small_survey, tmp_path, monkeypatch):
    from firebim.reconstruct import stage
    monkeypatch.setattr(stage, "HEIGHT_DRIFT_WINDOW", 5)   # the survey has 15 frames: judge its drift 5 at a time
    frames = small_survey / "frames"
    (frames / "zz_broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    cv2.imwrite(str(frames / "zz_square.jpg"), np.zeros((100, 100, 3), np.uint8))
    try:
        res = reconstruct(frames, tmp_path / "work", 1.6, ReconstructParams(max_image_size_px=1024))
    finally:
        (frames / "zz_broken.jpg").unlink()
        (frames / "zz_square.jpg").unlink()
    skipped = {s["name"]: s["reason"] for s in res.stats["skipped"]}
    assert skipped == {"zz_broken.jpg": "unreadable image", "zz_square.jpg": "not 2:1 (100x100)"}
    gt = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((small_survey / "poses.json").read_text())["frames"]}
    reg = [f for f in res.frames if f.registered]
    assert len(reg) == len(gt)  # every real frame registered
    A = np.array([f.world_from_camera[:3, 3] for f in reg])
    B = np.array([gt[f.name][:3, 3] for f in reg])
    sim = umeyama(A, B)
    rmse = float(np.sqrt(np.mean(residuals(sim, A, B) ** 2)))
    assert rmse < 0.05
    assert abs(sim.scale - 1.0) < 0.02          # metric from the camera height, within 2%
    assert res.stats["up_source"] == "floor plane"
    # z is up: camera heights above the floor come out near 1.6 m
    assert abs(np.median(A[:, 2]) - 1.6) < 0.05
    write_outputs(res, tmp_path / "out")
    doc = json.loads((tmp_path / "out" / "poses.json").read_text())
    assert all("registered" in f for f in doc["frames"]) and (tmp_path / "out" / "points.ply").stat().st_size > 1000
    # resumable: a second run reuses features and matches; asked for the mapper's own retriangulation instead of
    # the point triangulator after it (points_after_mapping, the default), it maps again from them, and the two
    # models agree: as many points, the same walk
    assert res.stats["points_seconds"] > 0
    res2 = reconstruct(frames, tmp_path / "work", 1.6, ReconstructParams(max_image_size_px=1024,
                                                                          points_after_mapping=False))
    assert res2.stats["extract_seconds"] < 0.5 and res2.stats["match_seconds"] < 0.5
    assert res2.stats["points_seconds"] < 0.5
    assert abs(res2.stats["points"] - res.stats["points"]) < 0.1 * res.stats["points"]
    A2 = np.array([f.world_from_camera[:3, 3] for f in res2.frames if f.registered])
    assert len(A2) == len(A) and float(np.sqrt(np.mean(residuals(umeyama(A2, B), A2, B) ** 2))) < 0.05
    # the camera's height above the floor around it holds along the walk; asked for a drift it cannot meet, the
    # same reconstruction is refused, saying where the camera stood how high and how to accept it
    assert res.stats["scale_source"] == f"the floor under {len(reg)} of {len(reg)} cameras"
    assert res.stats["height_drift"] < 0.03
    with pytest.raises(ReconstructionError, match=r"reconstruction refused: the camera stands 1\.\d\d m above the "
                       r"floor around frame_\d+\.jpg and 1\.\d\d m around .*max_height_drift=0` accepts it"):
        reconstruct(frames, tmp_path / "work", 1.6, ReconstructParams(max_image_size_px=1024, max_height_drift=1e-4))


@pytest.mark.heavy
def test_a_survey_that_sees_no_floor_is_refused_for_want_of_scale(small_survey, tmp_path, capsys):
    """The floor gives a survey its up direction and metric scale; with every frame's lower half blank (no floor
    seen, the walls above the camera still textured) the frames register, but at no known scale and tilted as the
    cameras' axes say: refused, naming why and how to accept it, and accepted at unit scale when asked."""
    blank = tmp_path / "frames"
    blank.mkdir()
    for p in sorted((small_survey / "frames").glob("frame_*.jpg")):
        im = cv2.imread(str(p))
        im[im.shape[0] // 2:] = 128
        cv2.imwrite(str(blank / p.name), im)
    with pytest.raises(ReconstructionError, match=r"frames: reconstruction refused: no floor plane was found under "
                       r"the cameras among the \d+ 3-D points of 1\d registered frames, so the survey has neither a "
                       r"metric scale .*require_floor=false` accepts it"):
        reconstruct(blank, tmp_path / "cli" / "work", 1.6, ReconstructParams(max_image_size_px=1024))
    # accepted when asked, as the refusal says (`firebim reconstruct --set`, in the same work folder)
    from firebim.cli import main
    capsys.readouterr()
    assert main(["reconstruct", str(blank), "--out", str(tmp_path / "cli"), "--max-image-size", "1024",
                 "--set", "stage.reconstruct.require_floor=false"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["frames_registered"] >= 12 and stats["points"] > 1000
    assert stats["up_source"] == "camera axes"
    assert stats["scale_source"] == "none (no floor plane): unit scale" and stats["metric_scale"] == 1.0
    assert stats["extract_seconds"] < 0.5            # the refused run's features were kept for the second
    assert (tmp_path / "cli" / "poses.json").exists()


def test_a_drifting_camera_height_is_told_from_a_hand_held_one():
    """The camera is carried at one height: its height above the floor creeping up along the walk is the
    reconstruction's scale drifting (case-two-plain-floor without loop closure: 1.69 m to 1.93 m, the path 0.89 m
    wrong), while a surveyor's hand moving a few centimetres frame to frame is not."""
    from firebim.reconstruct.stage import height_drift
    rng = np.random.default_rng(5)
    names = [f"frame_{i:04d}.jpg" for i in range(120)]
    hand = 1.6 + rng.normal(0, 0.03, 120)                       # 3 cm of jitter, no trend
    hand[40:44] = np.nan                                         # frames that saw no floor
    d = height_drift(hand / 2.0, names, 2.0)                     # model units: half a metre each
    assert d["drift"] < 0.04
    creep = np.linspace(1.6, 1.84, 120) + rng.normal(0, 0.01, 120)
    d = height_drift(creep / 2.0, names, 2.0)
    assert 0.12 < d["drift"] < 0.16 and d["low_at"] < "frame_0015.jpg" and d["high_at"] > "frame_0105.jpg"
    assert abs(d["low_m"] - 1.61) < 0.03 and abs(d["high_m"] - 1.83) < 0.03
    assert height_drift(creep[:14], names[:14], 1.0) is None    # too short a walk to judge


def test_unreconstructable_frames_fail_with_a_reason(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    rng = np.random.default_rng(0)
    for i in range(4):
        cv2.imwrite(str(d / f"f{i}.jpg"), np.full((256, 512, 3), 80 + 40 * i, np.uint8))  # textureless
    with pytest.raises(ReconstructionError, match="registered .* of 4 frames|usable"):
        reconstruct(d, tmp_path / "work", 1.6, ReconstructParams(max_image_size_px=512, rig_fallback=False))
    del rng


@pytest.mark.skipif(not FLAT.exists(), reason="../shared/data is absent")
@pytest.mark.heavy
@pytest.mark.parametrize("sift", ["colmap", "opencv"])
def test_real_openmvg_flat_frames_all_register(tmp_path, sift):
    """Real 5376x2688 frames of a flat, with the settings a survey uses (and with OpenCV's SIFT, the cheaper
    option): every frame registers on its own points, not a handful (session 10: 1,319-2,428 points per frame,
    4,800 in all; at 1600 px with global positioning on 1,000 tracks per frame 997-1,779 and 3,553, for 0.58x the
    CPU; session 24, OpenCV's SIFT: at least 1,038 per frame, 4,281 in all, for 0.46x the CPU)."""
    res = reconstruct(FLAT, tmp_path / "work", 1.6, ReconstructParams(sift=sift))
    assert res.stats["frames_registered"] == 11
    assert res.stats["mode"] == "equirectangular-global"
    assert min(res.stats["frame_points"].values()) >= 500


def test_quality_gates_refuse_a_degenerate_reconstruction_and_drop_weak_frames():
    """#17: 5 real frames once 'registered' from 28 points, poses 1.2 m wrong, and nothing warned."""
    from firebim.reconstruct.stage import judge
    p = ReconstructParams()
    names = [f"f{i}.jpg" for i in range(5)]
    sparse = [names[i % 5: i % 5 + 2] for i in range(28)]            # 28 points, each seen twice
    kept, weak, refusal = judge(names, names, sparse, [set(names)], p)
    assert refusal and "only 28 3-D points for 5 registered frames" in refusal
    # a healthy cloud with one frame that barely sees it: that frame is dropped, the rest kept
    rich = [names[:4] for _ in range(500)] + [names[3:] for _ in range(10)]
    kept, weak, refusal = judge(names, names, rich, [set(names)], p)
    assert refusal is None and kept == names[:4] and "f4.jpg" in weak and "sees only 10" in weak["f4.jpg"]
    # a second model with a good share of the frames: the walk does not connect
    kept, weak, refusal = judge(names + ["g0.jpg", "g1.jpg"], names, rich, [set(names), {"g0.jpg", "g1.jpg"}], p)
    assert refusal and "2 separate reconstructions (5, 2 frames)" in refusal
    # frames inside the walk that see too little, many in a row: the parts either side are not really joined
    # (case-one with plain walls: 21 in a row, the camera path 8 m wrong, every other gate passed)
    walk = [f"w{i:02d}.jpg" for i in range(14)]
    thin = [walk[3:10] for _ in range(5)]                              # frames 3-9: 5 points each
    good = [[walk[i], walk[i + 1]] for i in (0, 1, 10, 11, 12) for _ in range(60)]
    kept, weak, refusal = judge(walk, walk, good + thin, [set(walk)], p)
    assert refusal and "7 consecutive frames inside the walk (w03.jpg to w09.jpg)" in refusal
    assert "plain walls" in refusal
    # the same run at the walk's end only shortens it
    tail = [[walk[i], walk[i + 1]] for i in range(6) for _ in range(60)]
    kept, weak, refusal = judge(walk, walk, tail, [set(walk)], p)
    assert refusal is None and kept == walk[:7]


def _bent_corridor(bow_m: float, units_per_m: float = 0.5, floor: bool = True):
    """A 50 m corridor whose reconstructed floor bows `bow_m` up in the middle (the drift of a long walk), walls
    either side, the camera 1.6 m above the floor beneath it; in model units (`units_per_m`), down axes level."""
    rng = np.random.default_rng(3)
    fz = lambda x: bow_m * np.sin(np.pi * x / 50.0)  # noqa: E731
    xs = np.arange(0.0, 50.0, 0.2)
    pts = []
    if floor:
        gx, gy = np.meshgrid(xs, np.arange(-1.2, 1.21, 0.2))
        pts.append(np.c_[gx.ravel(), gy.ravel(), fz(gx.ravel())])
    for y in (-1.25, 1.25):
        wx, wz = np.meshgrid(xs, np.arange(0.0, 3.0, 0.1))
        pts.append(np.c_[wx.ravel(), np.full(wx.size, y), fz(wx.ravel()) + wz.ravel()])
    xyz = np.concatenate(pts) + rng.normal(0, 0.002, (sum(map(len, pts)), 3))
    cx = np.arange(0.0, 50.0, 0.8)
    centres = np.c_[cx, np.zeros_like(cx), fz(cx) + 1.6]
    downs = np.tile([0.0, 0.0, -1.0], (len(cx), 1))
    return centres * units_per_m, downs, xyz * units_per_m


def test_metric_scale_comes_from_the_floor_under_each_camera_not_one_plane_for_a_bent_walk():
    """#17: on case-two-plain-floor's 52 x 32 m loop the reconstructed floor bends a few centimetres, the cameras
    stood 1.70-1.94 m above the one floor plane for 1.75, and the scale was 1.9 % off; each camera's own floor
    holds it."""
    from firebim.reconstruct.stage import gravity_and_scale
    centres, downs, xyz = _bent_corridor(0.15)
    T, info = gravity_and_scale(centres, downs, xyz, 1.6)
    under = int(info["scale_source"].split("the floor under ")[1].split(" of ")[0])
    assert info["scale_source"].endswith(f" of {len(centres)} cameras") and under >= 0.8 * len(centres), info
    assert abs(info["metric_scale"] / 2.0 - 1) < 0.003, info                 # 0.5 model units per metre
    assert abs(info["global_scale"] / 2.0 - 1) > 0.02, info                  # what one plane gave
    # walls beside the camera run through the same drops as the floor: the floor's peak is taken, not their median
    centres, downs, xyz = _bent_corridor(0.0)
    assert abs(gravity_and_scale(centres, downs, xyz, 1.6)[1]["metric_scale"] / 2.0 - 1) < 0.002
    # no floor near the cameras (walls only): the plane's scale stands, and says so
    centres, downs, xyz = _bent_corridor(0.0, floor=False)
    far = np.c_[np.arange(0, 50.0, 0.05), np.full(1000, 8.0), np.zeros(1000)] * 0.5   # floor out of reach, 8 m off
    T, info = gravity_and_scale(centres, downs, np.concatenate([xyz, far]), 1.6)
    assert info["scale_source"] == "the floor plane" and abs(info["metric_scale"] / 2.0 - 1) < 0.01, info


@pytest.mark.heavy
def test_frames_of_two_unrelated_places_are_refused_with_a_reason(small_survey, tmp_path):
    other = load_scene(ROOT / "scenes" / "smoke.yaml")
    other.building.generate.length_m, other.building.generate.depth_m, other.building.generate.rooms = 20.0, 11.0, 5
    other.survey.resolution = (1024, 512)
    other.survey.path_m = [[2.0, 1.1], [5.0, 1.1]]
    other.survey.spacing_m = 0.6
    other.assets = []
    other.seed = 7
    synth(other, tmp_path / "other")
    d = tmp_path / "frames"
    d.mkdir()
    for p in sorted((small_survey / "frames").glob("*.jpg")):
        (d / p.name).symlink_to(p)
    for p in sorted((tmp_path / "other" / "frames").glob("*.jpg")):
        (d / f"zz_other_{p.name}").symlink_to(p)
    with pytest.raises(ReconstructionError, match=r"reconstruction refused: the frames form \d separate reconstructions"):
        reconstruct(d, tmp_path / "work", 1.6, ReconstructParams(max_image_size_px=1024, rig_fallback=False))


def test_a_cached_reconstruction_survives_settings_added_later(tmp_path, monkeypatch):
    """Hours of SfM are cached under a digest of the frames and the settings. Settings added later (SIFT's first
    octave, positioning on a subset of tracks, whose SIFT), left at what was done before them, and the quality gates leave
    the digest as it was before they existed (eb010eb15a8dbbc1 for this frame, from session 9's code);
    changing one is a new reconstruction."""
    import os
    from firebim.reconstruct import stage
    from firebim.reconstruct.stage import _digest
    p = tmp_path / "f.jpg"
    p.write_bytes(b"x" * 100)
    os.utime(p, (1700000000, 1700000000))
    # session 9's settings (positioning on a subset of tracks a default since session 13, the first octave chosen
    # per frame and affine shapes on the poor ones since session 25, sequential overlap 6 since session 31)
    before = ReconstructParams(positioning_tracks_per_frame=0, octave0_min_density=0, estimate_affine_shape="off",
                               overlap=10)
    assert _digest([p], before) == "eb010eb15a8dbbc1"
    assert _digest([p], dataclasses.replace(before, overlap=6)) != "eb010eb15a8dbbc1"   # other pairs matched
    assert _digest([p], dataclasses.replace(before, max_gap_frames=9, min_points=10)) == "eb010eb15a8dbbc1"
    # the revisit pass stamps its own folder: changing it keeps the features, matches and first mapping
    assert _digest([p], dataclasses.replace(before, revisit_radius_steps=0, revisit_pairs_per_frame=2)) == \
        "eb010eb15a8dbbc1"
    assert _digest([p], dataclasses.replace(before, first_octave=0)) != "eb010eb15a8dbbc1"
    opencv = _digest([p], dataclasses.replace(before, sift="opencv"))
    assert opencv != "eb010eb15a8dbbc1"   # other features
    monkeypatch.setattr(stage, "OPENCV_CONTRAST_PER_PEAK", stage.OPENCV_CONTRAST_PER_PEAK + 1)
    assert _digest([p], dataclasses.replace(before, sift="opencv")) != opencv   # and OpenCV's threshold with them
    assert _digest([p], before) == "eb010eb15a8dbbc1"
    # positioning on a subset of tracks is how the mapping is done, not what from: the features and matches stay
    # (since session 28; the first mapping's stamp says how many tracks it solved on)
    assert _digest([p], dataclasses.replace(before, positioning_tracks_per_frame=300)) == "eb010eb15a8dbbc1"
    assert stage._mapping_stamp(dataclasses.replace(before, positioning_tracks_per_frame=300)) != \
        stage._mapping_stamp(dataclasses.replace(before, positioning_tracks_per_frame=1000))
    # SIFT's first octave chosen per frame: other features for rich frames
    assert _digest([p], dataclasses.replace(before, octave0_min_density=30.0)) != "eb010eb15a8dbbc1"
    assert _digest([p], dataclasses.replace(before, estimate_affine_shape="off")) == "eb010eb15a8dbbc1"
    assert _digest([p], dataclasses.replace(before, estimate_affine_shape="poor")) != "eb010eb15a8dbbc1"


def test_revisit_pairs_close_a_loop_that_sequential_matching_leaves_open():
    """A walk round a 6 x 4 m block and back to its start (0.5 m steps): the frames where it returns are paired
    with the frames of its start, even with the first mapping's loop drifted open by a metre; a straight walk,
    and frames the sequential matching already pairs, give none; no frame gets more than its quota."""
    from firebim.reconstruct.stage import revisit_pairs
    corners = np.array([[0, 0], [6, 0], [6, 4], [0, 4], [0, 0.0]])
    pts = []
    for a, b in zip(corners, corners[1:]):
        n = int(round(np.linalg.norm(b - a) / 0.5))
        pts += [a + (b - a) * k / n for k in range(n)]
    pts.append(corners[-1])
    names = [f"f{i:03d}.jpg" for i in range(len(pts))]           # 41 frames, the last at the first's place
    drift = np.linspace(0, 1.0, len(pts))[:, None] * [0.7, 0.7]  # the loop does not close by 1 m
    centres = {n: np.array([*p + d, 1.6]) for n, p, d in zip(names, pts, drift)}
    pairs = revisit_pairs(centres, names, overlap=10, radius_steps=4, per_frame=3)
    assert pairs and all(abs(names.index(a) - names.index(b)) > 10 for a, b in pairs)
    assert ("f000.jpg", "f040.jpg") in pairs or ("f001.jpg", "f040.jpg") in pairs
    assert all(names.index(a) < names.index(b) for a, b in pairs) and len(set(pairs)) == len(pairs)
    # every pair joins the walk's start to its end (the only place it comes back to)
    assert all(names.index(a) <= 6 and names.index(b) >= 34 for a, b in pairs)
    per = collections.Counter(n for p in pairs for n in p)
    assert max(per.values()) <= 2 * 3
    straight = {n: np.array([0.5 * i, 0.0, 1.6]) for i, n in enumerate(names)}
    assert revisit_pairs(straight, names, overlap=10, radius_steps=4, per_frame=3) == []
    assert revisit_pairs(centres, names, overlap=10, radius_steps=0, per_frame=3) == []
    # unregistered frames (no centre) take no part
    part = {n: c for n, c in centres.items() if n not in ("f000.jpg", "f001.jpg", "f040.jpg")}
    assert not any({"f000.jpg", "f001.jpg", "f040.jpg"} & set(p) for p in revisit_pairs(part, names, 10, 4, 3))


def test_revisit_pairs_leave_out_frames_the_verified_matches_already_tie_closely(tmp_path):
    """An out-and-back corridor walk (30 frames out at 0.5 m steps, 30 back 0.3 m beside them): its sequential
    matches (quadratic offsets 1, 2, 4 ...; verified only between frames of one leg within 4 m of each other, and
    one pair with too few inliers) tie frames 11 apart on one leg through 3 pairs, and the legs to each other only
    at the turn. With the walk's hops from the database the pass keeps the pairs where the walk comes back (one
    leg to the other, far from the turn) and none of a leg's own; without them, it also pairs frames 11-12
    apart on a leg, which the matches already join."""
    import pycolmap
    from firebim.reconstruct.stage import match_hops, revisit_pairs
    out = [np.array([0.5 * i, 0.0, 1.6]) for i in range(30)]
    back = [np.array([0.5 * (29 - i), 0.3, 1.6]) for i in range(30)]
    pts = out + back
    names = [f"f{i:03d}.jpg" for i in range(len(pts))]
    db = pycolmap.Database.open(str(tmp_path / "database.db"))
    cid = db.write_camera(pycolmap.Camera(model="SIMPLE_PINHOLE", width=64, height=64, params=[32, 32, 32]))
    ids = [db.write_image(pycolmap.Image(name=n, camera_id=cid)) for n in names]
    leg = [0] * 30 + [1] * 30
    for i in range(len(names)):
        for off in (1, 2, 4, 8, 16, 32):
            j = i + off
            if j < len(names) and (leg[i] == leg[j] or j - i <= 2) and np.linalg.norm(pts[i] - pts[j]) < 4.5:
                g = pycolmap.TwoViewGeometry()
                g.config = 2
                n = 5 if (i, j) == (3, 4) else 40                      # too few inliers: not a verified pair
                g.inlier_matches = np.tile(np.arange(n, dtype=np.uint32)[:, None], (1, 2))
                db.write_two_view_geometry(ids[i], ids[j], g)
    db.close()
    hops = match_hops(tmp_path / "database.db", names)
    assert hops[0, 1] == 1 and hops[0, 12] == 2 and hops[0, 11] == 3 and hops[3, 4] == 2   # 3-4: through 2
    assert np.isfinite(hops).all() and hops[0, 59] > 4 and (np.diag(hops) == 0).all()
    centres = dict(zip(names, pts))
    plain = revisit_pairs(centres, names, overlap=10, radius_steps=12, per_frame=3)
    kept = revisit_pairs(centres, names, overlap=10, radius_steps=12, per_frame=3, hops=hops, min_hops=4)
    assert kept
    assert all(leg[names.index(a)] != leg[names.index(b)] for a, b in kept)        # only where the walk comes back
    assert all(hops[names.index(a), names.index(b)] >= 4 for a, b in kept)
    assert any(leg[names.index(a)] == leg[names.index(b)] for a, b in plain)        # a leg's own pairs, without
    assert ("f000.jpg", "f059.jpg") in kept                                         # the walk's two ends


def test_a_revisit_pass_that_reshapes_the_walk_is_told_from_one_that_closes_its_loop():
    """The revisit pass is kept only when it changes the walk as closing a loop does (the drift spread along it),
    not when a wrong pair folds it: the change is measured after the best similarity, so a reconstruction merely
    moved, turned and scaled has changed nothing."""
    from scipy.spatial.transform import Rotation
    from firebim.reconstruct.stage import REVISIT_MAX_PATH_CHANGE, REVISIT_MAX_STEP_CHANGE, path_change
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    loop = np.c_[20 * np.cos(t), 12 * np.sin(t), np.full_like(t, 1.6)]           # a 40 x 24 m loop, ~1 m steps
    names = [f"f{i:03d}.jpg" for i in range(len(t))]
    closed = {n: p for n, p in zip(names, loop)}
    drifted = {n: p + [1.0 * k / len(t), 0.6 * k / len(t), 0] for k, (n, p) in enumerate(zip(names, loop))}
    moved = {n: 0.3 * Rotation.from_euler("z", 70, degrees=True).apply(p) + [5, -3, 2] for n, p in drifted.items()}
    folded = dict(drifted)
    for n in names[60:]:                                                          # the second half flipped over
        folded[n] = drifted[n] * [1, -1, 1]
    rms, step = path_change(drifted, closed, names)
    assert rms < REVISIT_MAX_PATH_CHANGE and step < REVISIT_MAX_STEP_CHANGE
    rms, step = path_change(drifted, moved, names)
    assert rms < 1e-9 and step < 1e-9
    rms, step = path_change(drifted, folded, names)
    assert rms > REVISIT_MAX_PATH_CHANGE
    assert path_change(drifted, {names[0]: loop[0]}, names) is None


def test_a_loop_closed_by_rounds_of_adjustment_settles_or_is_mapped_again():
    """The revisit pass closes a loop by rounds of triangulation and bundle adjustment (`revisit_close` "bundle");
    each round can only join the tracks the last one's poses bring within reach, so a walk that drifted far takes
    several (case-one-plain-floor: 10.5 cm after one, 2.0 cm after four). It stops at the first round that moves the
    walk by at most REVISIT_BUNDLE_MAX_CHANGE of its length; a walk that never settles (a wrong pair that folds it
    back and forth) is reported unsettled after the last round allowed, and mapped again instead."""
    from firebim.reconstruct.stage import REVISIT_BUNDLE_MAX_CHANGE, REVISIT_BUNDLE_ROUNDS, path_change, settle
    t = np.linspace(0, 2 * np.pi, 120, endpoint=False)
    loop = np.c_[20 * np.cos(t), 12 * np.sin(t), np.full_like(t, 1.6)]           # a 40 x 24 m loop, ~1 m steps
    names = [f"f{i:03d}.jpg" for i in range(len(t))]
    closed = {n: p for n, p in zip(names, loop)}
    drifted = {n: p + [1.0 * k / len(t), 0.6 * k / len(t), 0] for k, (n, p) in enumerate(zip(names, loop))}

    def halfway(model):   # a round that takes half the drift that is left
        return {n: closed[n] + (model[n] - closed[n]) / 2 for n in model}

    model, moves, settled = settle(drifted, halfway, dict, names)
    assert settled and 2 <= len(moves) < REVISIT_BUNDLE_ROUNDS, moves
    assert moves[-1] <= REVISIT_BUNDLE_MAX_CHANGE < moves[-2] and moves == sorted(moves, reverse=True)
    left, _ = path_change(model, closed, names)
    assert left < path_change(drifted, closed, names)[0] / 2 ** (len(moves) - 0.5)   # the drift halved each round
    # folded back and forth: every round moves the walk as much as the last
    folded = {n: (drifted[n] * [1, -1, 1] if k >= 60 else drifted[n]) for k, n in enumerate(names)}
    model, moves, settled = settle(drifted, lambda m: folded if m is not folded else drifted, dict, names)
    assert not settled and len(moves) == REVISIT_BUNDLE_ROUNDS and min(moves) > REVISIT_BUNDLE_MAX_CHANGE
    # a round that loses the walk (fewer than 3 frames left): its move cannot be told, and it is not settled
    model, moves, settled = settle(drifted, lambda m: {names[0]: loop[0]}, dict, names)
    assert not settled and moves == [None]


# --- SfM's per-frame work as tasks of their own (#17): the parts assemble the one-task path's database ---

def _survey_parts(frames: pathlib.Path, work: pathlib.Path, params: ReconstructParams, per_part: int = 3):
    """The survey's parts as the coordinator cuts them (reconstruct/inputs.py) and the workers compute them."""
    from firebim.reconstruct.inputs import feature_inputs, match_inputs
    from firebim.v1 import stages_pb2, survey_pb2
    names = sorted(p.name for p in frames.iterdir() if p.suffix == ".jpg")
    ingest = stages_pb2.IngestOutput(frames=[stages_pb2.Frame(name=n, index=i) for i, n in enumerate(names)])
    req = survey_pb2.SurveyRequest(survey_id="s")
    features = {}
    for task in feature_inputs(req, ingest, per_part):
        blobs, problems = parts.extract([frames / f.name for f in task.frames], work / "scratch", params)
        assert not problems and set(blobs) == {f.name for f in task.frames}
        features.update(blobs)
    refs = [stages_pb2.SfmPart(kind="features", frame=n, blob={"sha256": "0" * 64}) for n in features]
    matches = [parts.match([(p.first, p.second) for p in task.pairs], frames, features, work / "scratch", params)
               for task in match_inputs(req, ingest, refs, params.overlap, per_part)]
    return names, features, matches


def test_sequential_partners_are_the_pairs_colmap_matches(tmp_path):
    """The coordinator builds the match tasks without pycolmap: its pairs must be COLMAP's sequential pairs,
    which (quadratic overlap, the default) are the frames 1, 2, 4 ... 2^(overlap-1) ahead, not the next ten."""
    import pycolmap
    for k in range(40):
        cv2.imwrite(str(tmp_path / f"f{k:03d}.jpg"), np.zeros((8, 16, 3), np.uint8))
    db_path = tmp_path / "d.db"
    pycolmap.Database.open(str(db_path)).close()
    pycolmap.import_images(db_path, tmp_path, camera_mode=pycolmap.CameraMode.SINGLE)
    db = pycolmap.Database.open(str(db_path))
    try:
        ids = {im.image_id: im.name for im in db.read_all_images()}
        names = sorted(ids.values())
        for overlap, quadratic in ((10, True), (10, False), (3, True)):
            gen = pycolmap.SequentialPairGenerator(pycolmap.SequentialPairingOptions(
                overlap=overlap, quadratic_overlap=quadratic, loop_detection=False), db)
            theirs = {tuple(sorted((ids[a], ids[b]))) for a, b in gen.all_pairs()}
            ours = {(n, m) for i, n in enumerate(names) for m in sequential_partners(names, i, overlap, quadratic)}
            assert ours == theirs, (overlap, quadratic, sorted(ours ^ theirs)[:5])
    finally:
        db.close()
    assert sequential_partners(names, 0, 10)[:6] == ["f001.jpg", "f002.jpg", "f004.jpg", "f008.jpg", "f016.jpg",
                                                     "f032.jpg"]


@pytest.mark.heavy
@pytest.mark.parametrize("sift", ["colmap", "opencv", "colmap-mixed-octaves"])
def test_parts_assemble_the_database_of_the_one_task_path_and_the_same_walk(small_survey, tmp_path, sift):
    import pycolmap
    from firebim.reconstruct.stage import first_octaves, octave0_density
    frames = small_survey / "frames"
    P = ReconstructParams(max_image_size_px=768, sift=sift.split("-")[0])
    if sift == "colmap-mixed-octaves":   # half the frames from octave 0, half from -1, in both paths
        scaled = [octave0_density(f, P)[0] * (768 / 2048) ** 2 for f in sorted(frames.glob("*.jpg"))]
        P = dataclasses.replace(P, octave0_min_density=float(np.median(scaled)))
        chosen = collections.Counter(first_octaves(sorted(frames.glob("*.jpg")), P).values())
        assert chosen[0] >= 4 and chosen[-1] >= 4
    names, features, matches = _survey_parts(frames, tmp_path / "parts", P)
    a = reconstruct(frames, tmp_path / "a", 1.6, P, parts=(features, matches))
    b = reconstruct(frames, tmp_path / "b", 1.6, P)
    assert a.stats["frames_registered"] == b.stats["frames_registered"] == len(names)
    assert "assemble_seconds" in a.stats and "assemble_seconds" not in b.stats
    # the report says which frames were extracted from which octave
    expect = {"-1": len(names)} if sift != "colmap-mixed-octaves" else {str(k): v for k, v in sorted(chosen.items())}
    assert a.stats["first_octave_frames"] == b.stats["first_octave_frames"] == expect
    da, db = (pycolmap.Database.open(str(tmp_path / w / "database.db")) for w in "ab")
    try:
        ia, ib = ({im.name: im.image_id for im in d.read_all_images()} for d in (da, db))
        for n in names:   # the features themselves, bit for bit
            assert np.array_equal(da.read_keypoints(ia[n]), db.read_keypoints(ib[n]))
            assert np.array_equal(da.read_descriptors(ia[n]).data, db.read_descriptors(ib[n]).data)
        pairs = [(x, y) for x in names for y in names if x < y and db.exists_matches(ib[x], ib[y])]
        assert pairs and all(da.exists_matches(ia[x], ia[y]) for x, y in pairs)
        assert da.num_matched_image_pairs() == db.num_matched_image_pairs() == len(pairs)
        for x, y in pairs:   # the raw matches bit for bit; the verification is RANSAC (COLMAP seeds it afresh)
            assert np.array_equal(da.read_matches(ia[x], ia[y]), db.read_matches(ib[x], ib[y]))
            na = len(da.read_two_view_geometry(ia[x], ia[y]).inlier_matches)
            nb = len(db.read_two_view_geometry(ib[x], ib[y]).inlier_matches)
            assert abs(na - nb) <= max(3, 0.02 * nb), (x, y, na, nb)
    finally:
        da.close()
        db.close()
    ca, cb = a.centres(), b.centres()
    A = np.array([ca[n] for n in names])
    B = np.array([cb[n] for n in names])
    walk = float(np.sqrt(np.mean(residuals(umeyama(A, B), A, B) ** 2)))
    assert walk < 0.01, f"the two walks differ by {walk * 100:.2f} cm RMS"   # the same walk, within 1 cm
    assert abs(len(a.xyz) - len(b.xyz)) < 0.03 * len(b.xyz), (len(a.xyz), len(b.xyz))


def test_the_revisit_pass_shared_out_as_tasks_closes_the_loop_as_the_one_mapping_task_does(small_survey, tmp_path):
    """The survey's mapping cut in two around its revisit matching (#17: a "mapping" task, "matches" tasks of the
    revisit pairs it chose, the mapping that closes the loop, on a worker of its own): the same pairs matched and
    verified, the same walk and points as the revisit pass inside one mapping task; the first mapping travels as a
    few kB of poses; a damaged one is refused naming it."""
    from firebim.reconstruct.inputs import revisit_inputs
    from firebim.reconstruct.stage import first_mapping
    from firebim.v1 import stages_pb2, survey_pb2
    frames = small_survey / "frames"
    # a straight walk: sequential matching of the next 2 frames only, and no hop filter, so that the frames 3 to 12
    # steps apart are revisit pairs (their matches verify: the walk sees the same corridor)
    # (every feature: the revisit tasks match all a frame has, the one task only those sequential matching repeated)
    P = ReconstructParams(max_image_size_px=768, overlap=2, revisit_min_hops=0, revisit_feature_min_pairs=0)
    names, features, matches = _survey_parts(frames, tmp_path / "parts", P)
    models, pairs, info = first_mapping(frames, tmp_path / "first", P, parts=(features, matches))
    assert info["frames_registered"] == len(names) and len(pairs) >= 10
    assert len(models) < 50_000, len(models)   # poses, not the points and keypoints (MBs)
    ingest = stages_pb2.IngestOutput(frames=[stages_pb2.Frame(name=n, index=i) for i, n in enumerate(names)])
    refs = [stages_pb2.SfmPart(kind="features", frame=n, blob={"sha256": "0" * 64}) for n in names]
    tasks = revisit_inputs(survey_pb2.SurveyRequest(survey_id="s"), ingest, refs, pairs, -(-len(pairs) // 3))
    assert len(tasks) == 3 and [(p.first, p.second) for t in tasks for p in t.pairs] == pairs
    revisit_matches = [parts.match([(p.first, p.second) for p in t.pairs], frames, features, tmp_path / "scratch", P)
                       for t in tasks]
    a = reconstruct(frames, tmp_path / "close", 1.6, P, parts=(features, matches), first=models,
                    revisits=(pairs, revisit_matches))
    b = reconstruct(frames, tmp_path / "one", 1.6, P, parts=(features, matches))
    assert a.stats["revisit_pairs"] == b.stats["revisit_pairs"] == len(pairs)
    assert a.stats["revisit_used"] and b.stats["revisit_used"]
    # RANSAC: COLMAP seeds each verification afresh, so a pair near the threshold may go either way
    assert abs(a.stats["revisit_pairs_verified"] - b.stats["revisit_pairs_verified"]) <= 2, \
        (a.stats["revisit_pairs_verified"], b.stats["revisit_pairs_verified"])
    assert "map_seconds" not in a.stats or a.stats["map_seconds"] < 0.5 * b.stats["map_seconds"]   # not mapped again
    ca, cb = a.centres(), b.centres()
    A, B = np.array([ca[n] for n in names]), np.array([cb[n] for n in names])
    walk = float(np.sqrt(np.mean(residuals(umeyama(A, B), A, B) ** 2)))
    assert walk < 0.01, f"the two walks differ by {walk * 100:.2f} cm RMS"
    assert abs(len(a.xyz) - len(b.xyz)) < 0.03 * len(b.xyz), (len(a.xyz), len(b.xyz))
    with pytest.raises(ReconstructionError, match="first mapping: not a readable SfM part"):
        reconstruct(frames, tmp_path / "bad", 1.6, P, parts=(features, matches), first=b"damaged", revisits=([], []))


def test_opencv_sift_gives_colmaps_keypoints_in_colmaps_layout(small_survey, tmp_path):
    """OpenCV's SIFT (the cheaper extractor, `sift: opencv`) written as COLMAP writes its own: the same keypoints
    of a frame agree with COLMAP's in position (COLMAP's pixel centres at +0.5), scale and orientation, and their
    descriptors are the same RootSIFT bytes to within rounding; nothing under the nadir mask; the cap keeps the
    largest scales, as COLMAP's does."""
    import pycolmap
    from scipy.spatial import cKDTree
    from firebim.reconstruct.stage import nadir_mask, opencv_features
    frame = sorted((small_survey / "frames").glob("*.jpg"))[3]
    P = ReconstructParams(sift="opencv", max_image_size_px=512)
    mask = nadir_mask(512, 256, 35.0)
    kp, de = opencv_features(frame, P, mask)
    assert kp.shape[1] == 6 and de.shape == (len(kp), 128) and de.dtype == np.uint8 and len(kp) > 500
    w = cv2.imread(str(frame), cv2.IMREAD_UNCHANGED).shape[1]
    assert w == 1024 and kp[:, 0].max() > 950   # in the frame's own pixels, though found at 512
    assert kp[:, 1].max() < (90 + 55) / 180 * 512   # none within 35 degrees of the nadir
    cv2.imwrite(str(tmp_path / "mask.png"), nadir_mask(1024, 512, 35.0))
    db_path = tmp_path / "c.db"
    ext = pycolmap.FeatureExtractionOptions(max_image_size=512, use_gpu=False)
    ext.sift.peak_threshold = P.peak_threshold
    pycolmap.extract_features(db_path, frame.parent, image_names=[frame.name], camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=pycolmap.ImageReaderOptions(camera_model="EQUIRECTANGULAR",
                                                                         camera_mask_path=str(tmp_path / "mask.png")),
                              extraction_options=ext)
    db = pycolmap.Database.open(str(db_path))
    try:
        image_id = db.read_all_images()[0].image_id
        ck, cd = np.asarray(db.read_keypoints(image_id)), np.asarray(db.read_descriptors(image_id).data)
    finally:
        db.close()
    assert 0.6 < len(kp) / len(ck) < 1.5     # about as many features at the same peak threshold
    dist, j = cKDTree(ck[:, :2]).query(kp[:, :2])
    near = dist < 1.0
    assert near.mean() > 0.7
    assert np.abs(np.median(kp[near, :2] - ck[j[near], :2], axis=0)).max() < 0.05
    scale = np.hypot(kp[near, 2], kp[near, 3]) / np.hypot(ck[j[near], 2], ck[j[near], 3])
    assert abs(np.median(scale) - 1.0) < 0.02
    turn = np.angle(np.exp(1j * (np.arctan2(kp[near, 3], kp[near, 2]) - np.arctan2(ck[j[near], 3], ck[j[near], 2]))))
    assert np.mean(np.abs(turn) < 0.2) > 0.6   # (a point with two orientations may pair with the other one)
    a, b = de[near].astype(float), cd[j[near]].astype(float)
    cos = (a * b).sum(1) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
    assert np.median(cos[np.abs(turn) < 0.2]) > 0.98
    assert abs(np.median(np.linalg.norm(a, axis=1)) - 512) < 5   # scaled as COLMAP stores unit descriptors
    capped, _ = opencv_features(frame, dataclasses.replace(P, max_num_features=300), mask)
    locations = np.unique(np.round(capped[:, :2], 2), axis=0)
    assert len(locations) <= 300 < len(capped) + 1
    assert np.median(np.hypot(capped[:, 2], capped[:, 3])) > 2 * np.median(np.hypot(kp[:, 2], kp[:, 3]))


def test_an_unknown_or_impossible_sift_setting_is_refused_naming_it(tmp_path):
    with pytest.raises(ReconstructionError, match=r"stage.reconstruct.sift: 'vlfeat' is neither 'colmap' nor"):
        reconstruct(tmp_path, tmp_path / "w", 1.6, ReconstructParams(sift="vlfeat"))
    with pytest.raises(ReconstructionError, match=r"'opencv' starts at octave -1 only; first_octave 0 needs"):
        parts.extract([], tmp_path / "w", ReconstructParams(sift="opencv", first_octave=0))
    from firebim.reconstruct.stage import opencv_features
    (tmp_path / "cut.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    with pytest.raises(ReconstructionError, match=r"cut.jpg: unreadable image"):
        opencv_features(tmp_path / "cut.jpg", ReconstructParams(sift="opencv"))


def test_sifts_first_octave_is_chosen_per_frame_by_how_rich_it_is_in_large_features(small_survey, tmp_path):
    """Octave -1 (the frame upsampled 2x) costs ~3x octave 0 and only adds small features: a frame whose octave 0
    already finds plenty is extracted from octave 0, the rest from -1. The rendered survey's textured walls are rich
    at the size a survey extracts (2048 px); blurred to plain paint, or extracted at a quarter of the area, the
    same frame is not."""
    from firebim.reconstruct.stage import first_octaves, octave0_density
    rich = sorted((small_survey / "frames").glob("*.jpg"))[0]
    img = cv2.imread(str(rich))
    big, plain, cut = tmp_path / "big.jpg", tmp_path / "plain.jpg", tmp_path / "cut.jpg"
    cv2.imwrite(str(big), cv2.resize(img, (2048, 1024), interpolation=cv2.INTER_CUBIC))
    cv2.imwrite(str(plain), cv2.GaussianBlur(cv2.resize(img, (2048, 1024)), (0, 0), 30))
    cut.write_bytes(rich.read_bytes()[:300])
    P = ReconstructParams()
    d_big, w = octave0_density(big, P)
    d_plain, _ = octave0_density(plain, P)
    assert w == 2048 and d_big > P.octave0_min_density > 3 * d_plain
    assert first_octaves([big, plain, cut], P) == {big: 0, plain: -1, cut: -1}   # (its extraction reports it)
    assert first_octaves([big], dataclasses.replace(P, max_image_size_px=1024)) == {big: -1}
    for off in (dict(octave0_min_density=0), dict(first_octave=0), dict(sift="opencv")):
        q = dataclasses.replace(P, **off)
        assert set(first_octaves([big, plain], q).values()) == {q.first_octave}
    with pytest.raises(ReconstructionError, match=r"cut.jpg: unreadable image"):
        octave0_density(cut, P)
    # extracted as chosen: the rich frame from octave 0 has no features finer than octave 0 can find, and the
    # setting off gives it octave -1's
    got, _ = parts.extract([big, plain], tmp_path / "w", P)
    off, _ = parts.extract([big], tmp_path / "w2", dataclasses.replace(P, octave0_min_density=0))
    with np.load(io.BytesIO(got["big.jpg"])) as a, np.load(io.BytesIO(off["big.jpg"])) as b:
        assert int(a["first_octave"]) == 0 and int(b["first_octave"]) == -1
        fine = lambda k: np.mean(np.hypot(k[:, 2], k[:, 3]) < 1.6)   # scale under the first octave's base scale
        assert fine(a["keypoints"]) < 0.01 < fine(b["keypoints"])
    with np.load(io.BytesIO(got["plain.jpg"])) as c:
        assert int(c["first_octave"]) == -1


def test_affine_shapes_are_estimated_for_the_frames_asked_for(small_survey, tmp_path):
    """estimate_affine_shape: 'poor' fits each keypoint's shape on the frames extracted from octave -1 only (the
    rich ones keep the cheaper similarity keypoints), 'all' on every frame; a value it does not know, or affine
    shapes asked of OpenCV's SIFT, is refused naming the setting."""
    from firebim.reconstruct.stage import colmap_extraction
    for mode, octave, want in (("off", -1, False), ("poor", -1, True), ("poor", 0, False), ("all", 0, True)):
        _, ext = colmap_extraction(ReconstructParams(estimate_affine_shape=mode), tmp_path / "m.png", octave)
        assert ext.sift.estimate_affine_shape is want, (mode, octave)
    frame = sorted((small_survey / "frames").glob("*.jpg"))[0]   # 1024 px: extracted from octave -1
    P = ReconstructParams(max_image_size_px=512)
    assert P.estimate_affine_shape == "poor"   # the default
    plain, _ = parts.extract([frame], tmp_path / "a", dataclasses.replace(P, estimate_affine_shape="off"))
    affine, _ = parts.extract([frame], tmp_path / "b", P)

    def anisotropy(blob):   # ratio of the keypoint shape's singular values: 1 for a similarity
        with np.load(io.BytesIO(blob)) as z:
            a = z["keypoints"][:, 2:6].reshape(-1, 2, 2).astype(np.float64)
        sv = np.linalg.svd(a, compute_uv=False)
        return sv[:, 0] / sv[:, 1]
    assert np.allclose(anisotropy(plain[frame.name]), 1.0, atol=1e-3)
    assert np.mean(anisotropy(affine[frame.name]) > 1.2) > 0.3
    with pytest.raises(ReconstructionError, match=r"estimate_affine_shape: 'some' is not 'off', 'poor' or 'all'"):
        parts.extract([frame], tmp_path / "c", ReconstructParams(estimate_affine_shape="some"))
    with pytest.raises(ReconstructionError, match=r"'opencv' has no affine shapes; estimate_affine_shape 'all' needs"):
        parts.extract([frame], tmp_path / "c", ReconstructParams(sift="opencv", estimate_affine_shape="all"))


@pytest.mark.skipif(not FLAT.exists(), reason="../shared/data is absent")
def test_real_frames_keep_octave_minus_one():
    """The real flat's frames are poor in large features (octave 0 would keep only a third of their locations and
    of their 3-D points): every one is extracted from octave -1, as before the choice existed."""
    from firebim.reconstruct.stage import first_octaves
    frames = sorted(FLAT.glob("*.JPG"))
    assert len(frames) == 11
    assert set(first_octaves(frames, ReconstructParams()).values()) == {-1}


def test_a_part_that_is_not_one_is_refused_naming_it(tmp_path):
    with pytest.raises(ReconstructionError, match="features of f0.jpg: not a readable SfM part"):
        parts.assemble(tmp_path / "d.db", tmp_path, ["f0.jpg"], {"f0.jpg": b"garbage"}, [], ReconstructParams())
    (tmp_path / "x.jpg").write_bytes(b"\xff\xd8 truncated")
    cv2.imwrite(str(tmp_path / "sq.jpg"), np.zeros((64, 64, 3), np.uint8))
    assert parts.extract([tmp_path / "x.jpg", tmp_path / "sq.jpg"], tmp_path / "s", ReconstructParams()) == (
        {}, {"x.jpg": "unreadable image", "sq.jpg": "not 2:1 (64x64)"})
    with pytest.raises(ReconstructionError, match="no features for f9.jpg"):
        parts.match([("f0.jpg", "f9.jpg")], tmp_path, {"f0.jpg": b""}, tmp_path / "s", ReconstructParams())


def test_a_part_is_cached_by_its_frames_and_settings_and_a_damaged_cache_is_recomputed(tmp_path):
    """A survey submitted again reuses its SfM parts (as the one-task path reuses its database): the second run of a
    features task reads the cache; a damaged cache file is computed again, not served; a frame that cannot be read
    gives a part without features (the survey goes on) rather than failing the survey."""
    import logging

    from firebim.reconstruct.service import run
    from firebim.runtime.stage import StageContext
    from firebim.runtime.store import LocalBlobStore
    from firebim.v1 import stages_pb2
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 255, (256, 512, 3), np.uint8), (5, 5), 0)
    ok, jpg = cv2.imencode(".jpg", img)
    store = LocalBlobStore(tmp_path / "store")
    ctx = StageContext(store=store, params={"reconstruct": {"max_image_size_px": 512}}, log=logging.getLogger("t"),
                       work_dir=str(tmp_path / "work"))
    msg = stages_pb2.ReconstructInput(survey_id="s", part="features", frames=[stages_pb2.Frame(
        name="f0.jpg", image=store.put(jpg.tobytes(), "image/jpeg", "f0.jpg"))])
    first = run(msg, ctx).parts[0]
    assert first.count > 100 and first.cpu_seconds > 0
    cache = list((tmp_path / "work" / "parts-cache").glob("*.npz"))
    assert len(cache) == 1
    again = run(msg, ctx).parts[0]
    assert again.blob.sha256 == first.blob.sha256   # the same bytes, cpu_seconds included: read, not recomputed
    cache[0].write_bytes(b"damaged")
    assert run(msg, ctx).parts[0].count == first.count and cache[0].read_bytes() != b"damaged"
    bad = stages_pb2.ReconstructInput(survey_id="s", part="features", frames=[stages_pb2.Frame(
        name="f1.jpg", image=store.put(b"\xff\xd8 truncated", "image/jpeg", "f1.jpg"))])
    out = run(bad, ctx).parts[0]
    assert out.frame == "f1.jpg" and out.count == 0 and not out.blob.sha256


def test_the_coordinators_parts_cover_every_frame_and_every_sequential_pair_once():
    """How the coordinator cuts a survey's SfM (pure): features tasks of `frames_per_part` frames, match tasks of
    as many frames with their partners; every frame extracted once, every pair COLMAP's sequential matching makes
    matched exactly once, each task carrying the features of every frame it needs; a frame whose extraction failed
    is in no pair."""
    from firebim.reconstruct.inputs import MATCH_FRAMES_PER_PART, feature_inputs, match_inputs
    from firebim.v1 import stages_pb2, survey_pb2
    names = [f"frame_{i:04d}.jpg" for i in range(37)]
    ingest = stages_pb2.IngestOutput(frames=[stages_pb2.Frame(name=n, index=i) for i, n in enumerate(reversed(names))])
    req = survey_pb2.SurveyRequest(survey_id="s")
    feats = feature_inputs(req, ingest, 4)
    assert [len(t.frames) for t in feats] == [4] * 9 + [1]
    assert sorted(f.name for t in feats for f in t.frames) == names
    refs = [stages_pb2.SfmPart(kind="features", frame=n, blob={"sha256": "ab" * 32}) for n in names if n != "frame_0005.jpg"]
    tasks = match_inputs(req, ingest, refs, 10, 4)
    kept = [n for n in names if n != "frame_0005.jpg"]
    want = [(n, m) for i, n in enumerate(kept) for m in sequential_partners(kept, i, 10)]
    got = [(p.first, p.second) for t in tasks for p in t.pairs]
    assert sorted(got) == sorted(want) and len(got) == len(set(got))
    for t in tasks:
        need = {n for p in t.pairs for n in (p.first, p.second)}
        assert {f.name for f in t.frames} == need == {p.frame for p in t.features}
        assert len({p.first for p in t.pairs}) <= 4
    # larger match tasks (the default, MATCH_FRAMES_PER_PART): the same pairs, each frame's features loaded into
    # fewer tasks (a task pays for every frame it loads)
    big = match_inputs(req, ingest, refs, 10)
    assert sorted((p.first, p.second) for t in big for p in t.pairs) == sorted(want)
    assert len(big) == -(-len(kept[:-1]) // MATCH_FRAMES_PER_PART)
    assert sum(len(t.frames) for t in big) < 0.8 * sum(len(t.frames) for t in tasks)


@pytest.mark.heavy
# ~2 min in the suite (a full SfM of the demo's walk at 1024 px: at 800 px the loop closes with 5 verified pairs, at
# 640 with none, so it cannot be made cheaper): `make test-all`, so that the default run stays under 15 minutes
# (session 22: 15:01 with it, nothing beside)
@pytest.mark.slow
def test_frames_named_with_spaces_close_their_loop_as_others_do(tmp_path):
    """COLMAP's pairs file splits names at whitespace: frames called "IMG 0001.jpg" silently matched no revisit pair
    (the loop stayed open: 0 verified on this walk, against 40-41 with plain names; session 14). The revisit pass
    renames them inside its database and back in its models. (RANSAC makes the count move by a pair or two.)"""
    from firebim.demo import ensure_scene
    looped = ensure_scene(ROOT / "scenes" / "smoke.yaml")   # the demo's walk comes back along its corridor
    spaced = tmp_path / "frames"
    spaced.mkdir()
    for p in sorted((looped / "frames").glob("*.jpg")):
        (spaced / p.name.replace("_", " ")).symlink_to(p)
    # every pair, as before session 15: the demo's walk is short, and its sequential matches (quadratic offsets) tie
    # the way back to the way out within 3 pairs already, so with the default revisit_min_hops (4) nothing is paired
    res = reconstruct(spaced, tmp_path / "spaced", 1.6, ReconstructParams(max_image_size_px=1024, revisit_min_hops=0))
    assert res.stats["revisit_pairs_verified"] >= 30 and res.stats["revisit_used"], \
        {k: v for k, v in res.stats.items() if "revisit" in k}
    assert all(f.registered for f in res.frames) and all(" " in f.name for f in res.frames)


def test_revisit_pairs_matched_on_the_features_the_walk_saw_again_close_the_loop_for_less(tmp_path):
    """The revisit pass matches each frame on the features its sequential matches verified in 2 pairs or more
    (`revisit_feature_min_pairs`, #17: the matching costs in proportion to the features, and it runs inside the
    survey's one mapping task): a fraction of the frame's features, a fraction of the CPU of matching them all,
    the loop closed all the same (the walk within 1 cm of the all-features closure), and the matches written
    against the frames' own keypoints (their descriptors agree; indices left in the subset's numbering would pair
    unrelated features)."""
    import pycolmap
    from firebim.demo import ensure_scene
    frames = ensure_scene(ROOT / "scenes" / "smoke.yaml") / "frames"   # a walk that comes back along its corridor
    work = tmp_path / "sfm"
    runs = {}
    for min_pairs in (2, 0):   # the same folder: features, sequential matches and first mapping cached
        P = ReconstructParams(max_image_size_px=1024, revisit_min_hops=0, revisit_feature_min_pairs=min_pairs)
        runs[min_pairs] = reconstruct(frames, work, 1.6, P)
        if min_pairs:
            revisit_db = work / "revisit" / "database.db"
            db = pycolmap.Database.open(str(revisit_db))
            try:
                ids = {im.image_id: im.name for im in db.read_all_images()}
                keypoints = np.mean([len(db.read_keypoints(i)) for i in ids])
                pair_ids, geometries = db.read_two_view_geometries()
                descriptors = {i: np.asarray(db.read_descriptors(i).data, np.float32) for i in ids}
            finally:
                db.close()
            order = {n: k for k, n in enumerate(sorted(ids.values()))}
            gaps = []
            for pid, g in zip(pair_ids, geometries):
                a, b = pycolmap.pair_id_to_image_pair(pid)
                inl = np.asarray(g.inlier_matches, np.int64).reshape(-1, 2)
                if abs(order[ids[a]] - order[ids[b]]) > P.overlap and len(inl) >= 15:   # a revisit pair
                    gaps.append(np.linalg.norm(descriptors[a][inl[:, 0]] - descriptors[b][inl[:, 1]], axis=1).mean())
                    shuffled = np.linalg.norm(descriptors[a][inl[:, 0]] - descriptors[b][np.roll(inl[:, 1], 7)], axis=1)
                    assert gaps[-1] < 0.6 * shuffled.mean(), (ids[a], ids[b], gaps[-1], shuffled.mean())
            assert gaps, "no revisit pair verified"
    few, every = runs[2].stats, runs[0].stats
    assert few["revisit_used"] and every["revisit_used"], (few, every)
    assert few["revisit_features_per_frame"] < 0.7 * keypoints, (few["revisit_features_per_frame"], keypoints)
    assert "revisit_features_per_frame" not in every
    # (this short walk repeats half its features; case-two's loop 19 %, matched in 5.8 CPU s against 39.4)
    assert few["revisit_match_cpu_seconds"] < 0.9 * every["revisit_match_cpu_seconds"], \
        (few["revisit_match_cpu_seconds"], every["revisit_match_cpu_seconds"])
    assert few["revisit_pairs_verified"] >= 10, few
    names = [f.name for f in runs[0].frames]
    ca, cb = runs[2].centres(), runs[0].centres()
    A, B = np.array([ca[n] for n in names]), np.array([cb[n] for n in names])
    walk = float(np.sqrt(np.mean(residuals(umeyama(A, B), A, B) ** 2)))
    assert walk < 0.01, f"the two closures differ by {walk * 100:.2f} cm RMS"


def test_the_work_folder_is_kept_within_its_limit_least_recently_used_first(tmp_path):
    """A reconstruct worker's folder (a survey's SfM folder per set of frames, a survey's parts folder, cached
    parts) over its limit loses its least recently used entries until it fits; never the task's own, nor one a
    task of another worker holds (touched within the grace period), nor what a frame's link points at."""
    import os
    import time
    from firebim.reconstruct.service import work_entries
    from firebim.runtime import workdir
    root = tmp_path / "work"
    outside = tmp_path / "frames" / "f.jpg"
    outside.parent.mkdir()
    outside.write_bytes(b"x" * 5_000_000)
    now = time.time()

    def entry(path, mb, hours_ago):
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix:
            path.write_bytes(b"x" * int(mb * 1e6))
        else:
            (path / "sfm").mkdir(parents=True)
            (path / "sfm" / "database.db").write_bytes(b"x" * int(mb * 1e6))
            os.symlink(outside, path / "f.jpg")
        t = now - hours_ago * 3600
        os.utime(path, (t, t))
        return path

    oldest = entry(root / "a1b2", 3, 5)
    older = entry(root / "c3d4", 2, 4)
    parts = entry(root / "parts" / "survey-1", 1, 3)
    cached = entry(root / "parts-cache" / "x.npz", 1, 2)
    held = entry(root / "e5f6", 4, 6)             # the oldest files, but a task holds it
    mine = entry(root / "0a0b", 0.5, 7)           # the task's own
    assert set(work_entries(root)) == {oldest, older, parts, cached, held, mine}
    assert workdir.size_of(oldest) == 3_000_000 + len(str(outside))   # the link, not the frame it points at
    assert workdir.trim(work_entries(root), 0) == []                   # no limit
    with workdir.in_use(held):
        removed = workdir.trim(work_entries(root), 6_000_000, keep={mine}, now=now)
    assert removed == [oldest, older, parts]                           # least recently used first, until it fits
    assert held.exists() and mine.exists() and cached.exists() and outside.stat().st_size == 5_000_000
    # once its task is over, the held folder is used as of then: the next trim removes the cached part first
    later = now + 3600
    assert workdir.trim(work_entries(root), 5_000_000, keep={mine}, now=later) == [cached]
    assert workdir.trim(work_entries(root), 1_000_000, keep={mine}, now=later + 1000) == [held]


def test_a_held_folder_is_safe_from_the_moment_it_is_held_even_before_its_heartbeat_runs(tmp_path, monkeypatch):
    """On a loaded machine the heartbeat thread may not have run when a trim looks (session 18: the suite beside a
    data job failed 2 of 3 times: the trim saw the folder's own six-hour-old time and deleted the held SfM database
    under the task). Being held is marked before the block runs."""
    import os
    import time
    from firebim.runtime import workdir

    class Idle:                      # a heartbeat thread that has not been scheduled yet
        def __init__(self, *a, **k):
            pass

        def start(self):
            pass

        def join(self):
            pass

    monkeypatch.setattr(workdir.threading, "Thread", Idle)
    held = tmp_path / "work" / "e5f6"
    (held / "sfm").mkdir(parents=True)
    (held / "sfm" / "database.db").write_bytes(b"x" * 1_000_000)
    t = time.time() - 6 * 3600
    os.utime(held, (t, t))
    with workdir.in_use(held):
        assert workdir.trim([held], 1, now=time.time()) == []
    assert (held / "sfm" / "database.db").stat().st_size == 1_000_000


def test_a_stuck_sfm_part_is_given_up_in_an_hour_and_a_mapping_in_the_survey_time():
    """All reconstruct tasks share one stage: a part of a few frames that has run an hour is stuck, while a
    survey's mapping (or the whole SfM in one task) may take the survey-sized limit."""
    from firebim.reconstruct.service import PART_TASK_S, SPEC
    from firebim.runtime.stage import SURVEY_TASK_S
    from firebim.v1 import stages_pb2
    assert SPEC.timeout_s(stages_pb2.ReconstructInput(part="features")) == PART_TASK_S == 3600
    assert SPEC.timeout_s(stages_pb2.ReconstructInput(part="matches")) == PART_TASK_S
    assert SPEC.timeout_s(stages_pb2.ReconstructInput(survey_id="s")) == SURVEY_TASK_S == 12 * 3600
