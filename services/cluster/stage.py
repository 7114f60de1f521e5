"""Cluster: per-class DBSCAN (Open3D) of labelled points into asset instances (paper §3.4).

Each cluster becomes an instance with its class, centroid, axis-aligned extent,
point count, the frames that saw it (its centroid projects onto a mask pixel of
its class within the projection radius) and a confidence: the cluster's share of
weighted votes for its class, times a saturation on the number of points.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d

from firebim.runtime import panorama as pano
from firebim.runtime.classes import CLASS_NAMES

from firebim.project.stage import FrameView


@dataclasses.dataclass
class ClusterParams:
    # DBSCAN neighbourhood radius, metres; per-class overrides in `eps_by_class`.
    eps_m: float = 0.15
    eps_by_class: dict = dataclasses.field(default_factory=dict)
    # DBSCAN core-point count; per-class overrides in `min_points_by_class`.
    min_points: int = 4
    min_points_by_class: dict = dataclasses.field(default_factory=dict)
    # Points at which confidence saturates.
    confident_points: int = 30
    # Radius within which a frame counts as having seen an instance, metres.
    seen_radius_m: float = 6.0


@dataclasses.dataclass
class Instance:
    class_name: str
    centroid_m: np.ndarray
    extent_m: np.ndarray
    points: int
    frames: list[str]
    confidence: float
    # (n, 6) origins and unit directions of the detection rays that placed it (triangulation only)
    rays: np.ndarray | None = None


def dbscan(points: np.ndarray, eps_m: float, min_points: int) -> np.ndarray:
    """Open3D DBSCAN labels (-1 = noise)."""
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))
    return np.asarray(pcd.cluster_dbscan(eps=eps_m, min_points=min_points, print_progress=False))


def frames_seeing(centroid: np.ndarray, label: int, frames: list[FrameView], radius_m: float) -> list[str]:
    seen = []
    for fr in frames:
        R, c = fr.world_from_camera[:3, :3], fr.world_from_camera[:3, 3]
        rel = centroid - c
        if np.linalg.norm(rel) > radius_m:
            continue
        h, w = fr.mask.shape
        u, v = pano.dirs_to_equirect((rel @ R)[None], w, h)
        iu, iv = int(np.floor(u[0] + 0.5)) % w, int(np.clip(np.floor(v[0] + 0.5), 0, h - 1))
        win = fr.mask[max(iv - 2, 0):iv + 3, [(iu + k) % w for k in range(-2, 3)]]
        if (win == label).any():
            seen.append(fr.name)
    return seen


def cluster_instances(points: np.ndarray, labels: np.ndarray, votes: np.ndarray | None = None,
                      frames: list[FrameView] = (), params: ClusterParams = ClusterParams()) -> list[Instance]:
    out: list[Instance] = []
    for ci, name in enumerate(CLASS_NAMES):
        label = ci + 1
        idx = np.flatnonzero(labels == label)
        mp = int(params.min_points_by_class.get(name, params.min_points))
        if len(idx) < mp:
            continue
        eps = float(params.eps_by_class.get(name, params.eps_m))
        cl = dbscan(points[idx], eps, mp)
        for k in range(cl.max() + 1 if len(cl) else 0):
            members = idx[cl == k]
            pts = points[members]
            centroid = pts.mean(axis=0)
            share = 1.0
            if votes is not None:
                v = votes[members].astype(np.float64)
                share = float(v[:, label].sum() / max(v.sum(), 1))
            conf = share * min(1.0, len(members) / params.confident_points)
            seen = frames_seeing(centroid, label, list(frames), params.seen_radius_m) if frames else []
            out.append(Instance(name, centroid, pts.max(axis=0) - pts.min(axis=0), len(members), seen, conf))
    return out
