"""Careless and hostile input refused up front, with the input named (issue 20, first part)."""
from __future__ import annotations

import pathlib

import cv2
import numpy as np
import pytest

from firebim.cli import main

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def model_ifc(tmp_path_factory):
    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import load_scene
    d = tmp_path_factory.mktemp("ifc")
    corridor_loop(load_scene(ROOT / "scenes" / "smoke.yaml").building.generate, 0).write(str(d / "model.ifc"))
    data = (d / "model.ifc").read_bytes()
    (d / "half.ifc").write_bytes(data[:len(data) // 2])
    (d / "notes.ifc").write_text("meeting notes, not a model\n")
    return d


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    for i in range(3):
        cv2.imwrite(str(d / f"f{i}.jpg"), np.random.default_rng(i).integers(0, 255, (256, 512, 3), np.uint8))
    return d


def test_a_truncated_ifc_is_refused_everywhere_it_enters(model_ifc, tmp_path, capsys):
    from firebim.bim_writer.writer import EnrichError, enrich
    from firebim.portfolio.store import PortfolioError, read_storeys
    from firebim.runtime.ifcmodel import ModelError, open_model
    half = model_ifc / "half.ifc"
    with pytest.raises(ModelError, match="half.ifc: the file is cut short"):
        open_model(str(half))
    with pytest.raises(EnrichError, match="cut short"):
        enrich(str(half), str(tmp_path / "out.ifc"), [], "s1")
    assert not (tmp_path / "out.ifc").exists()
    with pytest.raises(PortfolioError, match="hq.ifc: the file is cut short"):
        read_storeys(half.read_bytes(), "hq.ifc")
    with pytest.raises(ModelError, match="notes.ifc: not an IFC file"):
        open_model(str(model_ifc / "notes.ifc"))
    open_model(str(model_ifc / "model.ifc"))  # the whole file still opens
    (tmp_path / "a.json").write_text('{"schema": "firebim.assets/v1", "units": "m", "assets": []}')
    assert main(["enrich", "--ifc", str(half), "--assets", str(tmp_path / "a.json"), "--out",
                 str(tmp_path / "o.ifc")]) == 2
    assert "half.ifc: the file is cut short" in capsys.readouterr().err and not (tmp_path / "o.ifc").exists()


def test_nonsense_survey_options_are_refused_before_any_work(model_ifc, frames, tmp_path, capsys):
    from firebim.runtime.surveys import option_problems
    assert option_problems(1.6, 3.0) == []
    assert "sample_fps -1.0" in option_problems(sample_fps=-1.0)[0]
    assert "camera height nan m" in option_problems(camera_height_m=float("nan"))[0]
    rc = main(["run", "--in-process", "--frames", str(frames), "--ifc", str(model_ifc / "model.ifc"),
               "--out", str(tmp_path / "o"), "--sample-fps", "-1"])
    err = capsys.readouterr().err
    assert rc == 2 and "sample_fps -1.0 is outside 0.05-60 frames per second" in err
    rc = main(["run", "--in-process", "--frames", str(frames), "--ifc", str(model_ifc / "model.ifc"),
               "--out", str(tmp_path / "o"), "--camera-height-m", "nan"])
    assert rc == 2 and "camera height nan m is not a hand-held height" in capsys.readouterr().err


def test_video_sampling_refuses_a_rate_that_never_advances(tmp_path):
    from firebim.ingest.stage import IngestParams, ingest_video
    from firebim.world.synth import write_video
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"frame_{i:04d}.jpg"), np.full((128, 256, 3), 60 * i, np.uint8))
    write_video(tmp_path, tmp_path / "v.mp4")
    with pytest.raises(ValueError, match="walk.mp4: sample_fps -1 must be a positive number"):
        ingest_video(str(tmp_path / "v.mp4"), IngestParams(sample_fps=-1), "walk.mp4")


def test_stage_commands_bound_their_numbers(frames, tmp_path, capsys):
    assert main(["split", str(frames / "f0.jpg"), "--out", str(tmp_path / "faces"), "--res", "30000"]) == 2
    assert "--res 30000: a face side from 64 to 4096 px" in capsys.readouterr().err
    assert not (tmp_path / "faces").exists()
    assert main(["reconstruct", str(frames), "--out", str(tmp_path / "r"), "--camera-height-m", "nan"]) == 2
    assert "camera height nan m" in capsys.readouterr().err
    # the settings a refusal names are taken as a stack's config takes them, and checked before any work
    base = ["reconstruct", str(frames), "--out", str(tmp_path / "r")]
    assert main(base + ["--set", "stage.reconstruct.require_flor=false"]) == 2
    err = capsys.readouterr().err
    assert "unknown key 'stage.reconstruct.require_flor'" in err and "require_floor" in err
    assert main(base + ["--set", "stage.segment.score_threshold=0.3"]) == 2
    assert "--set stage.segment: firebim reconstruct takes stage.reconstruct.* settings only" in capsys.readouterr().err
    assert main(base + ["--set", "stage.reconstruct.estimate_affine_shape=some"]) == 2
    assert "estimate_affine_shape: 'some' is not 'off', 'poor' or 'all'" in capsys.readouterr().err
    # (the revisit pass's choice runs after the mapping: a typo in it is refused before the features)
    assert main(base + ["--set", "stage.reconstruct.revisit_close=bundel"]) == 2
    assert "revisit_close: 'bundel' is neither 'bundle' nor 'remap'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_inbox_refuses_a_sampling_rate_that_would_hang_ingest(frames, tmp_path):
    import shutil
    from firebim.portfolio.intake import UploadError, check
    up = tmp_path / "walk"
    shutil.copytree(frames, up)
    (up / "survey.yaml").write_text("sample_fps: -1\n")
    with pytest.raises(UploadError, match="survey.yaml: sample_fps -1.0 is outside"):
        check("hq", up, "x", decode=False)


def _walk():
    """A gravity-aligned metric reconstruction of an L-shaped walk (reconstruction frame = model turned 37°
    and moved), and the frames' true model positions."""
    a = np.radians(37.0)
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    true_c = np.stack([np.linspace(1, 22, 40), np.full(40, 1.1), np.full(40, 1.6)], 1)
    true_c[20:, 0], true_c[20:, 1] = 22.9, np.linspace(1.1, 9.0, 20)
    names = [f"frame_{i:04d}" for i in range(40)]
    return dict(zip(names, (true_c - [3.0, -2.0, 0.0]) @ R)), dict(zip(names, true_c))


def test_control_frames_that_would_give_a_silently_wrong_transform_are_refused_with_the_numbers():
    from firebim.bim_writer.align import AlignmentError, from_control_frames, read_control_frames
    rec, true = _walk()

    def csv(rows):
        return "frame,x_m,y_m\n" + "".join(f"{n},{x},{y}\n" for n, x, y in rows)
    good = [(n, true[n][0], true[n][1]) for n in ("frame_0000", "frame_0013", "frame_0026", "frame_0039")]
    sim, res = from_control_frames(read_control_frames(csv(good), 1.6), rec)
    assert abs(sim.scale - 1) < 1e-6 and max(res.values()) < 1e-6
    # every row naming one model point: was scale 0, every asset written at one spot
    with pytest.raises(AlignmentError, match=r"within 0\.00 m of one place"):
        read_control_frames(csv([(n, 5.0, 5.0) for n, _, _ in good]), 1.6)
    # millimetres: was scale 1003, assets kilometres away
    with pytest.raises(AlignmentError, match=r"scale 1000.*millimetres"):
        from_control_frames(read_control_frames(csv([(n, 1000 * x, 1000 * y) for n, x, y in good]), 1.6), rec)
    # the same frame twice at two places: was a 1.9 m RMS transform
    with pytest.raises(AlignmentError, match=r"frame_0013 is given twice, 6\.\d\d m apart"):
        read_control_frames(csv(good + [("frame_0013", good[1][1] + 6.0, good[1][2])]), 1.6)
    # one row with another frame's position
    bad = good[:2] + [("frame_0026", good[0][1], good[0][2])] + good[3:]
    with pytest.raises(AlignmentError, match=r"disagree with the walk: RMS residual .* worst frame_0026"):
        from_control_frames(read_control_frames(csv(bad), 1.6), rec)
    # NaN (was a LinAlgError traceback) and a UTF-8 byte-order mark (broke the header)
    with pytest.raises(AlignmentError, match="line 3: frame_0013: position .* is not finite"):
        read_control_frames(csv(good[:1] + [("frame_0013", "nan", 1.0)] + good[2:]), 1.6)
    assert len(read_control_frames(("\ufeff" + csv(good)).encode("utf-8"), 1.6)) == 4


def _jpeg(w, h, seed=0) -> bytes:
    img = cv2.resize(np.random.default_rng(seed).integers(0, 255, (8, 16, 3), np.uint8), (w, h))
    return cv2.imencode(".jpg", img)[1].tobytes()


def test_frames_are_sized_from_their_headers_before_anything_is_decoded():
    import time as _time
    import tracemalloc

    from firebim.ingest.stage import ingest_images
    small = bytearray(_jpeg(64, 32))
    sof = small.index(b"\xff\xc0")
    small[sof + 5:sof + 9] = (20000).to_bytes(2, "big") + (40000).to_bytes(2, "big")   # height, width
    good = [(f"g{i}.jpg", _jpeg(512, 256, i)) for i in range(3)]
    whole = _jpeg(512, 256, 9)
    items = [("first-odd.jpg", _jpeg(1024, 512)), ("bomb.jpg", bytes(small)), ("cut.jpg", whole[:len(whole) // 2]),
             ("notes.jpg", b"meeting notes"), *good]
    tracemalloc.start()
    t0 = _time.perf_counter()
    kept, skipped = ingest_images(items)
    took, (_, peak) = _time.perf_counter() - t0, tracemalloc.get_traced_memory()
    tracemalloc.stop()
    why = dict(skipped)
    # a 755-byte JPEG claiming 40000x20000 used to cost ~5 GB; now it is refused from its header
    assert "header claims 40000x20000 (800 Mpx" in why["bomb.jpg"] and peak < 50e6 and took < 5
    assert "truncated JPEG" in why["cut.jpg"]          # was split into grey faces silently
    assert "no JPEG or PNG header" in why["notes.jpg"]
    # the survey's size is most frames' size: one odd first frame no longer rejects all the good ones
    assert "differs from the survey's 512x256 (most of its frames)" in why["first-odd.jpg"]
    assert [k.name for k in kept] == ["g0.jpg", "g1.jpg", "g2.jpg"]


def test_the_shared_real_frames_are_all_kept():
    from firebim.ingest.stage import ingest_images
    d = ROOT.parent / "shared" / "data" / "pano" / "openmvg-360-flat"
    if not d.is_dir():
        pytest.skip("../shared/data is not here")
    kept, skipped = ingest_images([(p.name, p.read_bytes()) for p in sorted(d.glob("*.JPG"))])
    assert len(kept) == 11 and skipped == []


def test_a_survey_that_cannot_run_is_refused_in_seconds_with_every_problem_named(model_ifc, frames, tmp_path,
                                                                                   capsys):
    import time as _time

    import ifcopenshell
    f = ifcopenshell.file(schema="IFC4")
    f.createIfcProject(ifcopenshell.guid.new(), Name="no storeys")
    f.write(str(tmp_path / "flat.ifc"))
    (tmp_path / "ctl.csv").write_text("frame,x_m,y_m\nf0,1,1\nf1,2,1\nf9,5,5\nwalk_0001,7,1\n")
    (tmp_path / "taken").write_text("a file where the output folder should go")
    cases = [  # (arguments, what the message must say)
        (["--ifc", str(model_ifc / "notes.ifc")], "notes.ifc: not an IFC file"),
        (["--ifc", str(tmp_path / "flat.ifc")], "flat.ifc has no IfcBuildingStorey"),
        (["--ifc", str(model_ifc / "model.ifc"), "--control-frames", str(tmp_path / "ctl.csv")],
         "f9, walk_0001 are not usable frames of the survey"),
        (["--ifc", str(model_ifc / "model.ifc"), "--out", str(tmp_path / "taken")], "taken is a file"),
        (["--ifc", str(model_ifc / "model.ifc"), "--storey", "Level 9"], "no storey named 'Level 9' (storeys: "),
        (["--ifc", str(model_ifc / "model.ifc"), "--spaces", "Z9*,Attic"], "no space matches --spaces Z9*,Attic"),
    ]
    for args, says in cases:
        out = ["--out", str(tmp_path / "out")] if "--out" not in args else []
        t0 = _time.perf_counter()
        rc = main(["run", "--in-process", "--frames", str(frames), *args, *out])
        err = capsys.readouterr().err
        assert rc == 2 and says in err and _time.perf_counter() - t0 < 10, (args, err)
        assert "the survey cannot run" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()  # nothing written for a survey that did not run


def test_asset_files_that_would_be_written_wrongly_or_crash_are_refused(model_ifc, tmp_path, capsys):
    import json as _json
    cases = {"no-class": ({"id": "a", "position_m": [1, 1, 1]}, "assets[0] has no class"),
             "null": ({"class": "sprinkler", "position_m": None}, "no [x, y, z] position_m of numbers"),
             "text": ({"class": "sprinkler", "position_m": [1, "nan", 2]}, "no [x, y, z] position_m of numbers"),
             "far": ({"class": "sprinkler", "position_m": [1e30, 0, 2]}, "is not a place in a building"),
             "nan": ({"class": "sprinkler", "position_m": [float("nan"), 0, 2]}, "is not a place in a building")}
    for name, (asset, says) in cases.items():
        f = tmp_path / f"{name}.json"
        f.write_text(_json.dumps({"schema": "firebim.assets/v1", "units": "m", "assets": [asset]}))
        out = tmp_path / f"{name}.ifc"
        assert main(["enrich", "--ifc", str(model_ifc / "model.ifc"), "--assets", str(f), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert says in err and f"{name}.json" in err and not out.exists(), (name, err)
    # an output path under a file: one line naming it, no traceback
    (tmp_path / "afile").write_text("x")
    good = tmp_path / "good.json"
    good.write_text(_json.dumps({"schema": "firebim.assets/v1", "assets": [{"class": "sprinkler",
                                                                          "position_m": [1, 1, 2.7]}]}))
    assert main(["enrich", "--ifc", str(model_ifc / "model.ifc"), "--assets", str(good), "--out",
                 str(tmp_path / "afile" / "o.ifc")]) == 2
    assert "afile" in capsys.readouterr().err


def test_an_in_process_run_leaves_no_work_folder_behind(model_ifc, tmp_path, monkeypatch):
    import tempfile

    from firebim.runner import build_request, run_in_process
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    (tmp_path / "junk").mkdir()
    for i in range(2):
        (tmp_path / "junk" / f"f{i}.jpg").write_bytes(b"not a jpeg")
    st = run_in_process(lambda store: build_request(store, "w1", tmp_path / "junk", None, model_ifc / "model.ifc"),
                        str(tmp_path / "out"))
    assert "only 0 usable frame(s)" in st.failure.message and (tmp_path / "out" / "timings.json").exists()
    assert list((tmp_path / "tmp").iterdir()) == []   # the work folders piled up in /tmp (441 MB)


def test_split_and_segment_refuse_inputs_whose_outputs_would_overwrite_each_other(tmp_path, capsys):
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        cv2.imwrite(str(tmp_path / d / "f.jpg"), np.zeros((64, 128, 3), np.uint8))
    ins = [str(tmp_path / "a" / "f.jpg"), str(tmp_path / "b" / "f.jpg")]
    assert main(["split", *ins, "--out", str(tmp_path / "out")]) == 2
    assert "have the same name (f)" in capsys.readouterr().err and not (tmp_path / "out").exists()
    assert main(["segment", *ins, "--out", str(tmp_path / "seg")]) == 2
    assert "have the same name (f)" in capsys.readouterr().err


@pytest.mark.heavy
def test_skipped_frames_are_said_on_the_console_not_only_in_timings_json(model_ifc, tmp_path, capsys):
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(3):   # blank frames: SfM finds nothing, and fast (noise frames cost 35 s of SIFT matching)
        cv2.imwrite(str(d / f"f{i}.jpg"), np.full((256, 512, 3), 90 + 40 * i, np.uint8))
    (d / "f9.jpg").write_bytes(b"\xff\xd8 a frame that did not upload")
    assert main(["run", "--in-process", "--frames", str(d), "--ifc", str(model_ifc / "model.ifc"),
                 "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err
    assert "note: skipped f9.jpg: unreadable image" in err and "SfM registered 0 of 3 frames" in err, err[-1500:]


def test_control_frames_without_height_on_a_building_of_several_storeys_need_the_storey(tmp_path):
    """A control frame without z_m stands at its storey's floor plus the camera height: in a model of several
    storeys with spaces, guessing the storey would write every asset a floor off. Refused at submission,
    naming the storeys; fine once --storey says which (or the frames carry z_m)."""
    from firebim.preflight import check_model, check_survey
    duplex = ROOT.parent / "shared" / "data" / "ifc" / "duplex.ifc"
    if not duplex.is_file():
        pytest.skip("../shared/data is not here")
    (tmp_path / "xy.csv").write_text("frame,x_m,y_m\nf0,1,-16\nf1,3,-15\nf2,5,-13\n")
    (tmp_path / "xyz.csv").write_text("frame,x_m,y_m,z_m\nf0,1,-16,4.7\nf1,3,-15,4.7\nf2,5,-13,4.7\n")
    found = check_survey(ifc=duplex, control_frames=tmp_path / "xy.csv")
    assert any("storeys with spaces (Level 1, Level 2, Roof)" in p and "--storey" in p for p in found), found
    assert check_model(duplex, True, "Level 2", (), True) == []
    assert not any("--storey" in p for p in check_survey(ifc=duplex, control_frames=tmp_path / "xyz.csv"))
