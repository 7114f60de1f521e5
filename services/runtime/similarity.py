"""Similarity transforms (scale, rotation, translation) and their least-squares fit: the geometry that
the reconstruction's guards, the alignment to the IFC model, the localiser and the tools share.

- `umeyama`: the least-squares similarity (s, R, t) with dst ≈ s R src + t (Umeyama 1991).
- `umeyama_upright`: the same with the rotation about z only, for a gravity-aligned reconstruction.
"""
from __future__ import annotations

import dataclasses

import numpy as np


class AlignmentError(ValueError):
    """An alignment that cannot be computed or trusted; the message says why."""


@dataclasses.dataclass
class Similarity:
    scale: float
    rotation: np.ndarray    # 3x3
    translation: np.ndarray  # 3

    def matrix(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.scale * self.rotation
        T[:3, 3] = self.translation
        return T

    def apply(self, pts: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(pts) @ self.rotation.T + self.translation

    def apply_pose(self, world_from_camera: np.ndarray) -> np.ndarray:
        """A camera pose moved into the target frame (rotation kept orthonormal)."""
        T = np.eye(4)
        T[:3, :3] = self.rotation @ world_from_camera[:3, :3]
        T[:3, 3] = self.apply(world_from_camera[:3, 3][None])[0]
        return T

    @classmethod
    def from_matrix(cls, M: np.ndarray) -> "Similarity":
        A = np.asarray(M)[:3, :3]
        s = float(np.cbrt(np.linalg.det(A)))
        return cls(s, A / s, np.asarray(M)[:3, 3].copy())


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Similarity:
    """Umeyama (1991): the similarity minimising sum ||dst - (s R src + t)||²."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or len(src) < 3:
        raise AlignmentError(f"need >= 3 corresponding points, got {len(src)}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    var_s = (xs ** 2).sum() / len(src)
    if var_s < 1e-12:
        raise AlignmentError("control points are all at one place")
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return Similarity(s, R, t)


def umeyama_upright(src: np.ndarray, dst: np.ndarray) -> Similarity:
    """Similarity with rotation about z only (scale, yaw, translation): for a gravity-aligned
    reconstruction. Control frames along one straight corridor are collinear, which leaves a full
    Sim(3) free to roll about the corridor; with gravity known, two points suffice."""
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    if src.shape != dst.shape or len(src) < 2:
        raise AlignmentError(f"need >= 2 corresponding points, got {len(src)}")
    a, b = src[:, :2], dst[:, :2]
    mu_a, mu_b = a.mean(0), b.mean(0)
    xa, xb = a - mu_a, b - mu_b
    var = (xa ** 2).sum() / len(a)
    if var < 1e-12:
        raise AlignmentError("control points are all at one place")
    U, D, Vt = np.linalg.svd(xb.T @ xa / len(a))
    S = np.diag([1.0, np.sign(np.linalg.det(U) * np.linalg.det(Vt)) or 1.0])
    R2 = U @ S @ Vt
    scale = float(np.trace(np.diag(D) @ S) / var)
    R = np.eye(3)
    R[:2, :2] = R2
    t = np.zeros(3)
    t[:2] = mu_b - scale * R2 @ mu_a
    t[2] = float(np.mean(dst[:, 2] - scale * src[:, 2]))
    return Similarity(scale, R, t)


def residuals(sim: Similarity, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    return np.linalg.norm(sim.apply(src) - np.asarray(dst), axis=1)
