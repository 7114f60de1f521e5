"""`firebim train`: a user's YOLO dataset (e.g. a Roboflow export) becomes a training set with our classes."""
from __future__ import annotations

import json
import pathlib

import cv2
import numpy as np
import pytest

from firebim.usertrain import TrainDataError, build_dataset, map_classes

SHARED = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "exit-signs-ccby"


def roboflow_export(root: pathlib.Path) -> pathlib.Path:
    """A detection export laid out as Roboflow writes it (data.yaml paths '../train/images')."""
    for split in ("train", "valid"):
        (root / split / "images").mkdir(parents=True)
        (root / split / "labels").mkdir(parents=True)
        for i in range(3):
            cv2.imwrite(str(root / split / "images" / f"{split}{i}.jpg"), np.full((64, 96, 3), 80 * i, np.uint8))
            (root / split / "labels" / f"{split}{i}.txt").write_text("0 0.5 0.5 0.2 0.4\n1 0.2 0.2 0.1 0.1\n3 0.7 0.7 0.1 0.1\n")
    (root / "data.yaml").write_text("train: ../train/images\nval: ../valid/images\nnc: 4\n"
                                    "names: ['Fire_Extinguisher', 'exit', 'person', 'Sprinkler Head']\n")
    return root


def test_roboflow_detection_export_becomes_our_classes_as_polygons(tmp_path):
    doc = build_dataset(roboflow_export(tmp_path / "rf"), tmp_path / "ds")
    assert doc["class_map"] == {"Fire_Extinguisher": "fire_extinguisher", "person": "person",
                                "Sprinkler Head": "sprinkler"}
    assert doc["left_out"] == ["exit"] and doc["images"] == {"train": 3, "val": 3}
    lines = (tmp_path / "ds" / "labels" / "train" / "u00000_train0.txt").read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == ["0", "8"]  # extinguisher, sprinkler; the exit door is out
    box = np.array(lines[0].split()[1:], float).reshape(-1, 2)
    assert box.min(0).tolist() == pytest.approx([0.4, 0.3]) and box.max(0).tolist() == pytest.approx([0.6, 0.7])
    img = tmp_path / "ds" / "images" / "train" / "u00000_train0.jpg"
    assert img.is_symlink() and cv2.imread(str(img)).shape == (64, 96, 3)
    assert "names:\n  0: fire_extinguisher" in (tmp_path / "ds" / "data.yaml").read_text()
    assert json.loads((tmp_path / "ds" / "counts.json").read_text())["instances"]["val"]["sprinkler"] == 3


def test_a_map_table_keeps_or_drops_classes_and_bad_targets_are_named(tmp_path):
    mapping, dropped = map_classes(["exit", "Fire_Extinguisher"], {"exit": "fire_exit_sign", "Fire_Extinguisher": None})
    assert mapping == {0: 1} and dropped == ["Fire_Extinguisher"]
    with pytest.raises(TrainDataError, match="'exit' -> 'door': not one of"):
        map_classes(["exit"], {"exit": "door"})
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "data.yaml").write_text("train: images\nnames: ['chair', 'table']\n")
    with pytest.raises(TrainDataError, match=r"none of its classes \(chair, table\) maps to a Fire-ART id"):
        build_dataset(tmp_path / "bad", tmp_path / "out")
    with pytest.raises(TrainDataError, match="no data.yaml"):
        build_dataset(tmp_path / "nothing", tmp_path / "out")


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is absent")
def test_the_licensed_exit_sign_photos_convert(tmp_path):
    doc = build_dataset(SHARED, tmp_path / "ds")
    assert doc["left_out"] == ["exit"]  # that set's 'exit' is the exit door
    assert doc["images"]["train"] + doc["images"]["val"] == 57
    assert doc["instances"]["train"]["fire_exit_sign"] + doc["instances"]["val"]["fire_exit_sign"] == 56


def test_survey_scale_composites_put_a_real_sign_at_survey_size_on_a_rendered_crop():
    """tools/train/mix_data.py's survey pastes: the photo's sign lands 40-120 px across, inside the crop, with
    its pixels where its label says; the rendered crop's assets the photo covers lose their labels."""
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "mix_data", pathlib.Path(__file__).resolve().parents[1] / "tools" / "train" / "mix_data.py")
    mix = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mix)
    photo = np.full((240, 200, 3), 200, np.uint8)
    photo[100:130, 60:120] = (0, 255, 0)                   # a green sign 60 px wide
    photo_lbl = f"1 {60 / 200} {100 / 240} {120 / 200} {100 / 240} {120 / 200} {130 / 240} {60 / 200} {130 / 240}\n"
    bg = np.full((320, 320, 3), 40, np.uint8)
    bg_lbl = "0 0.02 0.02 0.06 0.02 0.06 0.06 0.02 0.06\n6 0.5 0.5 0.1 0.1\n"  # a corner extinguisher; a centre box (YOLO box line)
    rng = np.random.default_rng(3)
    kept_corner = dropped_centre = 0
    for _ in range(30):
        made = mix.survey_paste(photo, photo_lbl, bg, bg_lbl, rng)
        assert made is not None
        img, text = made
        lines = [ln.split() for ln in text.splitlines() if ln.strip()]
        signs = [np.array(v[1:], float).reshape(-1, 2) * 320 for v in lines if v[0] == "1"]
        assert len(signs) == 1
        lo, hi = signs[0].min(0), signs[0].max(0)
        assert 40 - 1 <= (hi - lo).max() <= 120 + 1
        assert (lo >= 0).all() and (hi <= 320).all()
        inner = img[int(lo[1]) + 2:int(hi[1]) - 2, int(lo[0]) + 2:int(hi[0]) - 2].reshape(-1, 3)
        assert len(inner) and np.median(inner, 0).tolist() == [0, 255, 0]   # the label is on the sign
        kept_corner += any(v[0] == "0" for v in lines)
        centre = any(v[0] == "6" for v in lines)
        covered = (img[150:170, 150:170] != 40).any()
        dropped_centre += covered and not centre
        assert not centre or not (img[144:176, 144:176] != 40).all()   # a wholly covered asset keeps no label
    assert kept_corner > 0 and dropped_centre > 0


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data is absent")
def test_a_campaign_dataset_joins_more_rendered_training_crops_but_keeps_its_own_validation(tmp_path):
    """mix_data --also: v6 is v5 plus the household scenes' training crops; validation stays v5's faces (the
    learning curve stays comparable), and a crop name in both folders is refused, naming the folder."""
    import importlib.util
    import json
    spec = importlib.util.spec_from_file_location(
        "mix_data", pathlib.Path(__file__).resolve().parents[1] / "tools" / "train" / "mix_data.py")
    mix = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mix)

    def faces(name, stems, val):
        d = tmp_path / name
        for split, names in (("train", stems), ("val", val)):
            (d / "images" / split).mkdir(parents=True)
            (d / "labels" / split).mkdir(parents=True)
            for s in names:
                cv2.imwrite(str(d / "images" / split / f"{s}.jpg"), np.full((320, 320, 3), 90, np.uint8))
                (d / "labels" / split / f"{s}.txt").write_text("0 0.4 0.4 0.6 0.4 0.6 0.6 0.4 0.6\n")
        (d / "counts.json").write_text(json.dumps({"data_version": "test", "seed": len(name),
                                                   "images": {"train": len(stems), "val": len(val)}}))
        return d
    v5 = faces("v5", ["s1_a", "s1_b"], ["s2_v"])
    hh = faces("hh", ["s8_a", "s8_b", "s8_c"], ["s9_v"])
    doc = mix.mix(v5, SHARED, tmp_path / "v6", 1, "v6-household", also=[hh])
    train = {p.name for p in (tmp_path / "v6" / "images" / "train").iterdir()}
    assert {"s1_a.jpg", "s8_c.jpg"} <= train and sum(n.startswith("real") for n in train) == 40
    assert sorted(p.name for p in (tmp_path / "v6" / "images" / "val").iterdir()) == ["s2_v.jpg"]
    assert (tmp_path / "v6" / "labels" / "train" / "s8_c.txt").is_file()
    assert doc["data_version"] == "v6-household" and doc["also"][0]["images"] == 3
    assert doc["images"]["train"] == 2 + 40 + 3
    clash = faces("clash", ["s1_a"], [])
    with pytest.raises(mix.TrainDataError, match="clash.*s1_a.jpg"):
        mix.mix(v5, SHARED, tmp_path / "v6b", 1, "v6", also=[clash])
    # a new look's data (v7: v5's scenes re-rendered) keeps validating on the faces the curve has (--val-from)
    v7r = faces("v7r", ["s1_a", "s1_b"], ["s2_v", "s3_v"])
    doc = mix.mix(v7r, SHARED, tmp_path / "v7", 1, "v7-ceilings", val_from=v5)
    val = sorted((tmp_path / "v7" / "images" / "val").iterdir())
    assert [p.name for p in val] == ["s2_v.jpg"] and val[0].resolve() == (v5 / "images" / "val" / "s2_v.jpg").resolve()
    assert (tmp_path / "v7" / "labels" / "val" / "s2_v.txt").resolve().parent == (v5 / "labels" / "val").resolve()
    assert (tmp_path / "v7" / "images" / "train" / "s1_a.jpg").resolve().parent == (v7r / "images" / "train").resolve()
    assert doc["images"]["val"] == 1 and doc["validation_from"] == str(v5.resolve())
