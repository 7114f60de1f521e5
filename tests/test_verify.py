"""The second-stage verifier (firebim.segment.verify): patches, loading, and what it does to detections."""
from __future__ import annotations

import json

import numpy as np
import pytest

from firebim.runtime.classes import CLASS_NAMES
from firebim.segment.stage import ModelError, SegmentModel, SegmentParams, segment_face
from firebim.segment.verify import PatchGeometry, Verifier, VerifierError, combine, patch

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper  # noqa: E402


def colour_verifier(path, names=("fire_extinguisher", "background"), combine_meta=None, patch_meta=None):
    """A real ONNX patch classifier: the first output is the patch's mean red minus its green and blue, less a
    bias (extinguisher), the second its negative (background): a red patch is an extinguisher, a grey one not."""
    w = np.zeros((3, len(names)), np.float32)
    w[:, 0] = [8.0, -4.0, -4.0]
    if len(names) > 1:
        w[:, 1] = -w[:, 0]
    nodes = [helper.make_node("GlobalAveragePool", ["patches"], ["g"]),
             helper.make_node("Flatten", ["g"], ["f"]),
             helper.make_node("MatMul", ["f", "w"], ["z"]),
             helper.make_node("Add", ["z", "bias"], ["logits"])]
    bias = np.zeros(len(names), np.float32)
    bias[0] = -1.0
    if len(names) > 1:
        bias[1] = 1.0
    graph = helper.make_graph(nodes, "colour", [helper.make_tensor_value_info("patches", TensorProto.FLOAT, ["n", 3, 32, 32])],
                              [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["n", len(names)])],
                              [helper.make_tensor("w", TensorProto.FLOAT, w.shape, w.flatten()),
                               helper.make_tensor("bias", TensorProto.FLOAT, bias.shape, bias)])
    m = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    for k, v in {"names": repr(list(names)),
                 "patch": json.dumps(patch_meta or {"size": 32, "context": 1.2, "min_side": 8}),
                 "combine": json.dumps(combine_meta or {"weight": 0.5, "relabel": True, "threshold": 0.3})}.items():
        e = m.metadata_props.add()
        e.key, e.value = k, v
    onnx.save(m, str(path))
    return str(path)


def test_patch_is_centred_square_and_repeats_the_edge():
    img = np.zeros((100, 200, 3), np.uint8)
    img[40:60, 90:110] = 255                       # a white square in a black image
    geo = PatchGeometry(size=40, context=2.0, min_side=8)
    p = patch(img, (90, 40, 110, 60), geo)         # side 40 px around the square: 1 px per patch pixel
    assert p.shape == (40, 40, 3)
    assert p[20, 20].tolist() == [255, 255, 255] and p[2, 2].tolist() == [0, 0, 0]
    assert p[10:30, 10:30].mean() > 240 and p[:8].max() == 0
    edge = np.zeros((50, 50, 3), np.uint8)
    edge[:, :5] = 200                              # a bright left edge: a box at the border repeats it
    q = patch(edge, (0, 20, 10, 30), PatchGeometry(size=20, context=3.0, min_side=8))
    assert q[10, 0].tolist() == [200, 200, 200]    # outside the image: the edge pixel, not black
    tiny = patch(img, (109, 59, 111, 61), geo)     # a 2 px box at the corner: min_side gives it context
    assert tiny.shape == (40, 40, 3) and 0 < tiny.mean() < 255


def test_verifier_judges_patches(tmp_path):
    v = Verifier(colour_verifier(tmp_path / "v.onnx"))
    img = np.full((64, 64, 3), 128, np.uint8)
    img[10:30, 10:30] = (0, 0, 255)                # red (BGR)
    pr = v.probs(img, [(10, 10, 30, 30), (40, 40, 60, 60)])
    assert pr.shape == (2, 2) and np.allclose(pr.sum(1), 1)
    assert pr[0, 0] > 0.9 and pr[1, 0] < 0.6       # the red patch is an extinguisher, the grey one is not
    assert v.defaults == {"weight": 0.5, "relabel": True, "threshold": 0.3}
    assert v.probs(img, []).shape == (0, 2)


def test_combine_rescores_relabels_and_leaves_persons(tmp_path):
    v = Verifier(colour_verifier(tmp_path / "v.onnx"))
    probs = np.array([[0.9, 0.1], [0.04, 0.96], [0.5, 0.5]], np.float32)
    cls, sc = combine(["fire_extinguisher", "fire_extinguisher", "person"], [0.64, 0.64, 0.8], probs, v, 0.5, False)
    assert cls == ["fire_extinguisher", "fire_extinguisher", "person"]
    assert sc[0] == pytest.approx((0.64 * 0.9) ** 0.5) and sc[1] == pytest.approx((0.64 * 0.04) ** 0.5)
    assert sc[2] == pytest.approx(0.8)              # persons pass unchanged
    # relabel: a detection the detector called a fire alarm becomes the verifier's extinguisher;
    # a class the verifier does not know is left as it is
    cls, sc = combine(["fire_alarm"], [0.5], probs[:1], v, 0.5, True)
    assert cls == ["fire_alarm"]                    # the verifier knows no fire_alarm: unchanged
    v2 = Verifier(colour_verifier(tmp_path / "v2.onnx", names=("fire_extinguisher", "fire_alarm", "background")))
    cls, sc = combine(["fire_alarm"], [0.5], np.array([[0.8, 0.15, 0.05]], np.float32), v2, 0.5, True)
    assert cls == ["fire_extinguisher"] and sc[0] == pytest.approx((0.5 * 0.8) ** 0.5)
    assert combine(["fire_alarm"], [0.5], probs[:1], v, 0.0, True) == (["fire_alarm"], pytest.approx([0.5]))


def test_bad_verifiers_are_refused_by_name(tmp_path):
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model")
    with pytest.raises(VerifierError, match="junk.onnx: not a loadable ONNX model"):
        Verifier(junk)
    with pytest.raises(VerifierError, match="no 'background' class"):
        Verifier(colour_verifier(tmp_path / "nobg.onnx", names=("fire_extinguisher", "fire_alarm")))
    with pytest.raises(VerifierError, match="none of its classes"):
        Verifier(colour_verifier(tmp_path / "alien.onnx", names=("teapot", "background")))
    with pytest.raises(VerifierError, match="missing.onnx: cannot read"):
        Verifier(tmp_path / "missing.onnx")


class _Detector:
    """Two detections the detector is equally sure of: a red extinguisher and a grey patch of wall."""
    label_of = np.array([1, 0])

    def __init__(self, verifier_path):
        self.params = SegmentParams(verifier=verifier_path, nadir_cone_deg=0)
        self.verifier = Verifier(verifier_path)
        d = self.verifier.defaults
        self.verify_weight, self.verify_relabel, self.verify_threshold = d["weight"], d["relabel"], d["threshold"]

    def detect(self, face, conf=None):
        assert conf == 0.05                         # with a verifier the detector proposes down to 0.05
        a = np.zeros(face.shape[:2], bool)
        a[10:30, 10:30] = True
        b = np.zeros(face.shape[:2], bool)
        b[40:60, 40:60] = True
        return [(0, 0.6, np.array([10, 10, 30, 30.0]), a), (0, 0.6, np.array([40, 40, 60, 60.0]), b)]


def test_segment_face_with_a_verifier_drops_what_is_not_an_asset(tmp_path):
    face = np.full((64, 64, 3), 128, np.uint8)
    face[10:30, 10:30] = (0, 0, 255)
    det = _Detector(colour_verifier(tmp_path / "v.onnx"))
    r = segment_face(det, face)
    assert [d.class_name for d in r.detections] == ["fire_extinguisher"]
    assert r.detections[0].box.tolist() == [10, 10, 30, 30] and r.detections[0].score > 0.6
    assert r.label_map[20, 20] == CLASS_NAMES.index("fire_extinguisher") + 1 and r.label_map[50, 50] == 0
    assert len(r.raw) == 2 and r.raw[1].score < 0.3  # the wall's detection, its score lowered by the verifier


def test_segment_model_refuses_a_bad_verifier_naming_it(tmp_path):
    from firebim import resources
    junk = tmp_path / "verifier.onnx"
    junk.write_bytes(b"\0" * 10)
    with pytest.raises(ModelError, match="verifier.onnx: not a loadable ONNX model"):
        SegmentModel(str(resources.default_model()), SegmentParams(verifier=str(junk)))
    with pytest.raises(ModelError, match="verifier_relabel 'maybe'"):
        SegmentModel(str(resources.default_model()),
                     SegmentParams(verifier=colour_verifier(tmp_path / "v.onnx"), verifier_relabel="maybe"))


def test_a_surveys_model_identity_names_its_verifier(tmp_path):
    import hashlib
    from firebim import resources
    from firebim.segment.service import identity, load
    vpath = colour_verifier(tmp_path / "v.onnx")
    model, person = load({"segment": {"verifier": vpath, "person_model": str(resources.default_model())}})
    ident = identity(model)
    assert ident.name == "firebim-yolov8n-seg.onnx"
    assert (ident.verifier_name, ident.verifier_sha256) == ("v.onnx", hashlib.sha256(open(vpath, "rb").read()).hexdigest())
    assert person.verifier is None                  # the person model only blocks pixels: never re-judged
    plain, _ = load({"segment": {"verifier": ""}})
    assert plain.verifier is None and not identity(plain).verifier_sha256


def test_auto_re_judges_the_bundled_model_only(tmp_path):
    """`verifier: auto` (the default): the bundled verifier re-judges the bundled detector, whose scores it is
    calibrated to; a user's own model runs alone unless a verifier is named."""
    from firebim import resources
    from .test_ingest_segment import fake_yolo
    if not resources.default_verifier().is_file():
        pytest.skip("no bundled verifier")
    bundled = SegmentModel(str(resources.default_model()), SegmentParams())
    assert bundled.verifier is not None and bundled.verifier.path == str(resources.default_verifier())
    assert 0 < bundled.verify_weight <= 1 and 0 < bundled.verify_threshold < 1
    own = SegmentModel(fake_yolo(tmp_path / "own.onnx"), SegmentParams())
    assert own.verifier is None
    named = SegmentModel(fake_yolo(tmp_path / "own2.onnx"), SegmentParams(verifier=str(resources.default_verifier())))
    assert named.verifier is not None
    assert SegmentModel(str(resources.default_model()), SegmentParams(verifier="")).verifier is None
