"""Triangulation of detections: neighbouring instances of one class stay separate; with perfect masks and
poses it finds every asset within centimetres."""
from __future__ import annotations

import json

import numpy as np
import pytest

from firebim.cluster.triangulate import instance_rays, triangulate
from firebim.project.stage import FrameView
from firebim.world.evaluate import averages, match
from firebim.world.oracle import gt_masks
from firebim.world.scene import parse_scene
from firebim.world.synth import synth


@pytest.fixture(scope="module")
def pair_scene(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    raw = {"building": {"generate": {"kind": "corridor-loop", "length_m": 12.0, "depth_m": 8.0, "rooms": 2}},
           "survey": {"path_m": [[1.0, 1.1], [10.0, 1.1]], "spacing_m": 0.5, "resolution": [1024, 512],
                      "surveyor": True},
           "assets": [{"class": "fire_extinguisher", "position_m": [4.0, 0.1, 0.7], "facing_deg": 90},
                      {"class": "fire_extinguisher", "position_m": [4.5, 0.1, 0.7], "facing_deg": 90},
                      {"class": "sprinkler", "position_m": [6.0, 1.1, 2.7]},
                      {"class": "sprinkler", "position_m": [7.0, 1.1, 2.7]},
                      {"class": "smoke_detector", "position_m": [8.0, 0.8, 2.7]}],
           "seed": 5}
    synth(parse_scene(raw, "pair"), d)
    return d


def test_paired_extinguishers_and_sprinkler_rows_stay_separate(pair_scene):
    d = pair_scene
    poses = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((d / "poses.json").read_text())["frames"]}
    masks = gt_masks(d)
    views = [FrameView(n, poses[n], masks[n][0]) for n in sorted(poses)]
    rays = [r for n in sorted(poses) for r in instance_rays(n, poses[n], masks[n][1], masks[n][2])]
    inst = triangulate(rays, views)
    ext = sorted(a.centroid_m[0] for a in inst if a.class_name == "fire_extinguisher")
    assert len(ext) == 2 and abs(ext[1] - ext[0] - 0.5) < 0.1
    spr = [a for a in inst if a.class_name == "sprinkler"]
    assert len(spr) == 2
    gt = json.loads((d / "gt.json").read_text())["assets"]
    rows, pairs = match([{"id": str(i), "class": a.class_name, "position_m": a.centroid_m.tolist()}
                         for i, a in enumerate(inst)], gt)
    avg = averages(rows)
    assert avg["f1"] == 1.0 and avg["distance_m"] < 0.1
    assert all(a.frames for a in inst)  # every asset names the frames that support it


def test_paired_extinguishers_stay_two_where_a_recogniser_joins_them_from_afar(pair_scene):
    """Seen from more than 2.5 m along the wall, two extinguishers 0.5 m apart overlap, and a recogniser
    gives one mask for both (case-two's pairs): those frames' rays go between them and to the first asset
    found. The second is still kept, because its rays from near by, from either side, fix it on their own;
    without that rule (min_free_angle_deg=0) it is lost."""
    from firebim.cluster.triangulate import TriangulationParams
    d = pair_scene
    poses = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((d / "poses.json").read_text())["frames"]}
    masks = gt_masks(d)
    a, b = np.array([4.0, 0.1, 0.7]), np.array([4.5, 0.1, 0.7])
    joined = 0
    for n in sorted(poses):
        classes, inst_map, labels = masks[n]
        if np.linalg.norm(poses[n][:3, 3] - (a + b) / 2) < 2.5:
            continue
        rays = instance_rays(n, poses[n], inst_map, labels)
        to = [min(rays, key=lambda r: np.linalg.norm(np.cross(t - r.origin, r.direction))) for t in (a, b)]
        if to[0].instance != to[1].instance:
            inst_map = np.where(inst_map == to[1].instance, to[0].instance, inst_map)
            masks[n] = (classes, inst_map, labels)
            joined += 1
    assert joined >= 6
    views = [FrameView(n, poses[n], masks[n][0]) for n in sorted(poses)]
    rays = [r for n in sorted(poses) for r in instance_rays(n, poses[n], masks[n][1], masks[n][2])]

    def extinguishers(params):
        return sorted((x.centroid_m for x in triangulate(rays, views, params) if x.class_name == "fire_extinguisher"),
                      key=lambda p: p[0])
    found = extinguishers(TriangulationParams())
    assert len(found) == 2, found
    assert np.linalg.norm(found[0] - a) < 0.1 and np.linalg.norm(found[1] - b) < 0.1
    assert len(extinguishers(TriangulationParams(min_free_angle_deg=0))) == 1


def test_surface_rays_put_a_wall_sign_on_the_wall(tmp_path):
    """Rays from five camera positions to a sign on the corridor wall: the asset (triangulated 15 cm
    in front of the wall) is moved onto the wall where the rays meet it; other classes stay."""
    from firebim.runtime.similarity import Similarity
    from firebim.bim_writer.stage import place_on_surfaces
    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import Generate
    ifc = tmp_path / "m.ifc"
    corridor_loop(Generate(length_m=14.0, depth_m=8.0, rooms=2)).write(str(ifc))
    target = np.array([5.0, 0.0, 1.7])            # on the south corridor wall's inner face (y = 0)
    cams = np.array([[x, 1.1, 1.6] for x in (2.5, 3.5, 4.5, 5.5, 6.5)])
    d = target - cams
    rays = np.concatenate([cams, d / np.linalg.norm(d, axis=1, keepdims=True)], 1)
    sign = {"class": "fire_door_sign", "position_m": (target + [0, 0.15, 0]).tolist(), "rays": rays,
            "method": "triangulation"}
    ext = {"class": "fire_extinguisher", "position_m": [3.0, 0.2, 0.7], "rays": rays, "method": "triangulation"}
    ident = Similarity(1.0, np.eye(3), np.zeros(3))
    assert place_on_surfaces(str(ifc), [sign, ext], ident, {"fire_door_sign"}) == 1
    # the sign's centre: on the wall plus half its 5 mm depth, towards the corridor
    assert np.linalg.norm(np.subtract(sign["position_m"], target + [0, 0.0025, 0])) < 0.005
    assert sign["method"] == "surface-rays"
    assert ext["position_m"] == [3.0, 0.2, 0.7] and ext["method"] == "triangulation"
    # rays that meet no surface near the asset leave it where triangulation put it
    far = {"class": "fire_door_sign", "position_m": [5.0, 1.1, 1.0], "rays": rays, "method": "triangulation"}
    assert place_on_surfaces(str(ifc), [far], ident, {"fire_door_sign"}) == 0 and far["position_m"] == [5.0, 1.1, 1.0]


def test_point_vote_arbitrates_a_class_confusion_on_one_asset(pair_scene):
    """A recogniser that calls one of the paired extinguishers a hose reel in every third frame:
    triangulation alone reports a hose reel where there is none; with the project stage's point
    labels arbitrating, the hose reel goes, and the neighbour 0.5 m away (same class) stays."""
    from firebim.cluster.triangulate import arbitrate
    from firebim.project.stage import project_labels
    from firebim.runtime.classes import CLASS_NAMES
    d = pair_scene
    poses = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((d / "poses.json").read_text())["frames"]}
    masks = gt_masks(d)
    ext, reel = CLASS_NAMES.index("fire_extinguisher") + 1, CLASS_NAMES.index("fire_hose_reel") + 1
    target = np.array([4.0, 0.1, 0.7])
    confused = 0
    for k, n in enumerate(sorted(poses)):
        if k % 3:
            continue
        classes, inst_map, labels = masks[n]
        to_target = [r for r in instance_rays(n, poses[n], inst_map, labels)
                     if r.label == ext and np.linalg.norm(np.cross(target - r.origin, r.direction)) < 0.1]
        if not to_target:
            continue
        iid = to_target[0].instance
        classes = classes.copy()
        classes[inst_map == iid] = reel
        masks[n] = (classes, inst_map, {**labels, iid: reel})
        confused += 1
    assert confused >= 5
    views = [FrameView(n, poses[n], masks[n][0]) for n in sorted(poses)]
    rays = [r for n in sorted(poses) for r in instance_rays(n, poses[n], masks[n][1], masks[n][2])]
    plain = triangulate(rays, views)
    assert any(a.class_name == "fire_hose_reel" for a in plain)
    # the points an SfM finds on the assets' textured fronts, labelled by the (real) weighted vote
    gt = json.loads((d / "gt.json").read_text())["assets"]
    rng = np.random.default_rng(0)
    xyz = np.concatenate([np.array(a["position_m"]) + rng.normal(0, 0.03, (40, 3)) for a in gt])
    labels, _ = project_labels(xyz, views)
    kept, dropped = arbitrate(plain, xyz, labels)
    assert [a.class_name for a in dropped] == ["fire_hose_reel"] * len(dropped) and dropped
    assert not any(a.class_name == "fire_hose_reel" for a in kept)
    ext_x = sorted(a.centroid_m[0] for a in kept if a.class_name == "fire_extinguisher")
    assert len(ext_x) == 2 and abs(ext_x[1] - ext_x[0] - 0.5) < 0.1
    # the ceiling assets have no labelled point near them in a sparse cloud: they stand
    far = [i for i, a in enumerate(gt) if a["class"] in ("sprinkler", "smoke_detector")]
    keep_idx = np.concatenate([np.arange(40 * i, 40 * i + 40) for i in range(len(gt)) if i not in far])
    kept2, _ = arbitrate(plain, xyz[keep_idx], labels[keep_idx])
    assert sum(a.class_name in ("sprinkler", "smoke_detector") for a in kept2) == 3
