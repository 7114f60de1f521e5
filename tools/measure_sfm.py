"""Measure SfM on benchmark scenes (issue 5): registration, camera-centre RMSE after Sim(3), metric scale,
time per frame, and growth with the number of frames.

    python tools/measure_sfm.py case-one case-two [--subsets 50,100] [--stack-cache] [--set overlap=6 ...]
    python tools/measure_sfm.py ../shared/data/pano/openmvg-360-flat --fresh [--set ...]

A folder of panoramas in place of a scene (real frames, no ground truth) is reconstructed in a work folder of
its own and reported without the ground-truth figures: frames registered, points, the fewest points a registered
frame observes, time.

--stack-cache runs in the folder the local stack's reconstruct service uses for the same frames, so a later
`make eval` resumes from these features and matches instead of recomputing them.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
from sfmcache import settings_tag  # noqa: E402


def measure(scene: str, n: int | None, stack_cache: bool, fresh: bool = False, settings: dict | None = None) -> dict:
    import yaml
    from firebim.runtime.similarity import residuals, umeyama
    from firebim.demo import ensure_scene
    from firebim.reconstruct.stage import ReconstructionError, ReconstructParams, reconstruct
    from firebim.runtime.config import build
    params = build(ReconstructParams, dict(settings or {}), "--set")
    if pathlib.Path(scene).is_dir():
        return measure_folder(pathlib.Path(scene), n, fresh, params, settings)
    from sfmcache import scene_yaml
    d = ensure_scene(scene_yaml(scene))
    frames = sorted((d / "frames").glob("*.jpg"))[:n] if n else sorted((d / "frames").glob("*.jpg"))
    cam_h = float(yaml.safe_load((d / "scene.yaml").read_text())["survey"].get("camera_height_m", 1.6))
    from sfmcache import scene_sfm_dir
    base = scene_sfm_dir(frames, stack_cache)
    # a run with settings of its own works in a folder of its own: the default reconstruction cached for the scene
    # (which `make eval` and the promote check resume from) is not replaced by an experiment's
    work = base / ("sfm" if not settings else f"sfm-{settings_tag(settings)}")
    if fresh:
        shutil.rmtree(work, ignore_errors=True)
    (base / "frames").mkdir(parents=True, exist_ok=True)
    paths = []
    for p in frames:
        q = base / "frames" / p.name
        if not q.exists():
            shutil.copyfile(p, q)
        paths.append(q)
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res = reconstruct(base / "frames", work, cam_h, params, frame_paths=paths)
    except ReconstructionError as exc:   # the quality gates at work (e.g. plain walls): a result in its own right
        return _refused(scene, settings, frames, exc, t0, c0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    gt = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((d / "poses.json").read_text())["frames"]}
    reg = [f for f in res.frames if f.registered]
    A = np.array([f.world_from_camera[:3, 3] for f in reg])
    B = np.array([gt[f.name][:3, 3] for f in reg])
    sim = umeyama(A, B)
    r = residuals(sim, A, B)
    return {"scene": scene, "settings": settings or {}, "frames": len(frames), "registered": len(reg), "registered_ratio": len(reg) / len(frames),
            "rmse_m": float(np.sqrt(np.mean(r ** 2))), "max_err_m": float(r.max()),
            "scale_error": float(abs(sim.scale - 1.0)), "seconds": round(wall, 1),
            "seconds_per_frame": round(wall / len(frames), 2),
            # CPU seconds of all threads: what growth is judged on, since wall time on a shared machine
            # moves with the other load
            "cpu_seconds": round(cpu, 1), "cpu_seconds_per_frame": round(cpu / len(frames), 2),
            **{k: res.stats[k] for k in ("extract_seconds", "match_seconds", "map_seconds", "revisit_seconds", "points_seconds",
                                         "revisit_pairs", "revisit_pairs_verified", "revisit_used", "points", "mode",
                                         "up_source", "mean_reprojection_error_px", "scale_source", "height_drift",
                                         "local_height_cv") if k in res.stats}}


def _refused(scene: str, settings: dict | None, frames: list, exc: Exception, t0: float, c0: float) -> dict:
    return {"scene": scene, "settings": settings or {}, "frames": len(frames), "refused": str(exc),
            "seconds": round(time.perf_counter() - t0, 1), "cpu_seconds": round(time.process_time() - c0, 1)}


def measure_folder(folder: pathlib.Path, n: int | None, fresh: bool, params, settings: dict | None) -> dict:
    """Real frames (no ground truth): registration, points and time, in ~/.cache/firebim/sfm-measure/<name>."""
    from firebim.reconstruct.stage import ReconstructionError, reconstruct
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))[:n]
    work = pathlib.Path.home() / ".cache" / "firebim" / "sfm-measure" / f"{folder.name}-{len(frames)}-{settings_tag(settings)}"
    if fresh:
        shutil.rmtree(work, ignore_errors=True)
    cam_h = 1.6   # no surveyed height: the scale is the default camera height's, and not judged
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        res = reconstruct(folder, work, cam_h, params, frame_paths=frames)
    except ReconstructionError as exc:
        return _refused(str(folder), settings, frames, exc, t0, c0)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    reg = [f.name for f in res.frames if f.registered]
    return {"scene": str(folder), "settings": settings or {}, "frames": len(frames), "registered": len(reg),
            "points": int(len(res.xyz)), "fewest_frame_points": min(res.stats["frame_points"].values(), default=0),
            "seconds": round(wall, 1), "cpu_seconds": round(cpu, 1),
            "cpu_seconds_per_frame": round(cpu / max(1, len(frames)), 2),
            **{k: res.stats[k] for k in ("extract_seconds", "match_seconds", "map_seconds", "mode",
                                         "mean_reprojection_error_px", "up_source", "scale_source",
                                         "height_drift") if k in res.stats}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--subsets", default="", help="also run on the first N frames, e.g. 50,100")
    ap.add_argument("--stack-cache", action="store_true")
    ap.add_argument("--fresh", action="store_true", help="discard cached features/matches first (for timings)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a stage.reconstruct setting for this run (e.g. overlap=6), checked as the config is")
    a = ap.parse_args()
    from firebim.runtime.config import ConfigError
    from firebim.serve import parse_sets
    try:
        settings = parse_sets(a.set)
    except ConfigError as exc:
        ap.error(str(exc))
    rows = []
    for s in a.scenes:
        for n in [int(v) for v in a.subsets.split(",") if v] + [None]:
            row = measure(s, n, a.stack_cache and n is None, a.fresh, settings)
            rows.append(row)
            print(json.dumps(row), flush=True)
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "sfm.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
