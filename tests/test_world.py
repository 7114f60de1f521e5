"""The benchmark world: the evaluator reproduces the paper; scenes are deterministic and strict."""
from __future__ import annotations

import hashlib
import json
import pathlib

import numpy as np
import pytest

from firebim.world.evaluate import averages, evaluate_files, row_from_counts
from firebim.world.scene import SceneError, load_scene, parse_scene

ROOT = pathlib.Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data"

# (class, TP, FP, FN, printed P, R, F1 in %)
TABLE5 = [("fire_extinguisher", 3, 0, 3, 100, 50, 67), ("emergency_door_release", 3, 0, 1, 100, 75, 86),
          ("fire_exit_sign", 6, 0, 1, 100, 86, 92), ("fire_door_sign", 8, 1, 1, 90, 90, 90),
          ("smoke_detector", 0, 4, 8, 0, 0, 0), ("fire_call_point", 4, 0, 0, 100, 100, 100)]
TABLE6 = [("fire_extinguisher", 6, 0, 0, 100, 100, 100), ("fire_exit_sign", 18, 2, 1, 90, 95, 92),
          ("fire_alarm", 6, 0, 1, 100, 86, 92), ("emergency_light", 12, 1, 1, 92, 92, 92),
          ("smoke_detector", 16, 2, 11, 89, 59, 71), ("fire_hose_reel", 6, 0, 1, 100, 86, 92),
          ("piping_system", 1, 0, 0, 100, 100, 100), ("sprinkler", 38, 0, 3, 100, 93, 96),
          ("fire_call_point", 6, 0, 0, 100, 100, 100), ("emergency_door_release", 2, 1, 5, 67, 29, 40)]


def pct(v):
    return int(np.floor(100 * v + 0.5))


def rows_of(table):
    return [row_from_counts(c, tp, fp, fn, [0.4] if tp else []) for c, tp, fp, fn, *_ in table]


def test_evaluator_reproduces_table6_exactly():
    rows = rows_of(TABLE6)
    for r, t in zip(rows, TABLE6):
        assert (pct(r.precision), pct(r.recall), pct(r.f1)) == t[4:], r
    a = averages(rows, paper_rounding=True)
    assert (pct(a["precision"]), pct(a["recall"]), pct(a["f1"])) == (94, 84, 88)
    assert sum(t[1] + t[3] for t in TABLE6) == 134  # Table 6's GT column (the text says 124)


def test_evaluator_reproduces_table5_and_names_the_paper_inconsistency():
    rows = rows_of(TABLE5)
    for r, t in zip(rows, TABLE5):
        if r.cls != "fire_door_sign":
            assert (pct(r.precision), pct(r.recall), pct(r.f1)) == t[4:], r
    door = rows[3]
    # 8 TP, 1 FP, 1 FN is 88.9%: the paper prints 90%
    assert (pct(door.precision), pct(door.recall), pct(door.f1)) == (89, 89, 89)
    a = averages(rows, paper_rounding=True)
    assert (pct(a["precision"]), pct(a["recall"])) == (82, 67)
    assert pct(a["f1"]) == 72
    # with the printed 90% for the door sign, the paper-style average is the printed 73%
    printed = [t[6] for t in TABLE5]
    assert int(np.floor(np.mean(printed) + 0.5)) == 73
    assert sum(t[1] + t[3] for t in TABLE5) == 38


def _asset_file(path, assets):
    path.write_text(json.dumps({"schema": "firebim.assets/v1", "units": "m", "assets": assets}))
    return path


def test_evaluating_edited_ground_truth_gives_exact_counts(tmp_path):
    rng = np.random.default_rng(3)
    gt = [{"id": f"g{i}", "class": c, "position_m": rng.uniform(0, 20, 3).round(3).tolist()}
          for i, c in enumerate(["fire_extinguisher"] * 4 + ["smoke_detector"] * 3 + ["sprinkler"] * 2)]
    pred = json.loads(json.dumps(gt))
    moves = {"g0": 0.3, "g4": 0.75, "g7": 1.5}        # the last one beyond the 1 m match radius
    for a in pred:
        if a["id"] in moves:
            a["position_m"][0] += moves[a["id"]]
    pred = [a for a in pred if a["id"] != "g2"]     # removed
    pred.append({"id": "new", "class": "smoke_detector", "position_m": [50.0, 50.0, 2.7]})  # added
    res = evaluate_files(_asset_file(tmp_path / "p.json", pred), _asset_file(tmp_path / "g.json", gt))
    by = {r["class"]: r for r in res["classes"]}
    assert (by["fire_extinguisher"]["tp"], by["fire_extinguisher"]["fp"], by["fire_extinguisher"]["fn"]) == (3, 0, 1)
    assert by["fire_extinguisher"]["distance_m"] == pytest.approx(0.1)
    assert (by["smoke_detector"]["tp"], by["smoke_detector"]["fp"], by["smoke_detector"]["fn"]) == (3, 1, 0)
    assert by["smoke_detector"]["distance_m"] == pytest.approx(0.25)
    assert (by["sprinkler"]["tp"], by["sprinkler"]["fp"], by["sprinkler"]["fn"]) == (1, 1, 1)


def test_evaluator_rejects_unknown_class(tmp_path):
    from firebim.world.evaluate import EvalError
    p = _asset_file(tmp_path / "p.json", [{"class": "fire_hydrant", "position_m": [0, 0, 0]}])
    with pytest.raises(EvalError, match="unknown class 'fire_hydrant'"):
        evaluate_files(p, p)


def test_scene_file_is_strict(tmp_path):
    base = {"building": {"generate": {"kind": "corridor-loop"}}, "survey": {"path_m": [[1, 1], [2, 1]]}}
    parse_scene(base)
    with pytest.raises(SceneError, match="unknown key 'spacing'"):
        parse_scene({**base, "survey": {"path_m": [[1, 1], [2, 1]], "spacing": 0.3}})
    with pytest.raises(SceneError, match="unknown class 'fire_hydrant'"):
        parse_scene({**base, "assets": [{"class": "fire_hydrant", "position_m": [1, 1, 1]}]})
    with pytest.raises(SceneError, match="2:1"):
        parse_scene({**base, "survey": {"path_m": [[1, 1], [2, 1]], "resolution": [100, 100]}})


def tiny_scene(tmp_path, **survey):
    sc = load_scene(ROOT / "scenes" / "smoke.yaml")
    sc.survey.resolution = (256, 128)
    sc.survey.path_m = [[1.0, 1.1], [4.0, 1.1]]
    sc.survey.spacing_m = 1.0
    for k, v in survey.items():
        setattr(sc.survey, k, v)
    return sc


def test_same_seed_same_bytes(tmp_path):
    from firebim.world.synth import synth
    digests = []
    for run in ("a", "b"):
        synth(tiny_scene(tmp_path), tmp_path / run)
        files = sorted(p for p in (tmp_path / run).rglob("*") if p.is_file() and p.name != "stats.json")
        digests.append({str(p.relative_to(tmp_path / run)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files})
    assert digests[0] == digests[1]
    assert len([k for k in digests[0] if k.startswith("frames/")]) == 4
    gt = json.loads((tmp_path / "a" / "gt.json").read_text())
    assert gt["schema"] == "firebim.assets/v1" and len(gt["assets"]) == 12
    stats = json.loads((tmp_path / "a" / "stats.json").read_text())
    assert stats["seconds_per_megapixel"] > 0


def test_a_scene_can_tell_its_survey_a_wrong_camera_height(tmp_path):
    """A surveyor's guess of the camera height, as a benchmark (scenes/shared/fzk-haus-survey-guess.yaml): the
    frames are rendered at the true height and the survey is given the stated one."""
    import yaml
    from firebim.demo import camera_height
    from firebim.world.synth import synth
    raw = yaml.safe_load((ROOT / "scenes" / "smoke.yaml").read_text())
    raw["survey"].update(resolution=[256, 128], path_m=[[1.0, 1.1], [4.0, 1.1]], spacing_m=1.0, camera_height_m=1.6,
                         stated_camera_height_m=1.5)
    synth(parse_scene(raw, "guess.yaml", str(ROOT / "scenes"), "guess"), tmp_path / "guess")
    z = [np.array(f["world_from_camera"])[2, 3] for f in json.loads((tmp_path / "guess" / "poses.json").read_text())["frames"]]
    assert abs(np.median(z) - 1.6) < 0.05, z
    assert camera_height(tmp_path / "guess") == 1.5
    (tmp_path / "told").mkdir()
    (tmp_path / "told" / "scene.yaml").write_text("survey: {path_m: [[1, 1], [2, 1]], camera_height_m: 1.7}\n")
    assert camera_height(tmp_path / "told") == 1.7


def test_assets_are_mounted_on_surfaces_and_visible(tmp_path):
    from firebim.world.synth import synth
    import cv2
    sc = load_scene(ROOT / "scenes" / "smoke.yaml")
    sc.survey.resolution = (512, 256)
    synth(sc, tmp_path / "s")
    gt = {a["id"]: a for a in json.loads((tmp_path / "s" / "gt.json").read_text())["assets"]}
    # wall-mounted extinguisher on the south outer wall (y = 0) faces +y; the smoke detector hangs at the ceiling
    ext = gt["a000"]
    assert abs(ext["position_m"][1] - ext["extent_m"][2] / 2) < 0.02 and ext["normal"][1] > 0.99
    smoke = gt["a003"]
    assert 2.7 < smoke["position_m"][2] < 2.8
    assert all(a["frames_visible"] > 0 for a in gt.values())
    inst = cv2.imread(str(tmp_path / "s" / "instances" / "frame_0004.png"), cv2.IMREAD_UNCHANGED)
    assert inst.dtype == np.uint16 and (inst == 65535).sum() > 0  # the surveyor is rendered


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is absent")
@pytest.mark.parametrize("model,storey,path", [
    ("AC20-FZK-Haus.ifc", "Erdgeschoss", [[2.0, 5.0], [8.0, 5.0]]),
    ("duplex.ifc", None, [[1.5, -15.0], [5.5, -15.0]]),
])
@pytest.mark.heavy
def test_real_models_render(tmp_path, model, storey, path):
    from firebim.world.synth import synth
    import cv2
    raw = {"building": {"ifc": str(SHARED / "ifc" / model), **({"storey": storey} if storey else {})},
           "survey": {"path_m": path, "spacing_m": 2.0, "resolution": [256, 128], "surveyor": False}}
    sc = parse_scene(raw, "test", str(tmp_path))
    stats = synth(sc, tmp_path / "out")
    assert stats["frames"] >= 3
    img = cv2.imread(str(tmp_path / "out" / "frames" / "frame_0000.jpg"))
    # the camera is inside the building: most rays hit geometry (misses render as a flat sky colour)
    sky = (np.abs(img.astype(int) - [235, 225, 215]).sum(axis=2) < 6).mean()
    assert sky < 0.5 and img.std() > 10


def test_two_runs_needing_one_scene_render_it_once(tmp_path):
    """Two runs (or two test processes) asking for the same uncached scene at once: one renders it, the other
    says it waits and then uses those frames, instead of both writing the same files under each other."""
    import os
    import subprocess
    import sys
    import yaml
    scene = yaml.safe_load((ROOT / "scenes" / "smoke.yaml").read_text())
    scene["survey"].update(resolution=[512, 256], path_m=[[1.0, 1.1], [6.0, 1.1]], spacing_m=0.5)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(scene))
    env = {**os.environ, "FIREBIM_CACHE": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT)}
    code = f"from firebim.demo import ensure_scene; import pathlib; print(ensure_scene(pathlib.Path({str(path)!r})))"
    runs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True) for _ in range(2)]
    out = [p.communicate(timeout=300) for p in runs]
    assert all(p.returncode == 0 for p in runs), out
    said = [err for _, err in out]
    assert sum("rendering into" in e for e in said) == 1, said
    assert sum("waiting" in e or "cached in" in e for e in said) == 1, said
    d = pathlib.Path(out[0][0].strip())
    assert out[1][0].strip() == str(d) and (d / "gt.json").exists() and len(list((d / "frames").glob("*.jpg"))) == 11
