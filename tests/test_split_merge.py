"""Split agrees with the paper's formulas and py360convert; merge equals a plain Fig. 12 loop."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from firebim.merge.reference import reference_fig12
from firebim.merge.stage import FaceLabels, merge_label_maps
from firebim.runtime import panorama as pano
from firebim.split.stage import Layout, faces, forward_maps, inverse_index, pano_to_face, split_files, split_panorama


def textured_pano(w=1024, h=512, seed=0):
    """A smooth texture defined on the sphere, so it is continuous across the ±pi seam."""
    rng = np.random.default_rng(seed)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    d = pano.equirect_to_dirs(uu, vv, w, h)
    img = np.zeros((h, w, 3))
    for freq in (2.0, 5.0, 11.0):
        for ch in range(3):
            k = rng.normal(size=3) * freq
            img[..., ch] += np.sin(d @ k + rng.uniform(0, 6.28))
    img = (img - img.min()) / (img.max() - img.min()) * 255
    return img.astype(np.uint8)


def test_face_axis_matches_paper_formulas():
    # the optical axis of face (pitch, yaw) lands where lon = yaw, lat = -pitch (y down)
    w, h = 2000, 1000
    for f in faces(Layout(face_res_px=65)):
        mx, my = forward_maps(w, h, f)
        lon = math.radians(f.yaw_deg)
        lat = -math.radians(f.pitch_deg)
        u = (lon + math.pi) / (2 * math.pi) * w - 0.5
        v = (lat + math.pi / 2) / math.pi * h - 0.5
        assert abs(((mx[32, 32] - u) + w / 2) % w - w / 2) < 1e-3 and abs(my[32, 32] - v) < 1e-3
    names = [f.name("frame_0001") for f in faces(Layout())]
    assert len(names) == 18 and names[0] == "frame_0001_p+0_y-180" and "frame_0001_p+30_y-180" in names
    assert "frame_0001_p-30_y+120" in names


def test_split_matches_py360convert():
    py360convert = pytest.importorskip("py360convert")
    img = textured_pano()
    layout = Layout(face_res_px=256)
    for face, ours in split_panorama(img, layout):
        ref = py360convert.e2p(img, fov_deg=face.fov_deg, u_deg=face.yaw_deg, v_deg=face.pitch_deg,
                               out_hw=(face.res_px, face.res_px), mode="bilinear")
        diff = np.abs(ours.astype(np.float64) - ref.astype(np.float64)).mean()
        assert diff <= 2.0, (face, diff)


def test_round_trip_face_pano_face():
    w, h = 5760, 2880
    rng = np.random.default_rng(1)
    for face in faces(Layout()):
        i = rng.uniform(0, 639, 500)
        j = rng.uniform(0, 639, 500)
        f = face.focal_px
        c = (face.res_px - 1) / 2
        d = np.stack([(i - c) / f, (j - c) / f, np.ones_like(i)], -1) @ face.rotation.T
        u, v = pano.dirs_to_equirect(d, w, h)
        i2, j2, ok = pano_to_face(u, v, w, h, face)
        assert ok.all()
        assert np.max(np.abs(i2 - i)) < 0.01 and np.max(np.abs(j2 - j)) < 0.01


def test_seam_is_continuous():
    # a face looking at yaw -180 straddles the seam: no discontinuity in the middle column
    img = textured_pano(512, 256)
    face, im = split_panorama(img, Layout(face_res_px=128))[0]
    assert face.yaw_deg == -180
    col_jump = np.abs(np.diff(im.astype(np.int32), axis=1)).mean(axis=(0, 2))
    assert col_jump.max() < 4 * np.median(col_jump) + 5


def test_inverse_index_bounds_cover_everything():
    # the restricted search window must not lose any pixel a face covers
    w, h = 360, 180
    layout = Layout(face_res_px=64)
    idx = inverse_index(w, h, layout)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    for face, (pano_flat, _) in zip(faces(layout), idx):
        _, _, ok = pano_to_face(uu, vv, w, h, face)
        assert set(np.flatnonzero(ok.ravel())) == set(pano_flat.tolist())


def random_face_maps(rng, layout: Layout, max_blobs: int, corner_hi: int, side_hi: int, n_classes: int,
                     instances: bool = False) -> list[FaceLabels]:
    """Each face with up to max_blobs - 1 rectangles of random class (and, with `instances`, their own
    instance id)."""
    res = layout.face_res_px
    out = []
    for f in faces(layout):
        lab = np.zeros((res, res), np.uint8)
        inst = np.zeros((res, res), np.uint16) if instances else None
        for k in range(rng.integers(0, max_blobs)):
            y0, x0 = rng.integers(0, corner_hi, 2)
            cls = rng.integers(1, n_classes + 1)
            sl = np.s_[y0:y0 + rng.integers(2, side_hi), x0:x0 + rng.integers(2, side_hi)]
            lab[sl] = cls
            if inst is not None:
                inst[sl] = k + 1
        out.append(FaceLabels(f.index, lab, inst))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_merge_equals_reference_fig12(seed):
    layout = Layout(face_res_px=24)
    w, h = 96, 48
    maps = random_face_maps(np.random.default_rng(seed), layout, 4, 20, 12, 3)   # few classes: ties
    ours = merge_label_maps(maps, w, h, layout).classes
    ref = reference_fig12(maps, w, h, layout)
    assert np.array_equal(ours, ref)
    assert (ref > 0).any() and (ref == 0).any()


def test_merge_keeps_neighbouring_instances_apart_and_joins_across_faces():
    layout = Layout(face_res_px=200)
    w, h = 800, 400
    maps = {f.index: FaceLabels(f.index, np.zeros((200, 200), np.uint8), np.zeros((200, 200), np.uint16))
            for f in faces(layout)}
    # two extinguishers side by side in the yaw-0 face, one of them also seen by the yaw+60 face
    f0 = maps[3]
    f0.labels[90:110, 150:160] = 1
    f0.instances[90:110, 150:160] = 1
    f0.labels[90:110, 170:180] = 1
    f0.instances[90:110, 170:180] = 2
    # pixel (175, 100) of face yaw 0 seen from face yaw +60
    face3, face4 = faces(layout)[3], faces(layout)[4]
    fpx = face3.focal_px
    c = 99.5
    d = np.array([(175 - c) / fpx, (100 - c) / fpx, 1.0]) @ face3.rotation.T
    i = (d @ face4.rotation)
    x4 = i[0] / i[2] * fpx + c
    x4i = int(round(x4))
    maps[4].labels[90:110, x4i - 4:x4i + 3] = 1
    maps[4].instances[90:110, x4i - 4:x4i + 3] = 7
    m = merge_label_maps(list(maps.values()), w, h, layout)
    assert m.instances.max() == 2  # two objects, not one and not three
    assert sorted(len(s) for s in m.sources) == [1, 2]


def test_merge_keeps_a_pair_apart_where_another_face_saw_one_mask_over_both():
    """The yaw-0 face sees two extinguishers 10 px apart; the yaw+60 face draws one mask over both and the
    gap (a detector's box around a pair). The pair stays two objects and that mask joins nothing: the gap,
    which only it voted for, keeps its class but belongs to neither."""
    layout = Layout(face_res_px=200)
    w, h = 800, 400
    maps = {f.index: FaceLabels(f.index, np.zeros((200, 200), np.uint8), np.zeros((200, 200), np.uint16))
            for f in faces(layout)}
    f0 = maps[3]
    for k, (x0, x1) in enumerate(((150, 160), (170, 180))):
        f0.labels[90:110, x0:x1] = 1
        f0.instances[90:110, x0:x1] = k + 1
    face3, face4 = faces(layout)[3], faces(layout)[4]
    c, fpx = 99.5, face3.focal_px

    def in_face4(x):
        i = np.array([(x - c) / fpx, 0.0, 1.0]) @ face3.rotation.T @ face4.rotation
        return int(round(i[0] / i[2] * fpx + c))
    maps[4].labels[92:108, in_face4(150):in_face4(180)] = 1
    maps[4].instances[92:108, in_face4(150):in_face4(180)] = 5
    m = merge_label_maps(list(maps.values()), w, h, layout)
    assert m.instances.max() == 2
    assert sorted(len(s) for s in m.sources) == [1, 1]
    gap = (m.classes == 1) & (m.instances == 0)
    assert gap.sum() > 0 and m.areas.sum() == (m.instances > 0).sum()


@pytest.mark.parametrize("seed", [0, 1])
def test_merged_instance_areas_and_boxes_match_a_scan_of_the_mask(seed):
    """Area and box per frame-level instance, as the mask message reports them, equal a scan of the
    merged instance map (instances spread over several faces and across the panorama's seam)."""
    layout = Layout(face_res_px=64)
    w, h = 256, 128
    maps = random_face_maps(np.random.default_rng(seed), layout, 5, 56, 20, 5, instances=True)
    m = merge_label_maps(maps, w, h, layout)
    n = int(m.instances.max())
    assert n >= 5 and len(m.areas) == len(m.boxes) == len(m.sources) == n
    for k in range(1, n + 1):
        ys, xs = np.nonzero(m.instances == k)
        assert m.areas[k - 1] == len(ys) > 0
        assert tuple(m.boxes[k - 1]) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1), k


def test_split_cli_writes_named_faces_and_json(tmp_path):
    img = textured_pano(512, 256)
    cv2.imwrite(str(tmp_path / "frame_0001.jpg"), img)
    (tmp_path / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 truncated")
    cv2.imwrite(str(tmp_path / "wide.jpg"), img[:200])
    doc = split_files([str(tmp_path / n) for n in ("frame_0001.jpg", "broken.jpg", "wide.jpg")],
                      str(tmp_path / "out"), Layout(face_res_px=64))
    assert (tmp_path / "out" / "frame_0001_p+30_y-180.jpg").exists()
    assert len(list((tmp_path / "out").glob("frame_0001_*.jpg"))) == 18
    errs = {e["input"].rsplit("/", 1)[-1]: e["error"] for e in doc["errors"]}
    assert errs == {"broken.jpg": "unreadable image", "wide.jpg": "not 2:1 (512x200)"}
    fj = json.loads((tmp_path / "out" / "faces.json").read_text())
    assert fj["panoramas"][0]["faces"][0]["intrinsics"]["fx_px"] == pytest.approx(32.0)
