"""`make bench`: stage costs as ratios against baselines measured in the same run (medians of repeats).

- split: a 5760x2880 frame into 18 faces of 640² — cached maps + cv2.remap vs py360convert.e2p
- merge: 18 face label maps onto 5760x2880 — vectorised vs the plain per-pixel Fig. 12 loop
  (the loop is timed on a sub-region and reported per pixel)
- project: 1 M points x 100 frames (radius mode) — time and peak memory; growth with points and frames
- cluster: Open3D DBSCAN vs scikit-learn on the same 110k-point cloud
- segment: faces per second through the segment stage vs raw onnxruntime session.run on the same faces
Writes build/bench.json as well as printing.
"""
from __future__ import annotations

import json
import pathlib
import statistics
import sys
import time
import tracemalloc

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent


def timeit(fn, repeat=3):
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def textured(w, h, seed=0):
    import cv2
    rng = np.random.default_rng(seed)
    return cv2.resize(rng.integers(0, 255, (h // 16, w // 16, 3), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)


def bench_split(out):
    import py360convert
    from firebim.split.stage import Layout, faces, forward_maps, split_panorama
    img = textured(5760, 2880)
    layout = Layout()
    t_first = timeit(lambda: (forward_maps.cache_clear(), split_panorama(img, layout)), 1)
    ours = timeit(lambda: split_panorama(img, layout), 5)
    peer = timeit(lambda: [py360convert.e2p(img, 90, f.yaw_deg, f.pitch_deg, (640, 640)) for f in faces(layout)], 2)
    small = textured(2048, 1024)
    ours_small = timeit(lambda: split_panorama(small, layout), 5)
    out["split"] = {"ours_s": ours, "ours_first_call_s": t_first, "py360convert_s": peer, "speedup": peer / ours,
                    "ours_2048x1024_s": ours_small}


def bench_merge(out):
    from firebim.merge.stage import FaceLabels, merge_label_maps
    from firebim.split.stage import Layout, faces, inverse_index
    from firebim.merge.reference import reference_fig12
    layout = Layout()
    rng = np.random.default_rng(0)
    maps = []
    for f in faces(layout):
        lab = np.zeros((640, 640), np.uint8)
        inst = np.zeros((640, 640), np.uint16)
        for k in range(3):
            y0, x0 = rng.integers(0, 560, 2)
            lab[y0:y0 + 60, x0:x0 + 40] = rng.integers(1, 16)
            inst[y0:y0 + 60, x0:x0 + 40] = k + 1
        maps.append(FaceLabels(f.index, lab, inst))
    W, H = 5760, 2880
    t_index = timeit(lambda: (inverse_index.cache_clear(), inverse_index(W, H, layout)), 1)
    ours = timeit(lambda: merge_label_maps(maps, W, H, layout), 3)
    # the reference loop on a 40x40 block at a known place, per pixel
    sub_w, sub_h = 48, 24
    scale = W // sub_w
    t0 = time.perf_counter()
    reference_fig12(maps, sub_w, sub_h, layout)
    per_px = (time.perf_counter() - t0) / (sub_w * sub_h)
    ours_per_px = ours / (W * H)
    out["merge"] = {"ours_s": ours, "inverse_index_once_s": t_index, "reference_per_pixel_us": per_px * 1e6,
                    "ours_per_pixel_us": ours_per_px * 1e6, "speedup": per_px / ours_per_px,
                    "reference_extrapolated_s": per_px * W * H}
    del scale


def bench_project(out):
    from firebim.project.stage import FrameView, ProjectParams, project_labels
    rng = np.random.default_rng(0)
    res = {}
    for n_pts, n_frames in ((250_000, 25), (1_000_000, 25), (1_000_000, 100)):
        pts = rng.uniform([0, 0, 0], [60, 20, 3], (n_pts, 3))
        masks = rng.integers(0, 16, (512, 1024), dtype=np.uint8)
        views = []
        for j in range(n_frames):
            T = np.eye(4)
            T[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float).T
            T[:3, 3] = [60 * j / n_frames, 10, 1.6]
            views.append(FrameView(f"f{j}", T, masks))
        tracemalloc.start()
        t0 = time.perf_counter()
        project_labels(pts, views, ProjectParams(radius_m=5.0, visibility=False))
        dt = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        res[f"{n_pts}x{n_frames}"] = {"seconds": dt, "peak_mib": peak / 2 ** 20, "per_frame_ms": 1000 * dt / n_frames}
    out["project"] = res


def bench_cluster(out):
    from sklearn.cluster import DBSCAN
    from firebim.cluster.stage import dbscan
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, 50, (1100, 3))
    pts = (centres[:, None, :] + rng.normal(0, 0.03, (1100, 100, 3))).reshape(-1, 3)
    ours = timeit(lambda: dbscan(pts, 0.1, 5), 3)
    peer = timeit(lambda: DBSCAN(eps=0.1, min_samples=5).fit_predict(pts), 3)
    a, b = dbscan(pts, 0.1, 5), DBSCAN(eps=0.1, min_samples=5).fit_predict(pts)
    out["cluster"] = {"points": len(pts), "open3d_s": ours, "sklearn_s": peer, "speedup": peer / ours,
                      "same_clusters": bool(len(set(a) - {-1}) == len(set(b) - {-1}) and ((a == -1) == (b == -1)).all())}


def bench_segment(out):
    import cv2
    from firebim.segment.service import DEFAULT_MODEL
    from firebim.segment.stage import SegmentModel, SegmentParams, segment_face
    if not pathlib.Path(DEFAULT_MODEL).exists():
        out["segment"] = {"skipped": "no bundled model"}
        return
    m = SegmentModel(DEFAULT_MODEL, SegmentParams())
    faces = [textured(640, 640, s) for s in range(12)]
    m.run_raw(m.preprocess(faces[0])[0])
    # interleaved per face, so a change in machine load hits both sides alike
    raw, full = [], []
    for _ in range(3):
        for f in faces:
            t0 = time.perf_counter()
            m.run_raw(m.preprocess(f)[0])
            t1 = time.perf_counter()
            segment_face(m, f)
            t2 = time.perf_counter()
            raw.append(t1 - t0)
            full.append(t2 - t1)
    ratio = statistics.median(b / a for a, b in zip(raw, full))
    out["segment"] = {"raw_session_run_ms": 1000 * statistics.median(raw), "stage_ms": 1000 * statistics.median(full),
                      "overhead": ratio - 1, "faces_per_s": 1 / statistics.median(full)}
    del cv2


def main() -> int:
    out: dict = {}
    for name, fn in (("split", bench_split), ("merge", bench_merge), ("project", bench_project),
                     ("cluster", bench_cluster), ("segment", bench_segment)):
        t0 = time.perf_counter()
        fn(out)
        print(f"{name:<8} ({time.perf_counter() - t0:.0f}s): {json.dumps(out[name], default=lambda v: round(v, 4))}",
              flush=True)
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "bench.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
