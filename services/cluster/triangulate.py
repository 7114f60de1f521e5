"""Localisation by triangulating detections (beyond the paper; DESIGN §3 "Localisation beyond the paper").

Every frame-level instance (instance identity carried from segment through
merge) gives a ray from its camera centre through the spherical centroid of its
mask. Rays of one class from different frames are intersected pairwise; close
intersections (gap < `pair_gap_m`, angle > `min_angle_deg`, in front of both
cameras, within `max_range_m`) are clustered (DBSCAN), each cluster is refined
by least-squares intersection of the rays that pass near it, and a candidate
is kept only if it reprojects onto a mask of its class in at least
`min_views` frames and in at least `min_view_ratio` of the frames within
`verify_radius_m`. Duplicates closer than `nms_m` are suppressed (the one with
more support wins), so paired extinguishers 0.5 m apart stay two.

Classes are triangulated independently; where a recogniser confuses two classes on
one asset, `arbitrate` lets the project stage's point labels decide.
"""
from __future__ import annotations

import dataclasses
import heapq

import numpy as np
from scipy.spatial import cKDTree

from firebim.runtime import panorama as pano
from firebim.runtime.classes import CLASS_NAMES
from firebim.runtime.ifcmapping import half_size_m

from .stage import Instance, dbscan


@dataclasses.dataclass
class TriangulationParams:
    pair_gap_m: float = 0.08
    min_angle_deg: float = 3.0
    max_range_m: float = 10.0
    cluster_eps_m: float = 0.12
    cluster_min_points: int = 2
    support_m: float = 0.10
    min_views: int = 3
    min_view_ratio: float = 0.15
    verify_radius_m: float = 6.0
    verify_window_px: int = 4
    nms_m: float = 0.3
    seed_separation_m: float = 0.2
    # a kept asset needs this many rays no other asset claimed, and this share of its own
    min_rays: int = 3
    min_free_share: float = 0.6
    # ... or fewer free rays, when they alone fix the point: at least min_rays of them, two crossing at this
    # angle or more. The far rays to the second of two extinguishers side by side pass near both and go to the
    # first; its near rays, from either side, are its own (a ghost where rays cross has no such set); 0 disables.
    min_free_angle_deg: float = 30.0
    min_mask_px: int = 6


@dataclasses.dataclass
class Ray:
    frame: str
    origin: np.ndarray
    direction: np.ndarray
    label: int
    area_px: int
    instance: int = 0        # the frame-level instance id it comes from


def instance_rays(name: str, world_from_camera: np.ndarray, instance_map: np.ndarray, instance_label: dict,
                  min_px: int = 6) -> list[Ray]:
    """One ray per frame-level instance: camera centre -> spherical centroid of its mask."""
    h, w = instance_map.shape
    ids = instance_map.ravel()
    nz = np.flatnonzero(ids)
    if not len(nz):
        return []
    v, u = np.divmod(nz, w)
    d = pano.equirect_to_dirs(u.astype(np.float64), v.astype(np.float64), w, h)
    sums = np.zeros((int(ids.max()) + 1, 3))
    np.add.at(sums, ids[nz], d)
    counts = np.bincount(ids[nz], minlength=len(sums))
    R, c = world_from_camera[:3, :3], world_from_camera[:3, 3]
    out = []
    for iid in np.flatnonzero(counts >= min_px):
        lab = instance_label.get(int(iid))
        if not lab:
            continue
        dc = sums[iid] / np.linalg.norm(sums[iid])
        out.append(Ray(name, c, R @ dc, lab, int(counts[iid]), int(iid)))
    return out


def _pair_points(O, D, P: TriangulationParams):
    """Closest-point midpoints of all ray pairs (i < j) from different frames that nearly meet."""
    n = len(O)
    i, j = np.triu_indices(n, 1)
    d1, d2 = D[i], D[j]
    w0 = O[i] - O[j]
    b = np.einsum("ij,ij->i", d1, d2)
    d_ = np.einsum("ij,ij->i", d1, w0)
    e = np.einsum("ij,ij->i", d2, w0)
    den = 1 - b * b
    ok = den > np.sin(np.radians(P.min_angle_deg)) ** 2
    den = np.where(ok, den, 1)
    s = (b * e - d_) / den
    t = (e - b * d_) / den
    p1 = O[i] + s[:, None] * d1
    p2 = O[j] + t[:, None] * d2
    gap = np.linalg.norm(p1 - p2, axis=1)
    ok &= (s > 0.2) & (t > 0.2) & (s < P.max_range_m) & (t < P.max_range_m) & (gap < P.pair_gap_m)
    return (p1[ok] + p2[ok]) / 2


def _intersect(O, D) -> np.ndarray:
    """Least-squares point nearest to the rays (unit directions D): sum of (I - d d^T)."""
    A = len(D) * np.eye(3) - D.T @ D
    bvec = O.sum(0) - D.T @ np.einsum("ij,ij->i", D, O)
    return np.linalg.lstsq(A, bvec, rcond=None)[0]


def _ray_dist(p, O, D):
    v = p - O
    along = np.einsum("ij,ij->i", v, D)
    return np.linalg.norm(v - along[:, None] * D, axis=1), along


@dataclasses.dataclass
class _Frames:
    """The verifying frames' poses stacked once per triangulation (each candidate asks all of them)."""
    names: list
    masks: list
    C: np.ndarray        # (n, 3) camera centres
    R: np.ndarray        # (n, 3, 3) world_from_camera rotations
    W: np.ndarray        # (n,) mask widths
    H: np.ndarray        # (n,) mask heights

    @classmethod
    def of(cls, frames) -> "_Frames":
        T = np.array([fr.world_from_camera for fr in frames]).reshape(-1, 4, 4)
        return cls([fr.name for fr in frames], [fr.mask for fr in frames], T[:, :3, 3], T[:, :3, :3],
                   np.array([fr.mask.shape[1] for fr in frames]), np.array([fr.mask.shape[0] for fr in frames]))


def _views(p, label, fs: _Frames, P: TriangulationParams) -> tuple[int, int, list[str]]:
    """(frames whose mask holds `label` within verify_window_px of p's projection, frames within
    verify_radius_m of p, the names of the former)."""
    rel = p - fs.C
    near = np.flatnonzero(np.linalg.norm(rel, axis=1) <= P.verify_radius_m)
    if not len(near):
        return 0, 0, []
    cam = np.einsum("nj,nji->ni", rel[near], fs.R[near])          # rel @ R, per frame
    u, v = pano.dirs_to_equirect(cam, fs.W[near], fs.H[near])
    iu, iv = np.floor(u + 0.5).astype(np.int64), np.floor(v + 0.5).astype(np.int64)
    k = P.verify_window_px
    names = []
    for f, x, y in zip(near, iu, iv):
        mask = fs.masks[f]
        h, w = mask.shape
        r0 = min(max(y - k, 0), h - 1)
        rows = mask[r0:max(min(y + k + 1, h), r0 + 1)]
        win = rows[:, x - k:x + k + 1] if x - k >= 0 and x + k < w else rows[:, np.arange(x - k, x + k + 1) % w]
        if (win == label).any():
            names.append(fs.names[f])
    return len(names), len(near), names


def _fixes(D: np.ndarray, P: TriangulationParams) -> bool:
    """Whether rays (unit directions, all passing near one point) fix it on their own: two of them cross at
    min_free_angle_deg or more."""
    if P.min_free_angle_deg <= 0 or len(D) < P.min_rays:
        return False
    return float((D @ D.T).min()) <= np.cos(np.radians(P.min_free_angle_deg))


def _seeds(pts: np.ndarray, separation_m: float, max_seeds: int = 24) -> list[np.ndarray]:
    """Density peaks of a cluster of intersection points, at least `separation_m` apart."""
    tree = cKDTree(pts)
    density = np.array([len(n) for n in tree.query_ball_point(pts, separation_m / 4)])
    seeds: list[np.ndarray] = []
    for i in np.argsort(-density, kind="stable"):
        if all(np.linalg.norm(pts[i] - q) >= separation_m for q in seeds):
            seeds.append(pts[i])
            if len(seeds) >= max_seeds:
                break
    return seeds


def _refine(p, rs, O, D, P):
    """Least-squares intersection of the rays (one per frame) that pass near p, iterated."""
    sel = None
    for _ in range(3):
        dist, along = _ray_dist(p, O, D)
        sup = (dist < P.support_m) & (along > 0.2)
        best: dict[str, int] = {}
        for idx in np.flatnonzero(sup):
            f = rs[idx].frame
            if f not in best or dist[idx] < dist[best[f]]:
                best[f] = idx
        sel = np.array(sorted(best.values()), np.int64)
        if len(sel) < 2:
            return None
        p = _intersect(O[sel], D[sel])
    dist, _ = _ray_dist(p, O[sel], D[sel])
    return p, sel, float(np.sqrt(np.mean(dist ** 2)))


def arbitrate(instances: list[Instance], xyz: np.ndarray, labels: np.ndarray,
              min_radius_m: float = 0.0) -> tuple[list[Instance], list[Instance]]:
    """(kept, dropped): triangulation places, the projected point labels decide the class.

    Triangulation treats each class on its own, so a recogniser that calls one sign an exit
    sign in some frames and a door release in others yields two assets at one place. The
    project stage's per-point weighted vote (the paper's Eq. 2-3) integrates the class
    evidence of every frame at each point. A triangulated asset is dropped when more of the
    labelled points on its own body (within half its class's typical size, DESIGN §3.8, or
    `min_radius_m`) carry another class than its own. Where no labelled point lies on it (small
    ceiling assets have no points on them) it stands: a neighbour's points are no evidence, which
    is why the radius is the asset's size and not a fixed distance (0.3 m dropped 8 of case-two's
    ceiling assets next to emergency lights and pipes even with perfect masks)."""

    lab = np.asarray(labels)
    sel = lab > 0
    if not sel.any():
        return list(instances), []
    tree, cls = cKDTree(np.asarray(xyz)[sel]), lab[sel]
    kept, dropped = [], []
    for a in instances:
        near = cls[tree.query_ball_point(a.centroid_m, max(half_size_m(a.class_name), min_radius_m))]
        if len(near):
            counts = np.bincount(near, minlength=len(CLASS_NAMES) + 1)
            if counts[CLASS_NAMES.index(a.class_name) + 1] < counts.max():
                dropped.append(a)
                continue
        kept.append(a)
    return kept, dropped


def triangulate(rays: list[Ray], frames, params: TriangulationParams = TriangulationParams()) -> list[Instance]:
    """Assets from detection rays; `frames` (FrameView: pose + class mask) verify them."""
    P = params
    cands = []
    fs = _Frames.of(frames)
    for label in sorted({r.label for r in rays}):
        rs = [r for r in rays if r.label == label]
        if len(rs) < 2:
            continue
        O = np.array([r.origin for r in rs])
        D = np.array([r.direction for r in rs])
        pts = _pair_points(O, D, P)
        if len(pts) < P.cluster_min_points:
            continue
        cl = dbscan(pts, P.cluster_eps_m, P.cluster_min_points)
        for k in range(cl.max() + 1):
            # Rays to neighbouring assets on one wall are nearly coplanar and cross between them, so a
            # cluster of intersections can hold several assets: refine from several density peaks.
            for seed in _seeds(pts[cl == k], P.seed_separation_m):
                c = _refine(seed, rs, O, D, P)
                if c is None:
                    continue
                p, sel, rms = c
                hits, total, seen = _views(p, label, fs, P)
                if hits >= P.min_views and hits >= P.min_view_ratio * max(total, 1):
                    rays_used = {(label, int(i)) for i in sel}
                    cands.append((len(sel), label, p, rms, seen, hits / max(total, 1), rays_used,
                                  np.concatenate([O[sel], D[sel]], 1), sel))
    # Each ray belongs to one asset: accept candidates by support, each claiming its rays; a ghost
    # (where rays to different assets cross) loses the rays the real assets claimed before it.
    # Lazy greedy (a heap keyed on the free rays when last counted): a candidate's free rays only
    # fall as others claim theirs, so the top is taken once its recount still puts it first.
    claimed: set = set()
    kept: list = []
    heap = [(-c[0], c[3], i) for i, c in enumerate(cands)]
    heapq.heapify(heap)
    while heap:
        _neg, rms_i, i = heapq.heappop(heap)
        c = cands[i]
        free = c[6] - claimed
        if heap and (-len(free), rms_i, i) > heap[0]:
            heapq.heappush(heap, (-len(free), rms_i, i))
            continue
        if len(free) < P.min_rays:
            continue
        if len(free) < P.min_free_share * len(c[6]):
            free_dirs = c[7][[(c[1], int(i)) in free for i in c[8]], 3:]   # ray_arr's rows follow sel
            if not _fixes(free_dirs, P):
                continue
        if any(k[1] == c[1] and np.linalg.norm(k[2] - c[2]) < P.nms_m for k in kept):
            continue
        kept.append(c)
        claimed |= c[6]
    out = []
    for support, label, p, rms, seen, ratio, _ids, ray_arr, _sel in kept:
        conf = float(ratio * min(1.0, support / 8.0))
        inst = Instance(CLASS_NAMES[label - 1], p, np.full(3, rms), support, seen, conf, ray_arr)
        out.append(inst)
    return out
