"""Alignment of a reconstruction to the IFC model (paper §3.4, automated).

- the similarity and its least-squares fit (`umeyama`) are the runtime's (firebim.runtime.similarity).
- `from_control_frames`: where the camera stood at >= 3 frames, in model coordinates.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import pathlib

import numpy as np
from scipy.spatial.transform import Rotation

from firebim.runtime.similarity import AlignmentError, Similarity, residuals, umeyama, umeyama_upright


def read_control_frames(data: bytes | str | pathlib.Path, camera_height_m: float, floor_z_m: float = 0.0):
    """Rows `frame,x_m,y_m[,z_m]` (header optional); a missing z means the camera height above the floor.
    Refuses what would give a silently wrong transform: non-finite numbers, a frame given twice at two
    places (the same place twice is kept once)."""
    if isinstance(data, (str, pathlib.Path)) and pathlib.Path(data).is_file():
        text = pathlib.Path(data).read_text(encoding="utf-8-sig")
    else:
        text = data.decode("utf-8-sig") if isinstance(data, bytes) else str(data).lstrip("\ufeff")
    rows: list = []
    seen: dict[str, tuple[int, np.ndarray]] = {}
    for i, row in enumerate(csv.reader(io.StringIO(text))):
        if not row or row[0].strip().startswith("#"):
            continue
        if i == 0 and row[0].strip().lower() == "frame":
            continue
        if len(row) not in (3, 4):
            raise AlignmentError(f"control frames line {i + 1}: expected frame,x_m,y_m[,z_m], got {row}")
        try:
            xyz = [float(v) for v in row[1:]]
        except ValueError:
            raise AlignmentError(f"control frames line {i + 1}: not numbers: {row[1:]}") from None
        if not all(np.isfinite(xyz)):
            raise AlignmentError(f"control frames line {i + 1}: {row[0].strip()}: position {row[1:]} is not finite")
        if len(xyz) == 2:
            xyz.append(floor_z_m + camera_height_m)
        name, p = row[0].strip(), np.array(xyz)
        if name in seen:
            line, q = seen[name]
            if np.linalg.norm(p - q) > 0.05:
                raise AlignmentError(f"control frames line {i + 1}: {name} is given twice, {np.linalg.norm(p - q):.2f} m "
                                     f"apart (line {line}): which is right?")
            continue
        seen[name] = (i + 1, p)
        rows.append((name, p))
    if len(rows) < 3:
        raise AlignmentError(f"need at least 3 control frames, got {len(rows)}")
    xy = np.array([p[:2] for _, p in rows])
    spread = float(np.linalg.norm(xy - xy.mean(0), axis=1).max())
    if spread < 0.25:
        raise AlignmentError(f"the {len(rows)} control positions lie within {spread:.2f} m of one place: give frames "
                             f"spread along the walk, each with its own position")
    return rows


def stem(name: str) -> str:
    return name.rsplit("/", 1)[-1].rsplit(".", 1)[0]


# A reconstruction is metric (its scale comes from the camera height), so a control-frame transform's scale is
# about 1: far from it, the positions are in other units (millimetres give ~1000) or name the wrong frames.
CONTROL_SCALE_RANGE = (0.5, 2.0)
# Control frames that disagree with the walk by more than this (RMS, metres) are refused: a typo'd row, a frame
# given another frame's position.
CONTROL_MAX_RMS_M = 0.5


def from_control_frames(rows, centres_by_name: dict[str, np.ndarray], gravity_aligned: bool = True,
                        scale_range: tuple[float, float] = CONTROL_SCALE_RANGE, max_rms_m: float = CONTROL_MAX_RMS_M):
    """Similarity reconstruction -> model from control frames; returns (sim, residuals by frame).

    With a gravity-aligned reconstruction (what `reconstruct` produces) only scale, yaw and
    translation are estimated; otherwise a full Sim(3), which needs non-collinear frames.
    A transform that cannot be right is refused with its numbers: positions all at one place, a scale
    outside `scale_range`, an RMS residual above `max_rms_m`."""
    by_stem = {stem(k): v for k, v in centres_by_name.items()}
    src, dst, names = [], [], []
    for name, xyz in rows:
        c = by_stem.get(stem(name))
        if c is None:
            raise AlignmentError(f"control frame {name!r} is not a registered frame of the reconstruction")
        src.append(c)
        dst.append(xyz)
        names.append(name)
    S, T = np.array(src), np.array(dst)
    if gravity_aligned:
        sim = umeyama_upright(S, T)
    else:
        sv = np.linalg.svd(S - S.mean(0), compute_uv=False)
        if len(S) < 3 or sv[1] < 1e-3 * max(sv[0], 1e-12):
            raise AlignmentError("control frames are collinear: a full similarity is undetermined "
                                 "(add a frame off the line, or use the gravity-aligned reconstruction)")
        sim = umeyama(S, T)
    lo, hi = scale_range
    if not lo <= sim.scale <= hi:
        raise AlignmentError(f"control frames give scale {sim.scale:.4g}, but the reconstruction is metric (about 1, "
                             f"accepted {lo:g}-{hi:g}): are the positions in metres (millimetres give about 1000), "
                             f"and do they name the right frames?")
    res = residuals(sim, S, T)
    rms = float(np.sqrt(np.mean(res ** 2)))
    if rms > max_rms_m:
        worst = int(np.argmax(res))
        raise AlignmentError(f"control frames disagree with the walk: RMS residual {rms:.2f} m (limit {max_rms_m:g} m);"
                             f" worst {names[worst]} by {res[worst]:.2f} m: is its row right?")
    return sim, dict(zip(names, res.tolist()))


@dataclasses.dataclass
class AutoAlignment:
    similarity: Similarity | None
    fitness: float            # share of reconstruction wall points within `inlier_m` of the model's surfaces
    rms_m: float              # RMS distance of those inliers
    ambiguity: float          # fitness of the best clearly different candidate / best fitness
    accepted: bool
    reason: str
    candidates: list


def _sample_walls(elements, z0: float, band=(0.3, 2.2), spacing_m: float = 0.03) -> np.ndarray:
    import open3d as o3d
    o3d.utility.random.seed(0)  # sampling is random: fix it so alignment is repeatable
    pts = []
    for el in elements:
        if el.kind not in ("wall", "other"):
            continue
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(el.verts), o3d.utility.Vector3iVector(el.tris))
        area = m.get_surface_area()
        n = int(min(max(area / spacing_m ** 2, 50), 400_000))
        pts.append(np.asarray(m.sample_points_uniformly(n).points))
    if not pts:
        raise AlignmentError("the model has no walls to align to")
    p = np.concatenate(pts)
    return p[(p[:, 2] > z0 + band[0]) & (p[:, 2] < z0 + band[1])]


def _occupancy(xy: np.ndarray, origin: np.ndarray, shape: tuple, res: float) -> np.ndarray:
    """Points per cell of a (rows = y, cols = x) grid."""
    ij = np.floor((xy - origin) / res).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < shape[1]) & (ij[:, 1] < shape[0])
    flat = np.bincount(ij[ok, 1] * shape[1] + ij[ok, 0], minlength=shape[0] * shape[1])
    return flat.reshape(shape).astype(np.float32)


def _see_through(pts: np.ndarray, centres: np.ndarray, T: np.ndarray, scene,
                 margin_m: float = 0.15, k: int = 4) -> np.ndarray:
    """Per point of a fixed sample `pts` of the reconstruction: does the model say it is hidden behind a
    surface from each of its `k` nearest cameras? A wrong placement (e.g. a symmetric building turned
    180°) puts points seen through open doorways behind solid walls. One camera is not enough: the
    nearest one may stand on the far side of a partition from the point the others saw. The sample
    is the same for every T."""
    import open3d as o3d
    from scipy.spatial import cKDTree

    sim = Similarity.from_matrix(T)
    P = sim.apply(pts)
    C = sim.apply(centres)
    k = min(k, len(C))
    _, nn = cKDTree(C).query(P, k=k)
    nn = nn.reshape(len(P), k)
    hidden = np.ones(len(P), bool)
    for j in range(k):
        d = P - C[nn[:, j]]
        L = np.linalg.norm(d, axis=1)
        ok = L > 0.3
        h = np.zeros(len(P), bool)
        if ok.any():
            rays = np.concatenate([C[nn[ok, j]], d[ok] / L[ok, None]], 1).astype(np.float32)
            t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
            h[ok] = t < L[ok] - margin_m
        hidden &= h
    return hidden


# The evidence's cells: the points that favour a placement counted by the 25 cm cells they fall in, so
# that a lead means some amount of asymmetric structure, not a share of however many points the walk has.
EVIDENCE_CELL_M = 0.25


def _evidence(a_on_wall, a_hidden, b_on_wall, b_hidden, wall_xyz=None, sample_xyz=None) -> tuple:
    """Of the points on which placements A and B disagree, the share of all points that favour A and
    the share that favour B: a wall point explained by one and not the other, a sample point hidden
    behind a model surface under one and not the other. Points that neither explains (clutter the
    model does not hold: furniture, the assets themselves) or both explain say nothing about which
    placement is right, so they are left out. With the points' positions (in one frame, e.g. under A),
    also the number of EVIDENCE_CELL_M cells that hold points favouring A, and B."""
    fa_wall, fb_wall = a_on_wall & ~b_on_wall, b_on_wall & ~a_on_wall
    fa_hid, fb_hid = b_hidden & ~a_hidden, a_hidden & ~b_hidden
    for_a = float(np.mean(fa_wall) + np.mean(fa_hid))
    for_b = float(np.mean(fb_wall) + np.mean(fb_hid))
    if wall_xyz is None:
        return for_a, for_b

    def cells(wall_sel, hid_sel):
        pts = np.concatenate([wall_xyz[wall_sel], sample_xyz[hid_sel]])
        return len(np.unique(np.floor(pts / EVIDENCE_CELL_M).astype(np.int64), axis=0)) if len(pts) else 0
    return for_a, for_b, cells(fa_wall, fa_hid), cells(fb_wall, fb_hid)


# Reconstruction points the last ICP level fits (a random subset): 7 parameters need far fewer than
# the ~10^5 wall points of a large survey, and each point costs every iteration.
FINE_POINTS = 40_000
# Each ICP level stops after 50 iterations or once fitness and RMSE change by less than 1e-4
# (relative): Open3D's 1e-6 default spends iterations on sub-millimetre moves.
ICP_STOP = dict(max_iteration=50, relative_fitness=1e-4, relative_rmse=1e-4)


def _pin_floor(T: np.ndarray, xy: np.ndarray, floor_z_m: float) -> np.ndarray:
    """T with its height moved so that the reconstruction's floor at `xy` (z = 0 there) lands on the model's floor."""
    T = T.copy()
    p = np.r_[xy, 0.0]
    T[2, 3] += floor_z_m - float(T[2, :3] @ p + T[2, 3])
    return T


@dataclasses.dataclass
class AutoAlignParams:
    """The automatic alignment's acceptance thresholds an operator may set (`stage.align`; see auto_align)."""
    inlier_m: float = 0.05
    min_fitness: float = 0.35
    min_evidence_ratio: float = 3.0
    min_evidence_cells: int = 40
    # the search also tries the reconstruction scaled by 1 +- k * scale_step up to +-scale_search: its metric
    # scale comes from the camera height the survey gives, and a guess 10 cm off is 6 % (ICP alone recovers
    # about half of a 3 % error, so the walk is refused; tools/measure_alignment.py --scale-errors)
    scale_search: float = 0.06
    scale_step: float = 0.03


_AUTO = AutoAlignParams()


def auto_align(recon_xyz: np.ndarray, camera_centres: np.ndarray, elements, floor_z_m: float = 0.0,
               yaw_step_deg: float = 2.0, res_m: float = 0.2, inlier_m: float = _AUTO.inlier_m,
               min_fitness: float = _AUTO.min_fitness, min_evidence_ratio: float = _AUTO.min_evidence_ratio,
               min_evidence_cells: int = _AUTO.min_evidence_cells, max_candidates: int = 4,
               inside=None, search_only: bool = False, scale_search: float = _AUTO.scale_search,
               scale_step: float = _AUTO.scale_step) -> AutoAlignment:
    """Align a gravity-aligned metric reconstruction (floor at z = 0) to the model's walls.

    `inside` (optional): a function of model xy points -> bool per point, where the walk may stand
    (the spaces the survey names): only placements that put the walk there are considered, so a
    building of mirrored flats is aligned to the flat the survey says it walked. `search_only`: stop
    after the yaw and xy search; `fitness` is then its best score (a cheap first look at a storey).

    A search over yaw and xy translation scores how well the reconstruction's wall
    points fall on the model's walls (2-D, FFT correlation with a distance-based
    score); the best candidates are refined in 3-D by ICP with scale (Open3D).
    Refuses (accepted = False) when the best fit is poor or a clearly different
    candidate is not clearly worse (a symmetric building). "Clearly worse" is judged on
    the points where the two placements disagree: a wall point that lies on the model's
    surfaces under one placement and not under the other, a point that the model says is
    hidden behind a wall under one and not the other. Points both explain, or neither does
    (clutter the model does not hold), are no evidence either way. A corridor loop whose
    only asymmetry is a row of doorways fits 95 % of its points either way round; of the
    points that tell the two apart, most favour the right one. The best must be favoured
    by at least `min_evidence_ratio` times as many points as the runner-up, and its points
    must fill at least `min_evidence_cells` more 25 cm cells than the runner-up's: a lead in
    asymmetric structure (a stair, a partition, a doorway) that a few stray points cannot give.
    A share of all points would not do: in a large survey of a near-symmetric building
    (a duplex's two mirrored flats) the structure that tells the placements apart is a small
    share of everything seen, however clear it is.

    The reconstruction's metric scale comes from the camera height the survey gives, so it may be a few per
    cent off. ICP with scale corrects a small error, but a 3 % one already defeats the search on a 50 m loop (the
    walk is refused). When the walk is refused at its own scale, the search is repeated with the reconstruction
    scaled by 1 +- k * `scale_step` up to +-`scale_search`, and that result is kept if it is accepted (it is
    judged by the same rules). A walk accepted at its own scale is not searched again: a search over scales
    would cost several times as much and, on plain walls, can trade a right scale for a slightly better fit.
    ICP with scale scales about the points' centroid and vertical walls do not hold the height, so after each
    ICP level the reconstruction's floor (z = 0) is put back on the model's floor."""
    kw = dict(yaw_step_deg=yaw_step_deg, res_m=res_m, inlier_m=inlier_m, min_fitness=min_fitness,
              min_evidence_ratio=min_evidence_ratio, min_evidence_cells=min_evidence_cells,
              max_candidates=max_candidates, inside=inside, search_only=search_only)
    own = _auto_align(recon_xyz, camera_centres, elements, floor_z_m, scales=(1.0,), **kw)
    n_steps = int(round(scale_search / scale_step)) if scale_step > 0 else 0
    # beyond a tenth the acceptance refuses the correction anyway ("implausible correction")
    scales = [1.0 + k * scale_step for k in range(-n_steps, n_steps + 1) if abs(k * scale_step) <= 0.1]
    if own.accepted or search_only or len(scales) < 2:
        return own
    wide = _auto_align(recon_xyz, camera_centres, elements, floor_z_m, scales=scales, **kw)
    if wide.accepted:
        off = wide.similarity.scale - 1.0
        return dataclasses.replace(wide, reason=wide.reason + (
            f"; found by searching scales {scales[0]:.2f}-{scales[-1]:.2f}: the reconstruction was {abs(off):.1%} "
            f"{'small' if off > 0 else 'large'} (is the survey's camera height right?)"))
    return dataclasses.replace(own, reason=own.reason + f" (also searched scales {scales[0]:.2f}-{scales[-1]:.2f})")


def _auto_align(recon_xyz: np.ndarray, camera_centres: np.ndarray, elements, floor_z_m: float, yaw_step_deg: float,
                res_m: float, inlier_m: float, min_fitness: float, min_evidence_ratio: float, min_evidence_cells: int,
                max_candidates: int, inside, search_only: bool, scales) -> AutoAlignment:
    """auto_align with the search over the given scales of the reconstruction."""
    import cv2
    import open3d as o3d
    from scipy import fft as sfft

    model = _sample_walls(elements, floor_z_m)
    band = (recon_xyz[:, 2] > 0.3) & (recon_xyz[:, 2] < 2.2)
    rec = recon_xyz[band]
    if len(rec) < 100:
        return AutoAlignment(None, 0.0, 0.0, 1.0, False, f"only {len(rec)} reconstructed wall points", [])
    # model score image: high on walls, falling off over ~0.2 m
    rc = rec[:, :2].mean(0)
    # any rotation of the cloud at any scale searched fits
    reach = max(scales) * float(np.linalg.norm(rec[:, :2] - rc, axis=1).max()) + 1.0
    lo = model[:, :2].min(0) - reach
    hi = model[:, :2].max(0) + reach
    shape = (int(np.ceil((hi[1] - lo[1]) / res_m)) + 1, int(np.ceil((hi[0] - lo[0]) / res_m)) + 1)
    occ = _occupancy(model[:, :2], lo, shape, res_m) > 0
    dist = cv2.distanceTransform((~occ).astype(np.uint8), cv2.DIST_L2, 5) * res_m
    score_img = np.exp(-(dist / 0.15) ** 2).astype(np.float32)
    # Correlation by FFT with the model's transform computed once for every yaw (scipy's fftconvolve
    # would redo it 180 times): one padded size that fits any rotation of the cloud.
    rmax = int(np.ceil(2 * (reach - 1.0) / res_m)) + 3
    fshape = tuple(sfft.next_fast_len(n + rmax - 1, real=True) for n in shape)
    score_f = sfft.rfft2(score_img, fshape)
    cands = []
    for sc, yaw in itertools.product(scales, np.arange(0.0, 360.0, yaw_step_deg)):
        a = np.radians(yaw)
        R2 = sc * np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        xy = (rec[:, :2] - rc) @ R2.T
        rlo = xy.min(0)
        rshape = (int(np.ceil((xy[:, 1].max() - rlo[1]) / res_m)) + 1, int(np.ceil((xy[:, 0].max() - rlo[0]) / res_m)) + 1)
        if rshape[0] >= shape[0] or rshape[1] >= shape[1]:
            continue
        r_img = _occupancy(xy, rlo, rshape, res_m)
        r_img = np.minimum(r_img, 3.0)
        full = sfft.irfft2(score_f * sfft.rfft2(r_img[::-1, ::-1].astype(np.float32), fshape), fshape)
        corr = full[rshape[0] - 1:shape[0], rshape[1] - 1:shape[1]]   # the "valid" part
        if inside is not None:  # only offsets that put the walk's centre near where it may stand
            cc = (camera_centres[:, :2].mean(0) - rc) @ R2.T - rlo
            gy, gx = np.mgrid[0:corr.shape[0], 0:corr.shape[1]]
            pos = np.c_[lo[0] + gx.ravel() * res_m + cc[0], lo[1] + gy.ravel() * res_m + cc[1]]
            ok = inside(pos, near_m=1.5).reshape(corr.shape)
            if not ok.any():
                continue
            corr = np.where(ok, corr, -np.inf)
        k = int(np.argmax(corr))
        iy, ix = np.unravel_index(k, corr.shape)
        t = lo + np.array([ix, iy]) * res_m - rlo  # xy offset after rotation about rc
        cands.append((float(corr[iy, ix] / r_img.sum()), yaw, t, sc))
    cands.sort(key=lambda c: -c[0])
    if search_only:
        return AutoAlignment(None, cands[0][0] if cands else 0.0, 0.0, 1.0, False, "search only", [])
    if not cands:
        return AutoAlignment(None, 0.0, 0.0, 1.0, False, "no placement puts the walk inside the given spaces"
                             if inside is not None else "the reconstruction is larger than the model", [])
    model_pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model))
    scene = o3d.t.geometry.RaycastingScene()          # every surface: what hides what
    walls_scene = o3d.t.geometry.RaycastingScene()    # what the points are fitted to (as _sample_walls)
    for el in elements:
        v, tri = o3d.core.Tensor(el.verts.astype(np.float32)), o3d.core.Tensor(el.tris.astype(np.uint32))
        scene.add_triangles(v, tri)
        if el.kind in ("wall", "other"):
            walls_scene.add_triangles(v, tri)
    # Open3D builds the target's KD-tree on every ICP call, and a large building's walls are ~10^6
    # samples even on 5 cm voxels (case-two: 792 000): the coarse levels fit 15 000 of the
    # reconstruction's points to 10 cm voxels of the walls within 1 m of the placement, the fine level
    # FINE_POINTS of them to the 5 cm voxels there. Whether a point lies on the model is then judged
    # against the triangles themselves (exact distance), not the samples.
    target = model_pcd.voxel_down_sample(0.05)
    target_coarse = model_pcd.voxel_down_sample(0.10)
    rng = np.random.default_rng(0)
    rec_coarse = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        rec[rng.choice(len(rec), min(len(rec), 15_000), replace=False)]))
    rec_fine = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        rec[rng.choice(len(rec), min(len(rec), FINE_POINTS), replace=False)]))
    # the see-through test's sample: the same points for every placement
    sample = recon_xyz[np.random.default_rng(0).choice(len(recon_xyz), min(4000, len(recon_xyz)), replace=False)]

    def near(pcd, T, margin_m=1.0):
        moved = Similarity.from_matrix(T).apply(rec)
        box = o3d.geometry.AxisAlignedBoundingBox(moved.min(0) - margin_m, moved.max(0) + margin_m)
        return pcd.crop(box)
    refined, seeds = [], []
    for score, yaw, t, sc in cands:
        if len(seeds) >= max_candidates:
            break
        # the search returns the same placement at neighbouring yaws and scales: refine each placement once
        if any(abs((yaw - y + 180.0) % 360.0 - 180.0) <= 3 * yaw_step_deg and np.linalg.norm(t - u) < 0.5
               for y, u in seeds):
            continue
        seeds.append((yaw, t))
        a = np.radians(yaw)
        T0 = np.eye(4)
        T0[:3, :3] = sc * Rotation.from_euler("z", a).as_matrix()
        T0[:2, 3] = t - T0[:2, :2] @ rc
        T0[2, 3] = floor_z_m
        est = o3d.pipelines.registration.TransformationEstimationPointToPoint(with_scaling=True)
        T = T0
        coarse_target = near(target_coarse, T0)
        for thr in (0.3, 0.1, inlier_m):
            src, dst = (rec_coarse, coarse_target) if thr > inlier_m else (rec_fine, near(target, T))
            reg = o3d.pipelines.registration.registration_icp(src, dst, thr, T, est,
                                                              o3d.pipelines.registration.ICPConvergenceCriteria(**ICP_STOP))
            T = reg.transformation
            T = _pin_floor(T, rc, floor_z_m)
        dist = walls_scene.compute_distance(
            o3d.core.Tensor(Similarity.from_matrix(T).apply(rec).astype(np.float32))).numpy()
        on_wall = dist < inlier_m
        hidden = _see_through(sample, camera_centres, T, scene)
        fit, seen = float(on_wall.mean()), 1.0 - float(hidden.mean())
        rms = float(np.sqrt(np.mean(dist[on_wall] ** 2))) if on_wall.any() else 0.0
        refined.append({"score": fit * seen, "rms": rms, "T": T, "yaw": yaw, "search": score, "fit": fit,
                        "seen": seen, "on_wall": on_wall, "hidden": hidden})
    if inside is not None:  # the refined placement, camera by camera: at least 80 % where they may stand
        for r in refined:
            r["in_spaces"] = float(inside(Similarity.from_matrix(r["T"]).apply(camera_centres)).mean())
        refined = [r for r in refined if r["in_spaces"] >= 0.8]
        if not refined:
            return AutoAlignment(None, 0.0, 0.0, 1.0, False,
                                 "no placement puts the walk inside the given spaces", [])
    refined.sort(key=lambda r: -r["score"])
    best = refined[0]
    sim = Similarity.from_matrix(best["T"])

    def differs(T):
        d = np.linalg.norm(sim.apply(rec[:1]) - Similarity.from_matrix(T).apply(rec[:1]))
        R_rel = sim.rotation.T @ Similarity.from_matrix(T).rotation
        ang = np.degrees(np.arccos(np.clip((np.trace(R_rel) - 1) / 2, -1, 1)))
        return d > 0.5 or ang > 5.0

    runner = next((r for r in refined[1:] if differs(r["T"])), None)
    moved_rec, moved_sample = sim.apply(rec), sim.apply(sample)
    alt = runner["score"] if runner else 0.0
    ambiguity = alt / best["score"] if best["score"] > 0 else 1.0
    for_best, for_alt, cells_best, cells_alt = (
        _evidence(best["on_wall"], best["hidden"], runner["on_wall"], runner["hidden"], moved_rec, moved_sample)
        if runner else (1.0, 0.0, len(rec), 0))
    evidence_ratio = for_best / max(for_alt, 1e-6)
    ratio_txt = f"{evidence_ratio:.1f}:1" if for_alt > 0 else "none for the other"
    tilt = np.degrees(np.arccos(np.clip(sim.rotation[2, 2], -1, 1)))
    accepted, reason = True, "ok"
    if best["score"] < min_fitness:
        accepted, reason = False, (f"best fit too weak: {best['score']:.2f} of wall points within {inlier_m} m "
                                   f"(< {min_fitness})")
    elif evidence_ratio < min_evidence_ratio or cells_best - cells_alt < min_evidence_cells:
        accepted, reason = False, (f"ambiguous: of the points that tell the best placement from a different one "
                                   f"(fitting {ambiguity:.0%} as well), {for_best:.1%} of all points favour the best and "
                                   f"{for_alt:.1%} the other ({evidence_ratio:.1f}:1, needs {min_evidence_ratio:.0f}:1; "
                                   f"{cells_best} cells of 25 cm against {cells_alt}, needs a lead of "
                                   f"{min_evidence_cells}; symmetric layout?); give control frames")
    elif tilt > 3.0 or abs(np.log(sim.scale)) > 0.1:
        accepted, reason = False, f"implausible correction (tilt {tilt:.1f}°, scale {sim.scale:.3f})"
    cand_doc = [{"score": r["score"], "wall_fitness": r["fit"], "visible_share": r["seen"], "rms_m": r["rms"],
                 "search_yaw_deg": float(r["yaw"]),
                 "yaw_deg": float(np.degrees(np.arctan2(r["T"][1, 0], r["T"][0, 0]))),
                 "translation_m": np.round(r["T"][:3, 3], 3).tolist(), "different": bool(differs(r["T"])),
                 **({"in_spaces": r["in_spaces"]} if "in_spaces" in r else {}),
                 # (share of points for the best, for this one, cells for the best, for this one)
                 "evidence_vs_best": _evidence(best["on_wall"], best["hidden"], r["on_wall"], r["hidden"],
                                               moved_rec, moved_sample),
                 "matrix": np.round(r["T"], 6).tolist()}
                for r in refined]
    if accepted:
        reason = (f"ok: {best['score']:.1%} of the points explained; of the points that tell it from the best "
                  f"different placement, {for_best:.1%} of all points favour it and {for_alt:.1%} the other "
                  f"({ratio_txt}; {cells_best} cells of 25 cm against {cells_alt})")
    return AutoAlignment(sim if accepted else None, best["score"], best["rms"], ambiguity, accepted, reason, cand_doc)
