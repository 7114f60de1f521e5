"""Projection lands where the formulas say; visibility stops labels at walls; DBSCAN instances."""
from __future__ import annotations

import math

import numpy as np

from firebim.cluster.stage import ClusterParams, cluster_instances, dbscan
from firebim.project.stage import UNSEEN, FrameView, ProjectParams, project_labels

W, H = 720, 360


def camera_at(c, yaw_deg=0.0):
    """world_from_camera for a level camera at c (world z up) looking along world +x rotated by yaw."""
    # camera axes in world: z_cam = forward, x_cam = right, y_cam = down
    yaw = math.radians(yaw_deg)
    fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    right = np.cross(down, fwd)
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, fwd], axis=1)
    T[:3, 3] = c
    return T


def test_point_at_known_direction_lands_on_expected_pixel():
    T = camera_at([0, 0, 1.6])
    # 2 m ahead, 1 m to the left (world +y is left of +x forward), 0.5 m up
    p = np.array([[2.0, 1.0, 2.1]])
    lon = math.atan2(-1.0, 2.0)          # left = negative x_cam
    lat = math.atan2(-0.5, math.hypot(1.0, 2.0))  # up = negative y_cam
    u = (lon + math.pi) / (2 * math.pi) * W - 0.5
    v = (lat + math.pi / 2) / math.pi * H - 0.5
    mask = np.zeros((H, W), np.uint8)
    mask[int(round(v)), int(round(u))] = 4
    labels, votes = project_labels(p, [FrameView("f", T, mask)], ProjectParams(radius_m=0, visibility=False))
    assert labels[0] == 4 and votes[0, 4] == 1
    # behind the camera wraps across the ±pi seam
    q = np.array([[-3.0, 0.0, 1.6]])
    mask2 = np.zeros((H, W), np.uint8)
    mask2[H // 2, 0] = 2
    mask2[H // 2, W - 1] = 2
    assert project_labels(q, [FrameView("f", T, mask2)], ProjectParams(radius_m=0, visibility=False))[0][0] == 2


def two_rooms(rng):
    # wall at x = 0 (y in [-3, 3], z in [0, 3]); room A x<0 holds the camera; room B x>0 has points
    wall = np.stack([np.zeros(6000), rng.uniform(-3, 3, 6000), rng.uniform(0, 3, 6000)], 1)
    room_b = np.stack([rng.uniform(0.5, 3.0, 800), rng.uniform(-2.5, 2.5, 800), rng.uniform(0.2, 2.8, 800)], 1)
    return wall, room_b


def test_radius_mode_penetrates_walls_visibility_mode_does_not():
    rng = np.random.default_rng(0)
    wall, room_b = two_rooms(rng)
    pts = np.concatenate([wall, room_b])
    mask = np.full((H, W), 3, np.uint8)  # the camera "sees" class 3 everywhere
    frames = [FrameView(f"f{i}", camera_at([-1.5, y, 1.6]), mask) for i, y in enumerate((-1.0, 0.0, 1.0))]
    radius = project_labels(pts, frames, ProjectParams(radius_m=5.0, visibility=False))[0]
    vis = project_labels(pts, frames, ProjectParams(radius_m=5.0, visibility=True))[0]
    b = slice(len(wall), None)
    n_radius = int((radius[b] == 3).sum())
    n_vis = int((vis[b] == 3).sum())
    assert n_radius > 700          # radius-only: labels pass through the wall
    assert n_vis == 0              # visibility: none behind the wall
    assert (vis[: len(wall)] == 3).mean() > 0.95  # the wall itself is still labelled
    assert (vis[b] == UNSEEN).all()


def test_weighted_vote_favours_assets():
    pts = np.array([[2.0, 0.0, 1.6]])
    asset = np.full((H, W), 1, np.uint8)
    bg = np.zeros((H, W), np.uint8)
    frames = [FrameView("a", camera_at([0, 0, 1.6]), asset)] + [FrameView(f"b{i}", camera_at([0, 0, 1.6]), bg)
                                                             for i in range(2)]
    assert project_labels(pts, frames, ProjectParams(asset_weight=1.0, visibility=False))[0][0] == 0
    assert project_labels(pts, frames, ProjectParams(asset_weight=3.0, visibility=False))[0][0] == 1


def test_cluster_instances_separate_neighbours_and_match_sklearn():
    rng = np.random.default_rng(1)
    a = rng.normal([1, 0, 0.5], 0.03, (60, 3))
    b = rng.normal([1, 0.5, 0.5], 0.03, (60, 3))   # a second extinguisher 0.5 m away
    noise = rng.uniform(-3, 3, (10, 3))
    pts = np.concatenate([a, b, noise])
    labels = np.array([1] * 120 + [1] * 10)
    inst = cluster_instances(pts, labels, params=ClusterParams(eps_m=0.1, min_points=5))
    assert len(inst) == 2
    cents = sorted(i.centroid_m[1] for i in inst)
    assert abs(cents[0]) < 0.02 and abs(cents[1] - 0.5) < 0.02
    from sklearn.cluster import DBSCAN
    ours = dbscan(pts, 0.1, 5)
    ref = DBSCAN(eps=0.1, min_samples=5).fit_predict(pts)
    assert ((ours == -1) == (ref == -1)).all() and len(set(ours) - {-1}) == len(set(ref) - {-1})
