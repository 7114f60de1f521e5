"""`firebim synth SCENE.yaml --out DIR`: a synthetic 360° survey with ground truth.

Writes into DIR: frames/*.jpg, instances/*.png (uint16 per-pixel instance ids:
0 building, k = asset k of gt.json, 65535 surveyor), poses.json, gt.json (the
asset file format), model.ifc (the model used), scene.yaml (as run),
stats.json, and video.mp4 with --video. Same scene and seed: same bytes.
"""
from __future__ import annotations

import json
import logging
import math
import pathlib
import shutil
import sys
import time

import cv2
import numpy as np
import open3d as o3d
import yaml

from . import assets as asset_lib
from . import assets_real
from . import camera as camera_lib
from firebim.runtime.ifcmodel import choose_storey, open_model, tessellate
from .ifcgen import corridor_loop
from .render import SURVEYOR_ID, PlacedAsset, World
from .scene import Scene, SceneError, load_scene

log = logging.getLogger(__name__)
ASSET_SCHEMA = "firebim.assets/v1"
# Bump when a change alters rendered output: cached scenes are keyed by it.
RENDER_VERSION = "1"


# How far a scene's asset position may be from the surface it mounts on. An asset further away is an
# error that names it (earlier versions moved it silently to whatever wall a ray found, up to 20 m away).
MOUNT_TOLERANCE_M = 0.3
CEILING_TOLERANCE_M = 0.6


class UnmountedAsset(SceneError):
    """A scene asset or distractor that is not on a surface."""


class _Probe:
    """Ray queries against the building alone (to mount assets)."""

    def __init__(self, elements):
        self.scene = o3d.t.geometry.RaycastingScene()
        for el in elements:
            self.scene.add_triangles(o3d.core.Tensor(el.verts.astype(np.float32)),
                                     o3d.core.Tensor(el.tris.astype(np.uint32)))

    def cast(self, origins, dirs):
        rays = o3d.core.Tensor(np.concatenate([np.atleast_2d(origins), np.atleast_2d(dirs)], 1).astype(np.float32))
        ans = self.scene.cast_rays(rays)
        return ans["t_hit"].numpy(), ans["primitive_normals"].numpy()


def _frame(x, y, z) -> np.ndarray:
    return np.stack([x, y, z], axis=1)


def mount_asset(probe: _Probe, spec, model: asset_lib.AssetModel, where: str) -> np.ndarray:
    """world_from_local of an asset mounted on the nearest wall, the ceiling or the floor."""
    p = np.asarray(spec.position_m, np.float64)
    mount = spec.mount or (asset_lib.MOUNT[spec.cls] if hasattr(spec, "cls")
                           else asset_lib.DISTRACTOR_MOUNT[spec.kind])
    up = np.array([0.0, 0.0, 1.0])
    if mount in (asset_lib.WALL, asset_lib.FLOOR):
        if spec.facing_deg is not None:
            f = np.array([math.cos(math.radians(spec.facing_deg)), math.sin(math.radians(spec.facing_deg)), 0.0])
            t, n = probe.cast(p, -f)
            if not np.isfinite(t[0]):
                raise SceneError(f"{where}: no wall behind {spec.id} facing {spec.facing_deg}°")
            if t[0] > MOUNT_TOLERANCE_M:
                raise UnmountedAsset(f"{where}: {spec.id} at {np.round(p, 3).tolist()} is not on a wall: the wall "
                                     f"behind it (facing {spec.facing_deg}°) is {t[0]:.2f} m away (at most "
                                     f"{MOUNT_TOLERANCE_M} m)")
            wall_pt, normal = p - f * t[0], n[0].astype(np.float64)
        else:
            angles = np.linspace(0, 2 * np.pi, 32, endpoint=False)
            dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], 1)
            t, n = probe.cast(np.tile(p, (32, 1)), dirs)
            k = int(np.argmin(t))
            if not np.isfinite(t[k]):
                raise SceneError(f"{where}: no wall near {spec.id} at {p.tolist()}")
            if t[k] > MOUNT_TOLERANCE_M:
                raise UnmountedAsset(f"{where}: {spec.id} at {np.round(p, 3).tolist()} is not on a wall: the "
                                     f"nearest wall is {t[k]:.2f} m away (at most {MOUNT_TOLERANCE_M} m; "
                                     f"an opening such as a door has no wall to mount on)")
            wall_pt, normal = p + dirs[k] * t[k], n[k].astype(np.float64)
        normal[2] = 0.0
        normal /= np.linalg.norm(normal)
        if normal @ (p - wall_pt) < 0:
            normal = -normal
        if mount == asset_lib.FLOOR:
            tf, _ = probe.cast(p, -up)
            floor_z = p[2] - (tf[0] if np.isfinite(tf[0]) else p[2])
            wall_pt[2] = floor_z + model.extent[1] / 2 + 0.02
        z = normal
        y = up
        origin = wall_pt
    else:
        t, _ = probe.cast(p, up)
        if not np.isfinite(t[0]):
            raise SceneError(f"{where}: no ceiling above {spec.id} at {p.tolist()}")
        if t[0] > CEILING_TOLERANCE_M:
            raise UnmountedAsset(f"{where}: {spec.id} at {np.round(p, 3).tolist()} is not on the ceiling: it is "
                                 f"{t[0]:.2f} m below it (at most {CEILING_TOLERANCE_M} m)")
        origin = p + up * t[0]
        z = -up
        ang = math.radians(spec.facing_deg or 0.0)
        y = np.array([math.cos(ang), math.sin(ang), 0.0])
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, :3] = _frame(x, y, z)
    T[:3, 3] = origin
    return T


def walk_poses(path_m, spacing_m: float, floor_z: float, camera_height_m: float, sway_deg: float,
               sway_height_m: float, rng: np.random.Generator) -> list[np.ndarray]:
    pts = np.asarray(path_m, np.float64)
    seg = np.diff(pts, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    total = lengths.sum()
    n = max(int(total // spacing_m) + 1, 2)
    poses = []
    cum = np.concatenate([[0], np.cumsum(lengths)])
    for s in np.linspace(0, total, n):
        k = min(int(np.searchsorted(cum, s, side="right") - 1), len(seg) - 1)
        xy = pts[k] + seg[k] * ((s - cum[k]) / lengths[k])
        heading = math.atan2(seg[k][1], seg[k][0])
        yaw = heading + math.radians(rng.normal(0, sway_deg * 2))
        pitch = math.radians(rng.normal(0, sway_deg))
        roll = math.radians(rng.normal(0, sway_deg))
        fwd = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        down = np.array([0.0, 0.0, -1.0])
        right = np.cross(down, fwd)
        R = _frame(right, down, fwd)
        # small pitch (about camera x) and roll (about camera z)
        cp, sp, cr, sr = math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
        Rp = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
        Rr = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]])
        T = np.eye(4)
        T[:3, :3] = R @ Rp @ Rr
        T[:3, 3] = [xy[0], xy[1], floor_z + camera_height_m + rng.normal(0, sway_height_m)]
        poses.append(T)
    return poses


DISTRACTOR_ID0 = 60000  # with `distractor_ids`, distractor j is instance DISTRACTOR_ID0 + j (training sets only)


def build_world(scene: Scene, out: pathlib.Path | None = None, skip_unmounted: bool = False,
                distractor_ids: bool = False):
    """Model, storey, building meshes and placed assets of a scene. An asset that is not on a surface
    raises UnmountedAsset, or is left out with `skip_unmounted` (random training scenes)."""
    if scene.building.generate is not None:
        f = corridor_loop(scene.building.generate, scene.seed)
        model_path = None
    else:
        model_path = (pathlib.Path(scene.base_dir) / scene.building.ifc).resolve()
        f = open_model(str(model_path))
    storey, z0, z1 = choose_storey(f, scene.building.storey, str(model_path or "generated model"))
    elements = tessellate(f, z_range=(z0, z1))
    if not elements:
        raise SceneError(f"{model_path or 'generated model'}: no renderable elements on storey {storey.Name!r}")
    probe = _Probe(elements)
    rng = np.random.default_rng(scene.seed + 1000)
    real = scene.render.look == "real"
    version = scene.render.asset_version

    def build(cls, r):
        return assets_real.build_real(cls, r, version) if real else asset_lib.build(cls, r)
    build_distractor = assets_real.build_distractor_real if real else asset_lib.build_distractor

    def mounted(spec, model):
        """world_from_local, or None for an unmounted one that `skip_unmounted` leaves out."""
        try:
            return mount_asset(probe, spec, model, f"scene {scene.name}")
        except UnmountedAsset:
            if skip_unmounted:
                return None
            raise

    placed = []
    for i, spec in enumerate(scene.assets):
        model = build(spec.cls, np.random.default_rng([scene.seed, i, spec.variant or 0]))
        T = mounted(spec, model)
        if T is not None:
            placed.append(PlacedAsset(len(placed) + 1, spec.id, spec.cls, model, T))
    del rng
    others = []
    for i, spec in enumerate(scene.distractors):
        model = build_distractor(spec.kind, np.random.default_rng([scene.seed, 10_000 + i]))
        T = mounted(spec, model)
        if T is not None:  # instance 0: background (or its own id, for a training set's hard negatives)
            others.append(PlacedAsset(DISTRACTOR_ID0 + len(others) if distractor_ids else 0, spec.id, spec.kind,
                                      model, T))
    return f, model_path, storey, z0, elements, placed, others


def ceiling_lights(probe: _Probe, path_m, floor_z: float, spacing_m: float, others, rng) -> np.ndarray:
    """Point lights (x, y, z, power): one under the ceiling every `spacing_m` along the walk, jittered, and one
    in each ceiling-light distractor."""
    pts = np.asarray(path_m, np.float64)
    lights = []
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(np.linalg.norm(b - a) // spacing_m), 1)
        for s in (np.arange(n) + rng.uniform(0.2, 0.8, n)) / n:
            xy = a + (b - a) * s + rng.normal(0, 0.15, 2)
            o = np.array([xy[0], xy[1], floor_z + 1.0])
            t, _ = probe.cast(o, np.array([0.0, 0.0, 1.0]))
            if np.isfinite(t[0]):
                lights.append([xy[0], xy[1], o[2] + t[0] - 0.08, rng.uniform(0.6, 1.4)])
    for d in others:
        if d.cls == "ceiling_light":
            c = d.position_m
            lights.append([c[0], c[1], c[2] - 0.05, rng.uniform(0.8, 1.4)])
    return np.asarray(lights, np.float32).reshape(-1, 4)


def make_world(scene: Scene, elements, z0: float, placed, others) -> World:
    """The renderable world of a scene's building (build_world's elements, storey floor, placed assets and
    distractors), in its look: the real look's ceiling lights along the walk, its paint and ceilings."""
    look = scene.render
    lights = None
    if look.look == "real":
        lights = ceiling_lights(_Probe(elements), scene.survey.path_m, z0, look.light_spacing_m, others,
                                np.random.default_rng([scene.seed, 77]))
    return World(elements, placed + others, scene.seed, look=look.look, wall_texture=look.wall_texture,
                 floor_texture=look.floor_texture, lights=lights, ceiling_texture=look.ceiling_texture,
                 ceiling_bounce=look.ceiling_bounce)


def synth(scene: Scene, out_dir: str | pathlib.Path, video: bool = False, progress=None,
          skip_unmounted: bool = False, distractor_ids: bool = False) -> dict:
    out = pathlib.Path(out_dir)
    (out / "frames").mkdir(parents=True, exist_ok=True)
    (out / "instances").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    f, model_path, storey, z0, elements, placed, others = build_world(scene, out, skip_unmounted, distractor_ids)
    if model_path is None:
        f.write(str(out / "model.ifc"))
    else:
        shutil.copyfile(model_path, out / "model.ifc")
    look = scene.render
    world = make_world(scene, elements, z0, placed, others)
    camera_on = look.camera if look.camera is not None else look.look == "real"
    cam_rng = np.random.default_rng([scene.seed, 78])
    rng = np.random.default_rng(scene.seed)
    sv = scene.survey
    poses = walk_poses(sv.path_m, sv.spacing_m, z0, sv.camera_height_m, sv.sway_deg, sv.sway_height_m, rng)
    w, h = sv.resolution
    frames_doc = []
    seen = np.zeros(len(placed) + 1, np.int64)
    t_render = 0.0
    for i, T in enumerate(poses):
        name = f"frame_{i:04d}.jpg"
        tr = time.perf_counter()
        sv_geo = {"forward": T[:3, 2], "floor_z": z0} if sv.surveyor else None
        img, inst, _ = world.render(T, w, h, sv_geo)
        quality = sv.jpeg_quality
        if camera_on:
            cam = camera_lib.draw(cam_rng)
            img, quality = camera_lib.apply(img, cam, cam_rng), min(quality, cam.jpeg_quality)
        t_render += time.perf_counter() - tr
        cv2.imwrite(str(out / "frames" / name), img, [cv2.IMWRITE_JPEG_QUALITY, quality])
        cv2.imwrite(str(out / "instances" / name.replace(".jpg", ".png")), inst)
        ids, counts = np.unique(inst[inst != SURVEYOR_ID], return_counts=True)
        seen[ids[(ids > 0) & (ids <= len(placed))]] += 1
        frames_doc.append({"name": name, "world_from_camera": np.round(T, 9).tolist()})
        if progress:
            progress(i + 1, len(poses))
    (out / "poses.json").write_text(json.dumps({"frames": frames_doc}, indent=1))
    gt = {"schema": ASSET_SCHEMA, "units": "m", "scene": scene.name, "storey": storey.Name, "assets": [
        {"id": a.asset_id, "class": a.cls, "position_m": np.round(a.position_m, 6).tolist(),
         "instance_id": a.index, "normal": np.round(a.world_from_local[:3, 2], 6).tolist(),
         "extent_m": np.round(np.asarray(a.model.extent, np.float64), 4).tolist(),
         "frames_visible": int(seen[a.index])} for a in placed]}
    (out / "gt.json").write_text(json.dumps(gt, indent=1))
    raw = dict(scene.raw)
    if model_path is not None:
        raw["building"] = dict(raw["building"], ifc=str(model_path))
    (out / "scene.yaml").write_text(yaml.safe_dump(raw, sort_keys=False))
    if video:
        write_video(out / "frames", out / "video.mp4", fps=3.0)
    megapixels = len(poses) * w * h / 1e6
    stats = {"frames": len(poses), "resolution": [w, h], "assets": len(placed),
             "render_seconds": round(t_render, 3), "seconds_per_megapixel": round(t_render / megapixels, 4),
             "total_seconds": round(time.perf_counter() - t0, 3),
             "assets_never_visible": [a.asset_id for a in placed if seen[a.index] == 0]}
    (out / "stats.json").write_text(json.dumps(stats, indent=1, sort_keys=True))
    return stats


def write_video(frames_dir: pathlib.Path, path: pathlib.Path, fps: float = 3.0) -> None:
    """Encode the frames as an mp4 (the walk at `fps`)."""
    import subprocess
    cmd = ["ffmpeg", "-y", "-loglevel", "error", "-framerate", str(fps), "-i", str(frames_dir / "frame_%04d.jpg"),
           "-c:v", "libx264", "-preset", "veryfast", "-crf", "18", "-pix_fmt", "yuv420p", "-threads", "1",
           "-fflags", "+bitexact", "-flags:v", "+bitexact", str(path)]
    subprocess.run(cmd, check=True)


def main_cli(scene_path: str, out: str, video: bool = False, spacing_m: float | None = None,
             resolution: str | None = None) -> int:
    try:
        scene = load_scene(scene_path)
        if spacing_m is not None:
            if not (math.isfinite(spacing_m) and 0.05 <= spacing_m <= 20):
                raise SceneError(f"--spacing-m {spacing_m}: must be between 0.05 and 20 m")
            scene.survey.spacing_m = spacing_m
        if resolution is not None:
            try:
                w, h = (int(v) for v in resolution.lower().split("x"))
            except ValueError:
                raise SceneError(f"--resolution {resolution!r}: expected WxH, e.g. 2048x1024") from None
            if w != 2 * h or not 64 <= h <= 8192:
                raise SceneError(f"--resolution {resolution}: must be 2:1 with a height of 64 to 8192 px")
            scene.survey.resolution = (w, h)
    except SceneError as exc:
        print(f"firebim synth: {exc}", file=sys.stderr)
        return 2

    def progress(i, n):
        if i == n or i % 10 == 0:
            print(f"rendered {i}/{n} frames", file=sys.stderr, flush=True)

    try:
        stats = synth(scene, out, video, progress)
    except (SceneError, ValueError) as exc:
        print(f"firebim synth: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(stats, indent=1, sort_keys=True))
    return 0
