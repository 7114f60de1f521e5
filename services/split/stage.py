"""Split: the modified cube-map of the paper (§3.3.2, Fig. 9) — one panorama to 18 faces.

Faces are ordered row-major over (pitch, yaw): pitches (0, +30, -30) degrees,
yaw_i = i/n·360 − 180. Conventions are in `firebim.runtime.panorama`.
The forward maps (face pixel -> panorama pixel) and the inverse index
(panorama pixel -> face pixel, used by merge) depend only on the panorama
size and the layout, so they are computed once and cached.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib

import cv2
import numpy as np

from firebim.runtime import panorama as pano


@dataclasses.dataclass(frozen=True)
class Layout:
    # Yaw steps around the horizon (paper: 6).
    nb_splits: int = 6
    # Pitch of each row of faces, degrees, +up (paper: 0, +30, -30).
    pitches_deg: tuple[float, ...] = (0.0, 30.0, -30.0)
    # Side of each square face, pixels (640 = the YOLOv8 input size).
    face_res_px: int = 640
    # Field of view of each face, degrees (90: f = res/2, adjacent faces overlap by 30°).
    fov_deg: float = 90.0

    @classmethod
    def from_proto(cls, p) -> "Layout":
        return cls(p.nb_splits or 6, tuple(p.pitches_deg) or (0.0, 30.0, -30.0), p.face_res_px or 640,
                   p.fov_deg or 90.0)


@dataclasses.dataclass(frozen=True)
class FaceSpec:
    index: int
    pitch_deg: float
    yaw_deg: float
    res_px: int
    fov_deg: float

    @property
    def rotation(self) -> np.ndarray:
        """pano_from_face rotation."""
        return pano.face_rotation(self.pitch_deg, self.yaw_deg)

    @property
    def focal_px(self) -> float:
        return pano.focal_px(self.res_px, self.fov_deg)

    def name(self, stem: str) -> str:
        return f"{stem}_p{round(self.pitch_deg):+d}_y{round(self.yaw_deg):+d}"


def faces(layout: Layout) -> list[FaceSpec]:
    out = []
    for pitch in layout.pitches_deg:
        for i in range(layout.nb_splits):
            yaw = i / layout.nb_splits * 360.0 - 180.0
            out.append(FaceSpec(len(out), float(pitch), yaw, layout.face_res_px, layout.fov_deg))
    return out


@functools.lru_cache(maxsize=128)
def forward_maps(width: int, height: int, face: FaceSpec) -> tuple[np.ndarray, np.ndarray]:
    """cv2.remap maps (float32, res x res) from face pixels to panorama pixel coordinates."""
    d = pano.face_rays(face.res_px, face.fov_deg) @ face.rotation.T
    u, v = pano.dirs_to_equirect(d, width, height)
    return u.astype(np.float32), v.astype(np.float32)


@functools.lru_cache(maxsize=128)
def fixed_maps(width: int, height: int, face: FaceSpec) -> tuple[np.ndarray, np.ndarray]:
    """forward_maps in OpenCV's fixed-point form (CV_16SC2 + interpolation table): remap runs ~1.5x
    faster on it (1/32-pixel interpolation steps; on a case-two frame the faces differ from the
    float maps' by 0.04 grey levels on average, by more than 1 in 0.05 % of pixels, at most 4:
    well below the face JPEG's own error). The float maps are not kept for this."""
    mx, my = forward_maps.__wrapped__(width, height, face)
    return cv2.convertMaps(mx, my, cv2.CV_16SC2)


def pano_to_face(u: np.ndarray, v: np.ndarray, width: int, height: int, face: FaceSpec):
    """Exact inverse: panorama pixel coordinates -> face pixel coordinates (i, j) and a validity mask."""
    d = pano.equirect_to_dirs(u, v, width, height) @ face.rotation  # = R^T d
    z = d[..., 2]
    ok = z > 1e-9
    zs = np.where(ok, z, 1.0)
    f = face.focal_px
    c = (face.res_px - 1) / 2.0
    i = d[..., 0] / zs * f + c
    j = d[..., 1] / zs * f + c
    ok &= (i > -0.5) & (i < face.res_px - 0.5) & (j > -0.5) & (j < face.res_px - 0.5)
    return i, j, ok


def split_panorama(image: np.ndarray, layout: Layout = Layout()) -> list[tuple[FaceSpec, np.ndarray]]:
    """All faces of a panorama (any dtype/channels cv2.remap takes), bilinear, wrapping across ±pi."""
    h, w = image.shape[:2]
    if w != 2 * h:
        raise ValueError(f"panorama must be 2:1, got {w}x{h}")
    out = []
    for face in faces(layout):
        m1, m2 = fixed_maps(w, h, face)
        out.append((face, cv2.remap(image, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)))
    return out


def _lat_lon_bounds(face: FaceSpec, width: int, height: int):
    """Rows and column offsets of the panorama a face can cover (from its border rays)."""
    r = pano.face_rays(face.res_px, face.fov_deg)
    border = np.concatenate([r[0], r[-1], r[:, 0], r[:, -1]]) @ face.rotation.T
    u, v = pano.dirs_to_equirect(border, width, height)
    axis = pano.dirs_to_equirect((face.rotation @ np.array([0.0, 0.0, 1.0]))[None], width, height)
    # The pole inside the face (|pitch| + fov/2 >= 90) needs every column.
    pole = abs(face.pitch_deg) + face.fov_deg / 2 >= 89.999
    row0 = 0 if pole and face.pitch_deg > 0 else max(int(math.floor(v.min())) - 1, 0)
    row1 = height if pole and face.pitch_deg < 0 else min(int(math.ceil(v.max())) + 2, height)
    if pole:
        return row0, row1, 0, width
    du = (u - axis[0][0] + width / 2) % width - width / 2
    return row0, row1, int(math.floor(du.min())) - 1, int(math.ceil(du.max())) + 2, int(round(axis[0][0]))


@functools.lru_cache(maxsize=4)
def inverse_index(width: int, height: int, layout: Layout) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per face: (panorama flat pixel indices, face flat pixel indices) of the pixels it covers,
    by the exact inverse mapping with nearest-neighbour sampling (labels must not be blended)."""
    out = []
    for face in faces(layout):
        b = _lat_lon_bounds(face, width, height)
        rows = np.arange(b[0], b[1])
        cols = np.arange(0, width) if len(b) == 4 else (np.arange(b[2], b[3]) + b[4]) % width
        vv, uu = np.meshgrid(rows.astype(np.float64), cols.astype(np.float64), indexing="ij")
        i, j, ok = pano_to_face(uu, vv, width, height, face)
        ii = np.clip(np.floor(i[ok] + 0.5).astype(np.int64), 0, face.res_px - 1)
        jj = np.clip(np.floor(j[ok] + 0.5).astype(np.int64), 0, face.res_px - 1)
        pano_flat = (vv[ok].astype(np.int64) * width + uu[ok].astype(np.int64)).astype(np.int32)
        out.append((pano_flat, (jj * face.res_px + ii).astype(np.int32)))
    return out


def faces_json(stem: str, layout: Layout, width: int, height: int) -> list[dict]:
    docs = []
    for face in faces(layout):
        c = (face.res_px - 1) / 2.0
        docs.append({"name": face.name(stem) + ".jpg", "index": face.index, "pitch_deg": face.pitch_deg,
                     "yaw_deg": face.yaw_deg, "res_px": face.res_px, "fov_deg": face.fov_deg,
                     "pano_from_face": face.rotation.round(12).tolist(),
                     "intrinsics": {"fx_px": face.focal_px, "fy_px": face.focal_px, "cx_px": c, "cy_px": c},
                     "pano_size_px": [width, height]})
    return docs


def split_files(paths: list[str], out_dir: str, layout: Layout = Layout(), quality: int = 95) -> dict:
    """CLI body: write `<stem>_p<pitch>_y<yaw>.jpg` per face and faces.json. Bad files are reported, not fatal."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc: dict = {"layout": dataclasses.asdict(layout), "panoramas": [], "errors": []}
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            doc["errors"].append({"input": str(p), "error": "unreadable image"})
            continue
        h, w = img.shape[:2]
        if w != 2 * h:
            doc["errors"].append({"input": str(p), "error": f"not 2:1 ({w}x{h})"})
            continue
        stem = pathlib.Path(p).stem
        for face, im in split_panorama(img, layout):
            cv2.imwrite(str(out / (face.name(stem) + ".jpg")), im, [cv2.IMWRITE_JPEG_QUALITY, quality])
        doc["panoramas"].append({"input": str(p), "faces": faces_json(stem, layout, w, h)})
    (out / "faces.json").write_text(json.dumps(doc, indent=1))
    return doc
