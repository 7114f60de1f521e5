"""Project: radius-limited spherical projection with weighted majority voting (paper §3.3.3).

For every frame j with camera centre c_j, the points within `radius_m` of c_j
(Eq. 1) are moved into the camera frame, projected to the equirectangular mask
(Eqs. 2-3, full atan2 range; conventions in `firebim.runtime.panorama`) and
vote for the label they land on. After all frames, each point takes the class
with the highest weighted vote count; class weights favour assets over
background (the paper tunes them by trial and error).

Visibility mode adds a per-frame depth test: the frame's points are splatted
into a coarse range buffer (min-filtered to close gaps in a sparse cloud), and
a point votes only if it is not behind the nearest surface in its direction,
so labels stop passing through walls ("penetration").

Memory: one (N, 1 + classes) uint16 vote table plus per-frame temporaries of
the points within the radius; frames are processed one at a time and points
in chunks, so millions of points x hundreds of frames fit in a few hundred MB.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from firebim.runtime import panorama as pano
from firebim.runtime.classes import CLASS_NAMES, NUM_CLASSES

UNSEEN = -1


@dataclasses.dataclass
class ProjectParams:
    # Eq. (1) radius, metres; 0 = unlimited. (The paper: 5 m and no depth test; the defaults, 8 m with
    # the depth test, were measured better as the class arbiter of triangulation: docs/results.md.)
    radius_m: float = 8.0
    # Weight of a background vote (label 0).
    background_weight: float = 1.0
    # Weight of an asset vote; per-class overrides in `class_weights`.
    asset_weight: float = 3.0
    # {class name: weight} overrides.
    class_weights: dict = dataclasses.field(default_factory=dict)
    # Per-frame depth test instead of the radius alone.
    visibility: bool = True
    # Width of the range buffer of the depth test (height = width / 2).
    depth_width_px: int = 512
    # A point is visible if its range <= nearest range * (1 + rel) + abs.
    depth_tolerance_rel: float = 0.05
    depth_tolerance_m: float = 0.10
    # Side of the min-filter that closes holes in the range buffer, pixels.
    depth_fill_px: int = 9
    # Points processed at once.
    chunk_points: int = 1_000_000

    def weights(self) -> np.ndarray:
        w = np.full(NUM_CLASSES + 1, self.asset_weight, np.float64)
        w[0] = self.background_weight
        for name, v in self.class_weights.items():
            w[CLASS_NAMES.index(name) + 1] = float(v)
        return w


@dataclasses.dataclass
class FrameView:
    name: str
    world_from_camera: np.ndarray  # 4x4
    mask: np.ndarray               # (H, W) uint8 class map


def _range_buffer(u, v, rng, width, height, fill_px):
    buf = np.full(height * width, np.inf, np.float32)
    np.minimum.at(buf, pano.pixel_index(u, v, width, height), rng.astype(np.float32))
    buf = buf.reshape(height, width)
    if fill_px > 1:
        finite = np.where(np.isfinite(buf), buf, np.float32(1e9))
        # wrap columns across the ±pi seam by hand (cv2 filters refuse BORDER_WRAP)
        padded = np.pad(finite, ((0, 0), (fill_px, fill_px)), mode="wrap")
        padded = cv2.erode(padded, np.ones((fill_px, fill_px), np.uint8), borderType=cv2.BORDER_REPLICATE)
        buf = padded[:, fill_px:-fill_px]
    return buf


def vote(points: np.ndarray, frames: list[FrameView], params: ProjectParams = ProjectParams(),
         votes: np.ndarray | None = None) -> np.ndarray:
    """Accumulate per-point votes (N, 1 + classes) uint16 over `frames`."""
    n = len(points)
    votes = np.zeros((n, NUM_CLASSES + 1), np.uint16) if votes is None else votes
    for fr in frames:
        R = fr.world_from_camera[:3, :3]
        c = fr.world_from_camera[:3, 3]
        h, w = fr.mask.shape
        for s in range(0, n, params.chunk_points):
            chunk = points[s:s + params.chunk_points]
            rel = chunk - c
            dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
            sel = np.flatnonzero(dist <= params.radius_m) if params.radius_m > 0 else np.arange(len(chunk))
            if not len(sel):
                continue
            pc = rel[sel] @ R  # camera coordinates = R^T (p - c)
            u, v = pano.dirs_to_equirect(pc, w, h)
            if params.visibility:
                dw = params.depth_width_px
                du, dv = (u + 0.5) * dw / w - 0.5, (v + 0.5) * (dw // 2) / h - 0.5
                buf = _range_buffer(du, dv, dist[sel], dw, dw // 2, params.depth_fill_px)
                near = buf.ravel()[pano.pixel_index(du, dv, dw, dw // 2)]
                keep = dist[sel] <= near * (1 + params.depth_tolerance_rel) + params.depth_tolerance_m
                sel, u, v = sel[keep], u[keep], v[keep]
            labels = fr.mask.ravel()[pano.pixel_index(u, v, w, h)]
            np.add.at(votes, (s + sel, labels.astype(np.int64)), 1)
    return votes


def decide(votes: np.ndarray, params: ProjectParams = ProjectParams()) -> np.ndarray:
    """Weighted majority per point: label 0..15, or UNSEEN (-1) for points no frame saw."""
    score = votes.astype(np.float32) * params.weights().astype(np.float32)
    labels = score.argmax(axis=1).astype(np.int32)
    labels[votes.sum(axis=1) == 0] = UNSEEN
    return labels


def project_labels(points: np.ndarray, frames: list[FrameView], params: ProjectParams = ProjectParams()):
    """Labels (N,) and votes (N, 16) of `points` from the masks of `frames`."""
    votes = vote(np.asarray(points, np.float64), frames, params)
    return decide(votes, params), votes
