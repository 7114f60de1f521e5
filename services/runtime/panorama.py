"""Coordinate conventions of firebim, written down once.

Camera frame (of a panorama and of every face): x right, y down, z forward —
the OpenCV/COLMAP convention. World frame: the IFC model's, metres, z up.
`world_from_camera` maps camera coordinates to world coordinates.

Equirectangular panorama, W x H with W = 2H (paper §3.3.2 and Eqs. (2)-(3)):
    lon = atan2(x, z)            in (-pi, pi], 0 = forward, +pi/2 = right
    lat = atan2(y, sqrt(x²+z²))  in [-pi/2, pi/2], negative = up (y points down)
    u = (lon + pi) / (2 pi) * W - 0.5
    v = (lat + pi/2) / pi * H - 0.5
in *pixel-index* coordinates: the centre of pixel (i, j) is at u = i, v = j, as
`cv2.remap` and py360convert use them. The paper's `u = 0.5 w + f atan(x/z)`,
`f = w / 2 pi`, is the same map up to that half-pixel and the atan2 range.

Faces of the modified cube-map (Fig. 9): face (pitch p, yaw y) has rotation
R = R_yaw(y) · R_pitch(p), with R_yaw(y)·(0,0,1) = (sin y, 0, cos y) and
R_pitch(p)·(0,0,1) = (0, -sin p, cos p), so +pitch looks up. A face pixel
(i, j) of an N x N face with focal f = N / (2 tan(fov/2)) has the ray
d_face = ((i - c)/f, (j - c)/f, 1), c = (N - 1)/2, and d_pano = R · d_face.
These equal py360convert's e2p with u_deg = yaw, v_deg = pitch (tested).
"""
from __future__ import annotations

import functools
import math

import numpy as np

# The survey camera's height above the floor when a survey does not say (a person holding a 360° camera on a
# pole at about head height); 0 in a protobuf message means this.
DEFAULT_CAMERA_HEIGHT_M = 1.6


def rot_yaw(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_pitch(pitch_rad: float) -> np.ndarray:
    c, s = math.cos(pitch_rad), math.sin(pitch_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def face_rotation(pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """pano_from_face rotation of a face."""
    return rot_yaw(math.radians(yaw_deg)) @ rot_pitch(math.radians(pitch_deg))


def focal_px(res_px: int, fov_deg: float) -> float:
    return res_px / (2.0 * math.tan(math.radians(fov_deg) / 2.0))


def dirs_to_equirect(d: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit or non-unit directions (..., 3) in the camera frame -> (u, v) pixel-index coordinates."""
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    lon = np.arctan2(x, z)
    lat = np.arctan2(y, np.hypot(x, z))
    u = (lon + np.pi) / (2 * np.pi) * width - 0.5
    v = (lat + np.pi / 2) / np.pi * height - 0.5
    return u, v


def equirect_to_dirs(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel-index coordinates -> unit directions (..., 3) in the camera frame."""
    lon = (np.asarray(u) + 0.5) / width * 2 * np.pi - np.pi
    lat = (np.asarray(v) + 0.5) / height * np.pi - np.pi / 2
    cl = np.cos(lat)
    return np.stack([cl * np.sin(lon), np.sin(lat), cl * np.cos(lon)], axis=-1)


def pixel_index(u: np.ndarray, v: np.ndarray, width: int, height: int) -> np.ndarray:
    """Nearest pixel (flat index) of continuous coordinates, wrapping across the ±pi seam."""
    iu = np.floor(u + 0.5).astype(np.int64) % width
    iv = np.clip(np.floor(v + 0.5).astype(np.int64), 0, height - 1)
    return iv * width + iu


@functools.lru_cache(maxsize=64)
def face_rays(res_px: int, fov_deg: float) -> np.ndarray:
    """Rays (res, res, 3) of a face in the face frame (not normalised)."""
    f = focal_px(res_px, fov_deg)
    c = (res_px - 1) / 2.0
    j, i = np.mgrid[0:res_px, 0:res_px].astype(np.float64)
    return np.stack([(i - c) / f, (j - c) / f, np.ones_like(i)], axis=-1)
