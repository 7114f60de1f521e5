"""The benchmark world's "real" look, the training set built from it, the training campaign's bookkeeping
and the real-photo check (issues 15 and 16)."""
from __future__ import annotations

import hashlib
import importlib.util
import json
import pathlib

import cv2
import numpy as np
import pytest

from firebim.runtime.classes import CLASS_NAMES
from firebim.world.scene import SceneError, load_scene, parse_scene

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _module(path: pathlib.Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def tiny(look="real", **render):
    sc = load_scene(ROOT / "scenes" / "smoke.yaml")
    sc.survey.resolution = (512, 256)
    sc.survey.path_m = [[1.0, 1.1], [5.0, 1.1]]
    sc.survey.spacing_m = 1.0
    sc.render.look = look
    for k, v in render.items():
        setattr(sc.render, k, v)
    return sc


def test_render_section_is_strict():
    base = {"building": {"generate": {"kind": "corridor-loop"}}, "survey": {"path_m": [[1, 1], [2, 1]]}}
    assert parse_scene({**base, "render": {"look": "real", "wall_texture": 0.2}}).render.look == "real"
    with pytest.raises(SceneError, match="render.look 'photoreal' unknown"):
        parse_scene({**base, "render": {"look": "photoreal"}})
    with pytest.raises(SceneError, match="wall_texture must be a number from 0"):
        parse_scene({**base, "render": {"look": "real", "wall_texture": 3}})
    with pytest.raises(SceneError, match="unknown key 'gloss'"):
        parse_scene({**base, "render": {"gloss": 1}})


def test_an_asset_off_every_surface_is_an_error_that_names_it():
    from firebim.world.synth import UnmountedAsset, build_world
    sc = tiny("classic")
    sc.assets[1].position_m = [3.0, 1.1, 1.2]  # the middle of the corridor, a metre from either wall
    with pytest.raises(UnmountedAsset, match=rf"{sc.assets[1].id} at \[3.0, 1.1, 1.2\] is not on a wall: the wall behind it"):
        build_world(sc)
    sc.assets[3].position_m = [2.0, 1.1, 1.0]  # a ceiling class 1.8 m below the ceiling
    placed = build_world(sc, skip_unmounted=True)[5]
    assert len(placed) == len(sc.assets) - 2 and [a.index for a in placed] == list(range(1, len(placed) + 1))


@pytest.mark.parametrize("cls", CLASS_NAMES)
def test_real_assets_stand_on_their_surface_and_vary(cls):
    from firebim.world.assets_real import build_real
    from firebim.world.render import part_mesh, part_transform
    looks = set()
    for seed in range(12):
        m = build_real(cls, np.random.default_rng(seed))
        assert m.cls == cls and min(m.extent) > 0
        lo = np.full(3, np.inf)
        hi = -lo
        for p in m.parts:
            mesh = part_mesh(p)
            mesh.transform(part_transform(p))
            v = np.asarray(mesh.vertices)
            lo, hi = np.minimum(lo, v.min(0)), np.maximum(hi, v.max(0))
        assert lo[2] > -1e-6, f"{cls} seed {seed}: a part is behind its mounting surface ({lo[2]:.4f} m)"
        assert np.allclose((lo[:2] + hi[:2]) / 2, 0, atol=0.01) and abs(hi[2] - m.extent[2]) < 0.01
        looks.add((len(m.parts), round(m.extent[0], 3)))
    assert len(looks) >= 6  # shapes and sizes vary with the seed


def test_real_look_is_lit_glossy_through_a_camera_and_deterministic(tmp_path):
    from firebim.world.synth import synth
    digests = []
    for run in ("a", "b"):
        synth(tiny("real", wall_texture=0.1), tmp_path / run)
        digests.append({p.name: hashlib.sha256(p.read_bytes()).hexdigest()
                        for p in sorted((tmp_path / run / "frames").glob("*.jpg"))})
    assert digests[0] == digests[1] and len(digests[0]) == 5
    synth(tiny("classic"), tmp_path / "classic")
    gt = json.loads((tmp_path / "a" / "gt.json").read_text())
    classic_gt = json.loads((tmp_path / "classic" / "gt.json").read_text())
    assert [a["frames_visible"] > 0 for a in gt["assets"]] == [a["frames_visible"] > 0 for a in classic_gt["assets"]]
    assert sum(a["frames_visible"] > 0 for a in gt["assets"]) >= 8
    real = cv2.imread(str(tmp_path / "a" / "frames" / "frame_0002.jpg")).astype(np.float32)
    classic = cv2.imread(str(tmp_path / "classic" / "frames" / "frame_0002.jpg")).astype(np.float32)
    inst = cv2.imread(str(tmp_path / "a" / "instances" / "frame_0002.png"), cv2.IMREAD_UNCHANGED)
    wall = inst == 0
    # plain paint: far less texture on the walls than the noise walls; the lights make it uneven
    assert cv2.Laplacian(real, cv2.CV_32F)[wall].std() < 0.6 * cv2.Laplacian(classic, cv2.CV_32F)[wall].std()
    assert np.abs(real - classic).mean() > 5


def test_a_floor_can_be_textured_under_plain_walls(tmp_path):
    """Plain painted walls over a vinyl or tiled floor: the floor's own texture (render.floor_texture); absent, the
    floor is as the walls (so scenes written before it render as they did)."""
    from firebim.world.synth import synth
    for name, floor in (("plain", None), ("floor", 1.0)):
        sc = tiny("classic", wall_texture=0.0, floor_texture=floor)
        sc.survey.surveyor = False
        synth(sc, tmp_path / name)
    img = {n: cv2.imread(str(tmp_path / n / "frames" / "frame_0002.jpg"), cv2.IMREAD_GRAYSCALE).astype(np.float32)
           for n in ("plain", "floor")}
    h = img["plain"].shape[0]
    lap = {n: np.abs(cv2.Laplacian(im, cv2.CV_32F)) for n, im in img.items()}
    below, walls = slice(int(0.8 * h), h), slice(int(0.4 * h), int(0.6 * h))   # the floor; around the horizon
    assert lap["floor"][below].mean() > 2 * lap["plain"][below].mean()
    assert np.abs(lap["floor"][walls].mean() - lap["plain"][walls].mean()) < 0.2 * lap["plain"][walls].mean() + 0.5
    with pytest.raises(SceneError, match="floor_texture"):
        parse_scene({**load_scene(ROOT / "scenes" / "smoke.yaml").raw, "render": {"floor_texture": 2}}, "x.yaml")


def test_ceilings_can_be_plain_white_paint_lit_by_the_room_and_nothing_else_changes(tmp_path):
    """Real ceilings are plain white paint about as bright as the walls (the shared flat: ceiling/wall 1.00, fine
    grain a sixth of the walls'), where the real look drew them as the floor: dark and mottled (0.74 over six random
    scenes; tools/measure_ceilings.py). render.ceiling_texture paints the undersides of slabs plain white, and
    ceiling_bounce adds the room's bounce light to what faces down; the walls and floor render as before, and
    without them the frames are what they were."""
    from firebim.world.synth import synth
    runs = {"before": {}, "plain": {"ceiling_texture": 0.0}, "lit": {"ceiling_texture": 0.0, "ceiling_bounce": 0.1}}
    for name, extra in runs.items():
        sc = tiny("real", wall_texture=1.0, floor_texture=1.0, camera=False, **extra)
        sc.survey.surveyor = False
        synth(sc, tmp_path / name)
    img = {n: cv2.imread(str(tmp_path / n / "frames" / "frame_0002.jpg"), cv2.IMREAD_GRAYSCALE).astype(np.float32)
           for n in runs}
    inst = cv2.imread(str(tmp_path / "plain" / "instances" / "frame_0002.png"), cv2.IMREAD_UNCHANGED)
    h = img["plain"].shape[0]
    up = slice(0, int(0.12 * h))
    ceiling = np.zeros_like(inst, bool)
    ceiling[up] = inst[up] == 0
    grain = {n: np.abs(im - cv2.GaussianBlur(im, (0, 0), 4)) for n, im in img.items()}
    assert grain["plain"][ceiling].mean() < 0.5 * grain["before"][ceiling].mean()     # plain paint
    assert img["plain"][ceiling].mean() > 1.1 * img["before"][ceiling].mean()         # white paint
    assert img["lit"][ceiling].mean() > img["plain"][ceiling].mean() + 8              # and lit by the room
    below = slice(h // 2 + 1, h)   # below the horizon no ceiling is seen: the walls and floor there are as they were
    for name in ("plain", "lit"):
        building = inst[below] == 0    # (the assets' undersides do get the bounce light)
        assert np.abs(img[name][below] - img["before"][below])[building].mean() < 0.5, name
    sc = tiny("real", wall_texture=1.0, floor_texture=1.0, camera=False)
    sc.survey.surveyor = False
    synth(sc, tmp_path / "again")
    assert (tmp_path / "again" / "frames" / "frame_0002.jpg").read_bytes() == \
        (tmp_path / "before" / "frames" / "frame_0002.jpg").read_bytes()
    with pytest.raises(SceneError, match="ceiling_texture"):
        parse_scene({**load_scene(ROOT / "scenes" / "smoke.yaml").raw, "render": {"ceiling_texture": -1}}, "x.yaml")
    for bad in ("lots", True, 2.0):
        with pytest.raises(SceneError, match="ceiling_bounce"):
            parse_scene({**load_scene(ROOT / "scenes" / "smoke.yaml").raw, "render": {"ceiling_bounce": bad}}, "x.yaml")
    with pytest.raises(SceneError, match="ceiling_texture"):
        parse_scene({**load_scene(ROOT / "scenes" / "smoke.yaml").raw, "render": {"ceiling_texture": True}}, "x.yaml")


def test_random_scenes_get_plain_ceilings_only_when_asked_and_are_otherwise_the_same():
    """Data v7's plain ceilings come from a stream of their own: a scene drawn with them is the scene drawn without
    them plus its ceilings' paint and bounce light, so v5's and v6's scenes render as they did."""
    from firebim.world.randomscene import CEILING_BOUNCE, random_scene
    for seed in (3, 1007):
        old, new = random_scene(seed, look="real", n_clutter=4), random_scene(seed, look="real", n_clutter=4,
                                                                               plain_ceilings=True)
        assert "ceiling_texture" not in old["render"] and "ceiling_bounce" not in old["render"]
        extra = {k: v for k, v in new["render"].items() if k not in old["render"]}
        assert set(extra) == {"ceiling_texture", "ceiling_bounce", "asset_version"} and extra["asset_version"] == 2
        assert {k: v for k, v in new.items() if k != "render"} == {k: v for k, v in old.items() if k != "render"}
        assert 0.0 <= extra["ceiling_texture"] <= 0.1 and CEILING_BOUNCE[0] <= extra["ceiling_bounce"] <= CEILING_BOUNCE[1]
    assert "ceiling_texture" not in random_scene(3, look="classic", plain_ceilings=True)["render"]


def test_asset_version_2_adds_the_low_profile_smoke_detector_and_version_1_is_as_it_was():
    """The shared flat's one smoke detector is a smooth low dome; the real look drew every detector tall, with
    high-contrast vent slots. Asset version 2 (data v7) draws half of them as low smooth domes; version 1, the
    default, draws what it drew (the same parts for the same seed)."""
    from firebim.world.assets_real import build_real, smoke_detector
    v1 = [build_real("smoke_detector", np.random.default_rng(s)) for s in range(40)]
    same = [smoke_detector(np.random.default_rng(s)) for s in range(40)]
    assert all(a.extent == b.extent and len(a.parts) == len(b.parts) for a, b in zip(v1, same))
    assert min(m.extent[2] for m in v1) > 0.05                     # all tall (base, vented frustum, dome)
    v2 = [build_real("smoke_detector", np.random.default_rng(s), 2) for s in range(40)]
    low = [m for m in v2 if m.extent[2] < 0.04]
    assert 10 <= len(low) <= 30                                    # about half
    for m in low:
        assert 0.10 <= m.extent[0] <= 0.14 and m.cls == "smoke_detector"
        cap = m.parts[0].cap.astype(np.float32)
        assert cap.max() - cap.min() < 60                          # faint detail, no black slots
    tall = [m for m in v2 if m.extent[2] >= 0.04]
    assert tall and min(float(m.parts[1].side.min()) for m in tall) < 150   # the vented style stays too
    assert build_real("sprinkler", np.random.default_rng(3), 2).extent == build_real("sprinkler", np.random.default_rng(3)).extent
    with pytest.raises(SceneError, match="asset_version"):
        parse_scene({**load_scene(ROOT / "scenes" / "smoke.yaml").raw, "render": {"asset_version": 3}}, "x.yaml")


def test_camera_effects_are_seeded_and_visible():
    from firebim.world import camera
    img = np.full((128, 256, 3), 120, np.uint8)
    img[40:60, 100:140] = 255  # a lit panel
    a = camera.apply(img, camera.draw(np.random.default_rng(3)), np.random.default_rng(4))
    b = camera.apply(img, camera.draw(np.random.default_rng(3)), np.random.default_rng(4))
    assert np.array_equal(a, b)
    assert a[70:80, 110:130].mean() > a[110:120, 10:30].mean() - 40  # glow bleeds below the panel
    assert a[100:120, 10:60].std() > 0.5  # sensor noise on a flat grey


@pytest.mark.heavy
def test_training_set_balances_classes_and_validates_on_whole_faces(tmp_path):
    from firebim.world.faces import write_dataset
    doc = write_dataset(tmp_path, 2, seed=5, val_fraction=0.5, crop_px=256, resolution=(1024, 512),
                        spacing_m=5.0, look="real", progress=lambda m: None)
    assert doc["data_version"].startswith("v2") and doc["images"]["train"] > 20 and doc["images"]["val"] > 5
    for split, size in (("train", 256), ("val", 640)):
        imgs = sorted((tmp_path / "images" / split).glob("*.jpg"))
        assert {cv2.imread(str(p)).shape[:2] for p in imgs[:20]} == {(size, size)}
        n = 0
        for lbl in (tmp_path / "labels" / split).glob("*.txt"):
            for line in lbl.read_text().splitlines():
                v = line.split()
                assert 0 <= int(v[0]) < 16 and len(v) >= 7 and len(v) % 2 == 1
                assert all(0.0 <= float(x) <= 1.0 for x in v[1:])
                n += 1
        assert n == sum(doc["instances"][split].values())
    assert doc["train_kinds"]["asset"] > 0 and set(doc["looks"].values()) == {"real"}
    # the validation scenes are the ones val_scene_ids names (tools/train/render_faces.sh SPLIT=val renders them
    # alone): here scene 1 (seed 6); in the campaign's 44-scene sets the last nine
    from firebim.world.faces import DEFAULT_VAL_FRACTION, val_scene_ids
    assert val_scene_ids(2, 0.5) == [1] and val_scene_ids(44) == [40, 41, 42, 43] and val_scene_ids(1, 0.5) == []
    # the render script's default is synth-faces' own (session 22 first took 0.2, and rendered 5 of v7's training
    # scenes as v5's validation ones)
    import argparse
    from firebim.commands import register_stage_commands
    sub = argparse.ArgumentParser().add_subparsers()
    register_stage_commands(sub)
    assert sub.choices["synth-faces"].get_default("val_fraction") == DEFAULT_VAL_FRACTION
    assert {p.name[:3] for p in (tmp_path / "images" / "val").glob("*.jpg")} == {"s6_"}
    assert {p.name[:3] for p in (tmp_path / "images" / "train").glob("*.jpg")} == {"s5_"}


def test_clutter_gives_training_crops_on_busy_patterns_and_leaves_the_scene_otherwise_as_it_was(tmp_path):
    """Real interiors are full of busy patterns the model took for assets (a bedspread for a piping system): the
    v5 data puts textiles, pictures, screens and cabinets in every scene, and faces showing one give crops centred
    on it even when they show assets too. Adding clutter changes nothing else in a scene."""
    from firebim.world.assets import CLUTTER_MOUNT, build_distractor
    from firebim.world.faces import write_dataset
    from firebim.world.randomscene import random_scene
    plain, cluttered = random_scene(11), random_scene(11, n_clutter=5)
    assert cluttered["assets"] == plain["assets"] and cluttered["distractors"][:-5] == plain["distractors"]
    assert {d["kind"] for d in cluttered["distractors"][-5:]} <= set(CLUTTER_MOUNT)
    for kind in CLUTTER_MOUNT:
        m = build_distractor(kind, np.random.default_rng(1))
        front = m.parts[0].front
        assert m.extent[0] >= 0.3 and front is not None and len(np.unique(front.reshape(-1, 3), axis=0)) > 20
    kw = dict(seed=5, crop_px=256, resolution=(1024, 512), spacing_m=5.0, look="real", progress=lambda m: None)
    base = write_dataset(tmp_path / "a", 1, **kw)
    doc = write_dataset(tmp_path / "b", 1, n_clutter=12, clutter_crops=1.0, **kw)
    assert base["data_version"].startswith("v2") and doc["data_version"] == "v5-clutter"
    assert doc["train_kinds"]["hard_negative"] > base["train_kinds"]["hard_negative"] + 5


def test_household_things_in_signal_colours_stand_on_the_floor_or_hang_on_a_wall_and_change_nothing_else():
    """A real flat's false positives were red bags, boxes and towels (hose reels, extinguishers) and a green-and-white
    mop (an exit sign, in 6 faces): v6 scenes put such things in the assets' colours on the floor and the walls.
    Floor things stand on the floor (not at the height asked), red ones are red and green ones green, and adding
    them leaves the rest of the scene (and so the v5 data) as it was."""
    from firebim.world.assets import FLOOR, HOUSEHOLD_MOUNT, build_distractor
    from firebim.world.randomscene import random_scene
    from firebim.world.scene import parse_scene
    from firebim.world.synth import build_world
    plain, household = random_scene(11, n_clutter=3), random_scene(11, n_clutter=3, n_household=12)
    assert household["assets"] == plain["assets"] and household["distractors"][:-12] == plain["distractors"]
    kinds = [d["kind"] for d in household["distractors"][-12:]]
    assert set(kinds) <= set(HOUSEHOLD_MOUNT) and len(set(kinds)) >= 3, kinds
    for seed in range(8):
        for kind, channel in (("red_item", 2), ("green_item", 1)):
            m = build_distractor(kind, np.random.default_rng(seed))
            b, g, r = m.parts[0].colour
            assert (b, g, r)[channel] > max(v for i, v in enumerate((b, g, r)) if i != channel) + 40, (kind, seed)
    *_, others = build_world(parse_scene(household, "household"), skip_unmounted=True)
    on_floor = [o for o in others if HOUSEHOLD_MOUNT.get(o.cls) == FLOOR]
    assert on_floor and all(abs(o.world_from_local[2, 3] - (o.model.extent[1] / 2 + 0.02)) < 0.03 for o in on_floor), \
        [(o.cls, o.world_from_local[2, 3]) for o in on_floor]


def test_crops_go_to_the_classes_seen_least():
    from firebim.world.faces import _pick_targets
    seen = np.zeros(16)
    seen[0] = 1000  # extinguishers seen 1000 times, sprinklers (8) never
    cls_of = {1: 0, 2: 0, 3: 0, 4: 8}
    picks = [_pick_targets([1, 2, 3, 4], cls_of, seen, 1, np.random.default_rng(i))[0] for i in range(200)]
    assert picks.count(4) > 190
    assert _pick_targets([], cls_of, seen, 2, np.random.default_rng(0)) == []
    assert sorted(_pick_targets([1, 4], cls_of, seen, 5, np.random.default_rng(0))) == [1, 4]


def test_campaign_schedule_and_sampling():
    tr = _module(ROOT / "tools" / "train" / "train.py", "firebim_train")

    class A:
        lr0, lr_final, warmup_images, planned_images = 0.01, 0.0005, 1000, 11000
    lrs = [tr.lr_at(i, A) for i in (0, 500, 1000, 6000, 11000, 20000)]
    assert lrs[0] == pytest.approx(0.001) and lrs[1] < lrs[2] == pytest.approx(0.01)
    assert lrs[2] > lrs[3] > lrs[4] == pytest.approx(0.0005) == lrs[5]
    rows = [(f"common{i}.jpg", {0}) for i in range(900)] + [(f"rare{i}.jpg", {8}) for i in range(50)] + \
        [(f"bg{i}.jpg", set()) for i in range(50)]
    pick = tr.balanced_sample(rows, 200, np.random.default_rng(0))
    assert len(pick) == len(set(pick)) == 200
    assert sum(p.startswith("rare") for p in pick) >= 40  # 5 % of the images, about half of the sample
    assert tr.fixed_subset(rows, 10) == tr.fixed_subset(rows, 10) and len(tr.fixed_subset(rows, 10)) == 10


def test_the_curve_forecast_solves_its_fit_for_the_target_and_says_when_the_curve_does_not_rise(tmp_path, capsys):
    """tools/train/forecast.py: rows that rise 0.05 per doubling from 0.45 at 100k give 0.80 at 2^7 x 100k; rows of
    another validation set or before --since are left out; a flat curve predicts nothing; no curve is an error."""
    fc = _module(ROOT / "tools" / "train" / "forecast.py", "firebim_forecast")
    head = "chunk,data_version,image_iterations,train_hours,mask_map50"
    rows = [f"{k},v6-household:1000:44,{n},{n / 20000:.3f},{0.45 + 0.05 * np.log2(n / 100000):.4f}"
            for k, n in enumerate((100000, 140000, 200000, 280000))]
    rows += ["9,v2-real:1000:44,300000,15,0.9", "10,v6-household:1000:44,50000,2.5,0.1"]
    (tmp_path / "curve.csv").write_text("\n".join([head] + rows) + "\n")
    f = fc.forecast(list(__import__("csv").DictReader((tmp_path / "curve.csv").open())), 0.80)
    assert f["rows"] == 4 and f["per_doubling"] == pytest.approx(0.05, abs=1e-3)
    assert f["images"] == pytest.approx(2 ** 7 * 100000, rel=0.01) and f["images_per_hour"] == pytest.approx(20000)
    assert fc.main(["--curve", str(tmp_path / "curve.csv")]) == 0
    out = capsys.readouterr().out
    assert "0.80 predicted at 12," in out and "at the curve's pace of 20,000 image-iterations per training hour" in out
    flat = [f"{k},v6-household:1000:44,{n},{n / 20000:.3f},0.5" for k, n in enumerate((100000, 150000, 200000))]
    (tmp_path / "flat.csv").write_text("\n".join([head] + flat) + "\n")
    assert fc.main(["--curve", str(tmp_path / "flat.csv")]) == 0
    assert "the curve does not rise" in capsys.readouterr().out
    assert fc.main(["--curve", str(tmp_path / "none.csv")]) == 2 and "no learning curve" in capsys.readouterr().err


def test_model_card_credits_the_photos_and_says_what_promoted_it(tmp_path):
    """A dataset whose licence asks for credit is credited in the card, and the card says how the model did
    against the one it replaced (the figures a reviewer needs before trusting the new model)."""
    tr = _module(ROOT / "tools" / "train" / "train.py", "firebim_train")
    (tmp_path / "README.dataset.txt").write_text(
        "# Exit-Sign > 2025-09-07 6:26pm\nhttps://universe.roboflow.com/someone/exit-sign-abc\n\n"
        "Provided by a Roboflow user\nLicense: CC BY 4.0\n")
    assert tr.dataset_credit(tmp_path) == ('"Exit-Sign" by Roboflow user someone, CC BY 4.0, '
                                           "https://universe.roboflow.com/someone/exit-sign-abc")
    assert tr.dataset_credit(tmp_path / "nothing") is None and tr.dataset_credit(None) is None
    fig = {"scenes": {"smoke": {"tp": 12, "fp": 0, "fn": 0}}, "synthetic_counts": {"tp": 12, "fp": 0, "fn": 0},
           "real_counts": {"tp": 25, "fp": 17, "fn": 9},
           "real_scales": {"survey_scale": {"tp": 13, "fp": 11, "fn": 4}}, "real_credit": "Photos by X, CC BY 4.0",
           "real_panoramas": 646}
    old = dict(fig, scenes={"smoke": {"tp": 11, "fp": 1, "fn": 1}}, real_scales={"survey_scale": {"tp": 14, "fp": 12,
                                                                                                 "fn": 3}},
               real_panoramas=890)
    names = list(CLASS_NAMES)
    card = {"model": "m.onnx", "checkpoint": "m.pt", "architecture": "yolov8n-seg", "data_version": "v", "chunks": 1,
            "image_iterations": 10, "imgsz": 320, "train_hours": 0.1, "lr": 0.001, "mask_map50": 0.5,
            "mask_map50_95": 0.2, "box_map50": 0.5, "per_class": {n: 0.5 for n in names}, "val_images": 3,
            "credits": [tr.dataset_credit(tmp_path)],
            "promotion": {"candidate": fig, "bundled": old, "scenes": ["smoke"], "tolerance": 1,
                          "bundled_sha256": "ab" * 32}}
    md = tr.model_card_markdown(card, names)
    assert "Training data: \"Exit-Sign\" by Roboflow user someone, CC BY 4.0" in md
    assert "smoke end to end" in md and "F1 1.000 (TP 12, FP 0, FN 0); before 0.917" in md
    assert "survey scale: TP 13, FP 11, FN 4, recall 0.76, precision 0.54; before TP 14" in md
    assert "Photos: Photos by X, CC BY 4.0." in md and "abababababab" in md
    assert "only asset is one smoke detector): 646 detections on their faces; before 890." in md
    assert "The assets a survey of that flat lists" not in md   # figures from before session 21 have none
    card["promotion"]["candidate"] = dict(fig, real_panoramas_located={"fire_exit_sign": 1})
    card["promotion"]["bundled"] = dict(old, real_panoramas_located={})
    md = tr.model_card_markdown(card, names)
    assert "- The assets a survey of that flat lists: fire_exit_sign 1; before none." in md
    (tmp_path / "images" / "val").mkdir(parents=True)
    (tmp_path / "labels" / "val").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "images" / "val" / "f.jpg"), np.zeros((8, 8, 3), np.uint8))
    (tmp_path / "labels" / "val" / "f.txt").write_text("8 0 0 1 0 1 1\n8 0 0 1 0 1 1\n0 0 0 1 0 1 1\n")
    got = tr.label_instances(tmp_path / "images" / "val", names)
    assert (got["sprinkler"], got["fire_extinguisher"], got["smoke_detector"]) == (2, 1, 0)
    assert "## Promotion" not in tr.model_card_markdown(dict(card, promotion=None), names)


def test_real_photo_check_scores_signs_and_leaves_out_exit_doors(tmp_path):
    ev = _module(ROOT / "tools" / "eval_real.py", "firebim_eval_real")
    (tmp_path / "test" / "images").mkdir(parents=True)
    (tmp_path / "test" / "labels").mkdir(parents=True)
    (tmp_path / "data.yaml").write_text("names: ['exit', 'lit_exit_sign', 'unlit_exit_sign']\n")
    cv2.imwrite(str(tmp_path / "test" / "images" / "a.jpg"), np.zeros((100, 200, 3), np.uint8))
    (tmp_path / "test" / "labels" / "a.txt").write_text(
        "0 0.1 0.5 0.4 0.5 0.4 1.0 0.1 1.0\n1 0.5 0.1 0.7 0.1 0.7 0.2 0.5 0.2\n2 0.8 0.1 0.9 0.1 0.9 0.2 0.8 0.2\n")
    items = ev.load_set(tmp_path, ev.DEFAULT_MAP)
    assert [c for c, _ in items[0][2]] == ["fire_exit_sign", "fire_exit_sign"]  # the door (class exit) is out
    gts = items[0][2]
    dets = [("fire_exit_sign", 0.9, gts[0][1] + 1.0), ("fire_exit_sign", 0.8, np.array([0, 0, 5, 5.0])),
            ("fire_extinguisher", 0.7, np.array([0, 0, 50, 50.0]))]
    r = ev.score([(gts, dets)])
    assert r == {"fire_exit_sign": {"tp": 1, "fp": 1, "fn": 1, "recall": 0.5, "precision": 0.5}}


def test_an_asset_cut_by_a_window_edge_is_one_detection_at_survey_scale():
    """A sign that one 640² window cuts (found there in part, IoU 0.4 with the whole: NMS would keep both and the
    part would count as a false positive) and that the next window sees whole is one detection, the union of
    the two; two signs side by side in one window, and a sign beside an extinguisher, stay apart."""
    ev = _module(ROOT / "tools" / "eval_real.py", "firebim_eval_real")
    whole, part = np.array([400.0, 100, 500, 150]), np.array([400.0, 100, 440, 150])
    out = ev.merge_windows([("fire_exit_sign", 0.8, part), ("fire_exit_sign", 0.7, whole)], [0, 1])
    assert len(out) == 1 and out[0][1] == 0.8 and np.allclose(out[0][2], whole)
    r = ev.score([([("fire_exit_sign", whole)], out)])
    assert (r["fire_exit_sign"]["tp"], r["fire_exit_sign"]["fp"]) == (1, 0)
    same = ev.merge_windows([("fire_exit_sign", 0.8, part), ("fire_exit_sign", 0.7, whole)], [0, 0])
    assert len(same) == 2   # one window's own detections are its NMS's business
    other = ev.merge_windows([("fire_exit_sign", 0.8, part), ("fire_extinguisher", 0.7, whole)], [0, 1])
    assert len(other) == 2


def test_real_panoramas_without_labels_are_counted_face_by_face_as_a_survey_segments_them(tmp_path, capsys):
    """The false-detection check on real panoramas: each 2:1 frame gives the survey's 18 faces, whatever is not a
    panorama is skipped with its name, and a frame with nothing on it gives no detection."""
    ev = _module(ROOT / "tools" / "eval_real.py", "firebim_eval_real")
    cv2.imwrite(str(tmp_path / "blank.jpg"), np.full((512, 1024, 3), 128, np.uint8))
    cv2.imwrite(str(tmp_path / "square.jpg"), np.full((300, 300, 3), 128, np.uint8))
    r = ev.panorama_detections(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), tmp_path, width=1024)
    assert (r["panoramas"], r["faces"], r["detections"], r["by_class"]) == (1, 18, 0, {})
    assert "square.jpg: not a readable 2:1 panorama, skipped" in capsys.readouterr().err


def test_a_marked_real_asset_is_looked_for_on_every_face_that_sees_it(tmp_path):
    """eval-real's marked asset (the flat's smoke detector, FLAT_MARKS): a panorama made from a face of the decoder
    fixture (a rendered face with the bundled model's detections) and marked at its strongest detection's centre is
    found there as that class, from the faces that see the mark; marked on the plain grey around it, nothing is found; and a
    frame of another size than the marks were made on is not looked at."""
    from firebim.split.stage import Layout, faces, pano_to_face
    ev = _module(ROOT / "tools" / "eval_real.py", "firebim_eval_real")
    fx = np.load(ROOT / "tests" / "fixtures" / "decoder_fixture.npz")
    face_img = cv2.imdecode(fx["face0_jpeg"], cv2.IMREAD_COLOR)
    k = int(np.argmax(fx["face0_conf"]))
    box = fx["face0_boxes"][k]
    model = ev.SegmentModel(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), ev.SegmentParams(verifier=""))
    cls = ev.CLASS_NAMES[model.label_of[int(fx["face0_cls"][k])] - 1]
    w, h = 4096, 2048
    spec = next(f for f in faces(Layout()) if f.pitch_deg == 0 and f.yaw_deg == 0)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    i, j, ok = pano_to_face(u, v, w, h, spec)
    pano = np.full((h, w, 3), 128, np.uint8)
    pano[ok] = cv2.remap(face_img, i.astype(np.float32), j.astype(np.float32), cv2.INTER_LINEAR)[ok]
    cv2.imwrite(str(tmp_path / "p.png"), pano)
    centre = ((box[0] + box[2]) / 2, (box[1] + box[3]) / 2)
    at = np.argmin((i - centre[0]) ** 2 + (j - centre[1]) ** 2 + 1e9 * ~ok)
    mark = (int(at % w), int(at // w))
    for where, expect in ((mark, 1), ((w // 2, h // 2 - 700), 0)):
        r = ev.panorama_detections(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), tmp_path, width=w,
                                   verifier="", marks={"class": cls, "size": (w, h), "frames": {"p.png": where}})
        kn = r["known"]
        assert (kn["class"], kn["frames"], kn["on_faces"], kn["found"]) == (cls, 1, 1, expect), kn
        assert (kn["detector_max"] > 0.25) == bool(expect), kn
        assert ev.known_summary(kn).startswith(f"the marked {cls}: found in {expect} of 1 frames")
    r = ev.panorama_detections(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), tmp_path, width=w, verifier="",
                               marks={"class": cls, "size": (2 * w, w), "frames": {"p.png": mark}})
    assert "known" not in r
    # with the bundled verifier: its re-judged score there too, against its own threshold
    r = ev.panorama_detections(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), tmp_path, width=w,
                               marks={"class": cls, "size": (w, h), "frames": {"p.png": mark}})
    kn = r["known"]
    assert kn["threshold"] > 0.25 and (kn["verified_max"] >= kn["threshold"]) == bool(kn["found"]), kn
    assert f"with the verifier at most {kn['verified_max']:.2f}; it needs {kn['threshold']:.2f}" in ev.known_summary(kn)


def test_real_panoramas_that_do_not_reconstruct_say_why_instead_of_locating_nothing(tmp_path):
    """eval-real's located inventory runs the survey's own reconstruction: frames of a blank room give the reason
    the reconstruct stage gives a survey, not an empty inventory that reads as "no false assets"."""
    ev = _module(ROOT / "tools" / "eval_real.py", "firebim_eval_real")
    (tmp_path / "frames").mkdir()
    for k in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"f{k}.jpg"), np.full((512, 1024, 3), 128, np.uint8))
    r = ev.located_assets(str(ROOT / "models" / "firebim-yolov8n-seg.onnx"), tmp_path / "frames",
                          work=tmp_path / "sfm")
    assert set(r) == {"folder", "error"} and r["error"]
    assert "assets" not in r


def test_promotion_gates_on_the_flats_face_detections_and_the_false_assets_a_survey_would_list(tmp_path, monkeypatch,
                                                                                                capsys):
    """tools/promote_check.py: a candidate as good on the scenes and photos is refused when its face detections on
    the real flat are significantly more than the bundled model's (17: 30 refused, 29 not), or when a survey of
    the flat would list more false assets than the bundled model's (a smoke detector is the flat's own asset);
    otherwise promoted."""
    pc = _module(ROOT / "tools" / "promote_check.py", "firebim_promote_check")
    assert [pc.pano_bar(b, 0.05) for b in (0, 17, 890)] == [5, 30, 962]
    for name in ("cand.onnx", "bund.onnx"):
        (tmp_path / name).write_bytes(name.encode())

    def figs(pano, located):
        return {"scenes": {"smoke": {"tp": 12, "fp": 0, "fn": 0}}, "synthetic_counts": {"tp": 12, "fp": 0, "fn": 0},
                "real_counts": {"tp": 23, "fp": 8, "fn": 11}, "real_panoramas": pano,
                "real_panoramas_by_class": {}, "real_panoramas_located": located,
                "real_panoramas_known": {"class": "smoke_detector", "frames": 11, "on_faces": 8, "found": 0,
                                         "detector_median": 0.03, "detector_max": 0.24}}
    for cand_pano, cand_located, expect, says in (
            (30, {"fire_exit_sign": 1}, 1, "candidate 30 detections vs bundled 17 (at most 29"),
            (29, {"fire_exit_sign": 1, "fire_hose_reel": 1}, 1, "false assets 2 vs 1: WORSE"),
            (29, {"fire_exit_sign": 1, "smoke_detector": 1}, 0, "false assets 1 vs 1"),
            (17, {}, 0, "false assets 0 vs 1")):
        monkeypatch.setattr(pc, "figures", lambda model, work, scenes, verifier=None, c=(cand_pano, cand_located):
                            figs(*c) if model.name == "cand.onnx" else figs(17, {"fire_exit_sign": 1}))
        rc = pc.main([str(tmp_path / "cand.onnx"), "--bundled", str(tmp_path / "bund.onnx"), "--scenes", "smoke",
                      "--candidate-verifier", "none", "--bundled-verifier", "none"])
        out = capsys.readouterr().out
        assert rc == expect, out
        assert says in out, out
        assert "located as a survey locates them" in out and "vs bundled 1 (fire_exit_sign 1)" in out
        assert "the flat's smoke detector (shown, not a gate): candidate found in 0 of 11 frames (8 on a face)" in out
        assert ("promote: no" if expect else "promote: yes") in out


def test_model_check_names_the_class_mapping_and_refuses_a_model_without_names(tmp_path, capsys):
    import onnx
    from firebim.cli import main
    bundled = ROOT / "models" / "firebim-yolov8n-seg.onnx"
    assert main(["model", "check", str(bundled), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["classes"]["sprinkler"] == "sprinkler" and doc["classes"]["person"] == "person"
    assert len(doc["sha256"]) == 64 and doc["missing"] == [] and doc["input_px"] == 640
    m = onnx.load(str(bundled))
    del m.metadata_props[:]
    onnx.save(m, str(tmp_path / "nameless.onnx"))
    assert main(["model", "check", str(tmp_path / "nameless.onnx")]) == 2
    err = capsys.readouterr().err
    assert "cannot be used" in err and "no class names in the model metadata" in err


def test_ap_by_size_ignores_the_instances_too_small_to_judge():
    """tools/ap_by_size.py: a detection on an instance under the size asked is neither a hit nor a false alarm,
    and the instance is not counted as missed; a detection of the wrong class or at IoU < 0.5 is a false alarm;
    each instance is taken once, by the best-scoring detection."""
    ab = _module(ROOT / "tools" / "ap_by_size.py", "firebim_ap_by_size")

    def box(x0, y0, x1, y1):
        m = np.zeros((64, 64), bool)
        m[y0:y1, x0:x1] = True
        return m
    big, small = box(10, 10, 40, 40), box(50, 50, 56, 56)
    gts = [(0, big, 30.0), (1, small, 6.0)]
    found = [(0, 0.9, big), (0, 0.8, big), (1, 0.7, small), (1, 0.6, box(10, 10, 40, 40)), (2, 0.5, big)]
    got = ab.match_face(found, gts, 0)
    assert got == [(0, 0.9, True), (0, 0.8, False), (1, 0.7, True), (1, 0.6, False), (2, 0.5, False)]
    got = ab.match_face(found, gts, 8)          # the 6-px instance ignored: its detection leaves the count
    assert got == [(0, 0.9, True), (0, 0.8, False), (1, 0.6, False), (2, 0.5, False)]
    # AP50 over COCO's 101 recall points: one hit then one false alarm for two instances reaches recall 0.5
    assert ab.ap101(np.array([0.9, 0.8]), np.array([True, False]), 2) == pytest.approx(51 / 101)
    assert ab.ap101(np.array([]), np.array([], bool), 3) == 0.0 and np.isnan(ab.ap101(np.array([]), np.array([]), 0))
    # who takes each instance at the kept score, whatever its class: the best-covering detection, or none
    taken = ab.what_took(found, gts, 0.65)
    assert taken == [(0, 0), (1, 1)]
    assert ab.what_took(found, gts, 0.75) == [(0, 0), (1, -1)]
    assert ab.what_took([(2, 0.9, big)], gts, 0.5) == [(0, 2), (1, -1)]
    assert ab.box_iou(np.array([0, 0, 10, 10.]), np.array([5, 0, 15, 10.])) == pytest.approx(50 / 150)
