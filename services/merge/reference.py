"""The paper's Fig. 12 (class priority voting of the faces into the panorama) pixel by pixel, as the paper writes
it: no code shared with `merge.stage`. Not used by the pipeline; it is the yardstick the vectorised merge is tested
against (tests/test_split_merge.py) and benchmarked against (tools/bench.py)."""
from __future__ import annotations

import math

import numpy as np

from firebim.split.stage import faces


def reference_fig12(face_maps, w, h, layout):
    """The merged label image (h, w) of `face_maps` (merge.stage.FaceLabels) cut with `layout`."""
    out = np.zeros((h, w), np.uint8)
    fl = {f.index: f for f in faces(layout)}
    for y in range(h):
        for x in range(w):
            lon = (x + 0.5) / w * 2 * math.pi - math.pi
            lat = (y + 0.5) / h * math.pi - math.pi / 2
            d = np.array([math.cos(lat) * math.sin(lon), math.sin(lat), math.cos(lat) * math.cos(lon)])
            votes: dict[int, int] = {}
            for fm in face_maps:
                face = fl[fm.face_index]
                yaw, pitch = math.radians(face.yaw_deg), math.radians(face.pitch_deg)
                # undo yaw then pitch
                xr = math.cos(yaw) * d[0] - math.sin(yaw) * d[2]
                zr = math.sin(yaw) * d[0] + math.cos(yaw) * d[2]
                yr = d[1]
                y2 = math.cos(pitch) * yr + math.sin(pitch) * zr
                z2 = -math.sin(pitch) * yr + math.cos(pitch) * zr
                if z2 <= 1e-9:
                    continue
                fpx = face.res_px / 2 / math.tan(math.radians(face.fov_deg) / 2)
                c = (face.res_px - 1) / 2
                i, j = xr / z2 * fpx + c, y2 / z2 * fpx + c
                if not (-0.5 < i < face.res_px - 0.5 and -0.5 < j < face.res_px - 0.5):
                    continue
                lab = int(fm.labels[min(int(math.floor(j + 0.5)), face.res_px - 1),
                                    min(int(math.floor(i + 0.5)), face.res_px - 1)])
                votes[lab] = votes.get(lab, 0) + 1
            fg = {k: v for k, v in votes.items() if k > 0}
            if fg:
                best = max(fg.values())
                out[y, x] = min(k for k, v in fg.items() if v == best)
    return out
