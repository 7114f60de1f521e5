"""Ingest rejects bad frames by name; the segment decoder and model checks."""
from __future__ import annotations

import subprocess

import cv2
import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from firebim.ingest.stage import IngestParams, ingest_images, ingest_video
from firebim.segment.stage import ModelError, SegmentModel, SegmentParams, segment_face


def pano(seed=0, w=512, h=256):
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    return img


def jpeg(img):
    return cv2.imencode(".jpg", img)[1].tobytes()


def test_ingest_reports_bad_frames_by_name():
    good = jpeg(pano(0))
    items = [("f0.jpg", good), ("trunc.jpg", good[: len(good) // 3]), ("square.jpg", jpeg(pano(1)[:, :256])),
             ("f1.jpg", jpeg(pano(2))), ("blur.jpg", jpeg(cv2.GaussianBlur(pano(3), (0, 0), 12))),
             ("dup.jpg", jpeg(pano(2)))]
    kept, skipped = ingest_images(items, IngestParams(min_sharpness=5.0, min_difference=2.0))
    assert [k.name for k in kept] == ["f0.jpg", "f1.jpg"]
    why = dict(skipped)
    assert why["square.jpg"] == "not 2:1 (256x256)"
    assert why["blur.jpg"].startswith("blurred")
    assert why["dup.jpg"].startswith("near-duplicate")
    # a JPEG cut to a third still decodes partly in some decoders; either way it is reported or kept whole-size
    assert "trunc.jpg" in why or any(k.name == "trunc.jpg" for k in kept)


def test_truncated_video_yields_frames_before_damage(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(12):
        cv2.imwrite(str(frames / f"frame_{i:04d}.jpg"), pano(i))
    video = tmp_path / "v.mp4"
    subprocess.run(["ffmpeg", "-y", "-loglevel", "error", "-framerate", "6", "-i", str(frames / "frame_%04d.jpg"),
                    "-c:v", "libx264", "-pix_fmt", "yuv420p", "-g", "1", str(video)], check=True)
    kept, skipped, warnings = ingest_video(str(video), IngestParams(sample_fps=3.0))
    assert len(kept) == 6 and not warnings  # 2 s at 3 fps
    data = video.read_bytes()
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    try:
        kept2, _, warnings2 = ingest_video(str(cut), IngestParams(sample_fps=3.0), "cut.mp4")
    except ValueError as exc:  # the container index was cut off: a clear error naming the file
        assert "cut.mp4" in str(exc)
    else:
        assert 0 < len(kept2) <= 6
    with pytest.raises(ValueError, match="junk.mp4"):
        (tmp_path / "junk.mp4").write_bytes(b"not a video at all")
        ingest_video(str(tmp_path / "junk.mp4"), name="junk.mp4")


def fake_yolo(path, names=("fire_extinguisher", "person"), size=64, boxes=(), with_names=True, bad_shape=False,
              names_text=None):
    """An ONNX model with the YOLO-seg interface whose outputs are constants we choose."""
    nc, nm, N = len(names), 32, 8
    out0 = np.zeros((1, 4 + nc + nm, N), np.float32)
    protos = np.zeros((1, nm, size // 4, size // 4), np.float32)
    protos[0, 0] = 1.0  # prototype 0 is 1 everywhere: mask logit = coefficient 0
    for k, (cx, cy, w, h, cls, score) in enumerate(boxes):
        out0[0, :4, k] = [cx, cy, w, h]
        out0[0, 4 + cls, k] = score
        out0[0, 4 + nc, k] = 2.0
    x = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])
    y0 = helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out0.shape) if not bad_shape else [1, 7])
    y1 = helper.make_tensor_value_info("output1", TensorProto.FLOAT, list(protos.shape))
    nodes = [helper.make_node("Constant", [], ["c0"], value=numpy_helper.from_array(out0 if not bad_shape else out0[0, :, 0][None, :7])),
             helper.make_node("Constant", [], ["c1"], value=numpy_helper.from_array(protos)),
             helper.make_node("ReduceMean", ["images"], ["m"], keepdims=0),
             helper.make_node("Mul", ["m", "zero"], ["mz"]),
             helper.make_node("Add", ["c0", "mz"], ["output0"]),
             helper.make_node("Add", ["c1", "mz"], ["output1"])]
    zero = numpy_helper.from_array(np.zeros((), np.float32), "zero")
    g = helper.make_graph(nodes, "fake", [x], [y0, y1], [zero])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    if with_names:
        meta = m.metadata_props.add()
        meta.key, meta.value = "names", names_text or str({i: n for i, n in enumerate(names)})
    onnx.save(m, str(path))
    return str(path)


def test_model_checks_say_what_is_wrong(tmp_path):
    with pytest.raises(ModelError, match="no class names"):
        SegmentModel(fake_yolo(tmp_path / "a.onnx", with_names=False))
    with pytest.raises(ModelError, match="expected outputs output0"):
        SegmentModel(fake_yolo(tmp_path / "b.onnx", bad_shape=True))
    (tmp_path / "c.onnx").write_bytes(b"garbage")
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        SegmentModel(str(tmp_path / "c.onnx"))
    with pytest.raises(ModelError, match="none of its classes"):
        SegmentModel(fake_yolo(tmp_path / "d.onnx", names=("cat", "dog")))
    # names written as a list (class order) by some exporters: read, not a crash (#20 item 8)
    m = SegmentModel(fake_yolo(tmp_path / "e.onnx", names_text="['fire_extinguisher', 'person']"))
    assert m.names == {0: "fire_extinguisher", 1: "person"}
    with pytest.raises(ModelError, match="must map class ids to names"):
        SegmentModel(fake_yolo(tmp_path / "f.onnx", names_text="'fire_extinguisher'"))


def test_decoder_nms_masks_and_person_suppression(tmp_path):
    boxes = [(20, 20, 16, 16, 0, 0.9), (21, 21, 16, 16, 0, 0.8),   # duplicate: suppressed by NMS
             (44, 44, 12, 12, 0, 0.7), (44, 44, 16, 16, 1, 0.9),   # an extinguisher under a person
             (10, 50, 8, 8, 0, 0.1)]                               # below the score threshold
    m = SegmentModel(fake_yolo(tmp_path / "m.onnx", boxes=boxes), SegmentParams(nadir_cone_deg=0))
    face = np.zeros((64, 64, 3), np.uint8)
    r = segment_face(m, face)
    classes = sorted((d.class_name, round(d.score, 2)) for d in r.raw)
    assert classes == [("fire_extinguisher", 0.7), ("fire_extinguisher", 0.9), ("person", 0.9)]
    first = next(d for d in r.raw if d.score > 0.85 and d.class_name == "fire_extinguisher")
    ys, xs = np.nonzero(first.mask)
    assert (xs.min(), xs.max(), ys.min(), ys.max()) == (12, 27, 12, 27)   # cropped to the box [12, 28)
    assert len(r.detections) == 1                                        # the one under the person is gone
    assert r.suppressed_px > 0 and not r.label_map[38:50, 40:50].any()
    assert r.label_map[20, 20] == 1 and r.instance_map[20, 20] == 1
    # per-class threshold
    m2 = SegmentModel(fake_yolo(tmp_path / "m2.onnx", boxes=boxes),
                      SegmentParams(nadir_cone_deg=0, class_thresholds={"fire_extinguisher": 0.95}))
    assert not segment_face(m2, face).detections


def test_nadir_cone_clears_the_surveyor(tmp_path):
    boxes = [(32, 56, 20, 14, 0, 0.9)]
    m = SegmentModel(fake_yolo(tmp_path / "m.onnx", boxes=boxes), SegmentParams(nadir_cone_deg=40))
    face = np.zeros((64, 64, 3), np.uint8)
    assert segment_face(m, face, pitch_deg=0).detections              # level face: bottom edge is 45° below
    assert not segment_face(m, face, pitch_deg=-30).detections        # looking down: inside the cone


def test_person_masks_cut_the_asset_pixels_under_them():
    """The mechanism, without a model's whims: an asset detection half under a person mask keeps only its
    other half, and the pixels taken away are counted."""
    from firebim.segment.stage import SegmentParams, segment_face

    class Stub:
        params = SegmentParams(nadir_cone_deg=0)
        label_of = np.array([1, -1])        # class 0: fire_extinguisher, class 1: person

        def detect(self, face):
            asset = np.zeros((64, 64), bool)
            asset[10:30, 10:30] = True
            person = np.zeros((64, 64), bool)
            person[10:30, 20:60] = True
            return [(0, 0.9, np.array([10, 10, 30, 30.0]), asset), (1, 0.9, np.array([20, 10, 60, 30.0]), person)]

    r = segment_face(Stub(), np.zeros((64, 64, 3), np.uint8))
    assert len(r.detections) == 1 and r.detections[0].mask.sum() == 200 and r.suppressed_px == 200
    assert not r.detections[0].mask[:, 20:].any() and r.label_map[15, 15] == 1 and r.label_map[15, 25] == 0


def test_a_box_around_a_pair_of_extinguishers_goes_and_the_pair_stays():
    """A detector's box over two extinguishers side by side, beside the boxes of the two (NMS keeps all
    three: each IoU is about a half): the union goes, so the instance map holds two extinguishers, not one
    bridging both. A smaller duplicate of one extinguisher, or a sign inside the box, takes nothing away."""
    from firebim.segment.stage import SegmentParams, segment_face

    def det(x0, x1, score, cls=0):
        m = np.zeros((64, 64), bool)
        m[20:40, x0:x1] = True
        return (cls, score, np.array([x0, 20, x1, 40.0]), m)

    class Stub:
        params = SegmentParams(nadir_cone_deg=0)
        label_of = np.array([1, 2, -1])     # extinguisher, exit sign, person

        def __init__(self, dets):
            self.dets = dets

        def detect(self, face):
            return self.dets

    face = np.zeros((64, 64, 3), np.uint8)
    pair = [det(10, 20, 0.8), det(30, 40, 0.7), det(10, 40, 0.9)]
    r = segment_face(Stub(pair), face)
    assert sorted(d.box[0] for d in r.detections) == [10, 30]
    assert r.instance_map[30, 15] != r.instance_map[30, 35] and not r.label_map[30, 25]
    off = Stub(pair)
    off.params = SegmentParams(nadir_cone_deg=0, union_part_inside=0)
    assert len(segment_face(off, face).detections) == 3
    # one extinguisher and a smaller duplicate of it inside a larger box: nothing is a union of two
    dup = [det(10, 20, 0.8), det(12, 18, 0.6), det(10, 24, 0.9)]
    assert len(segment_face(Stub(dup), face).detections) == 3
    # parts of another class do not make a union
    mixed = [det(10, 20, 0.8), det(30, 40, 0.7, cls=1), det(10, 40, 0.9)]
    assert len(segment_face(Stub(mixed), face).detections) == 3
