"""SfM scale-out (#17): the wall time of a survey's reconstruction with 1 and with N reconstruct workers of one
thread each, the per-frame parts (features, matches) shared out as the queue shares them, and the one-task path
(one thread) as the baseline measured in the same run.

    python tools/bench_sfm_workers.py case-one [--first 60] [--workers 1,2] [--set KEY=VALUE ...]
    python tools/bench_sfm_workers.py --frames DIR [--camera-height 1.6]

Workers are processes running the reconstruct stage's own part functions (firebim.reconstruct.parts), each on one
thread, pulling the next part when done (a pool: what several workers on the queue do; a match part reads the
features it needs from a folder they are written to once, as a worker fetches them from the store, without the bus's
transfers); the mapping then runs as one task (or, with `--set revisit_pairs_per_part=96`, as
the coordinator then cuts it: the first mapping, the revisit pairs' matches in the pool, then the mapping that closes
the loop), on a worker of the pool. Each worker (and the mapping) is held to one core of
its own (CPU affinity, as a container given one CPU is; `--no-pin`: not held): COLMAP's matching runs its matcher
and its verifier in threads of their own even with one thread asked for (a part took 5.45 s of CPU in 4.48 s), so an
unpinned lone worker borrows the idle core and the comparison with two is not one of one core per worker. Prints one
JSON row per run (each phase's wall time, and the CPU seconds the workers spent in the parts themselves: the same
parts costing more CPU with two workers than with one is contention, not waiting) and the ratio of each run's wall
time to the one-worker run's; `make bench-sfm-workers`. Pause other work on the machine first.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))


def _pin(core: int | None) -> None:
    """Hold this process (and the threads it starts) to one core; None: to every core."""
    os.sched_setaffinity(0, set(range(os.cpu_count() or 1)) if core is None else {core % (os.cpu_count() or 1)})


@contextlib.contextmanager
def _pinned(on: bool):
    """This process on core 0 within (with `on`), on every core again after."""
    if on:
        _pin(0)
    try:
        yield
    finally:
        _pin(None)


def _start_worker(counter, pin: bool) -> None:
    """A pool worker's initializer: with `pin`, the next free core is its own."""
    with counter.get_lock():
        k = counter.value
        counter.value += 1
    if pin:
        _pin(k)


def _warm(seconds: float) -> None:
    import importlib
    for mod in ("pycolmap", "firebim.reconstruct.parts"):   # what a running worker has loaded already
        importlib.import_module(mod)
    time.sleep(seconds)   # so that every worker of the pool takes one


def _extract(args):
    from firebim.reconstruct import parts
    paths, work, params = args
    blobs, _ = parts.extract(paths, work, params)
    return blobs


def _match(args):
    """A match part; its features read from the pool's store folder (as a worker fetches them from the store)."""
    from firebim.reconstruct import parts
    pairs, frames, store, names, work, params = args
    return parts.match(pairs, frames, {n: (store / f"{n}.npz").read_bytes() for n in names}, work, params)


def _mapping(args):
    """A mapping task on a pool worker: its parts read from the pool's store folder (as a worker fetches them from
    the store). `first` given ("first"): the survey's first mapping and its revisit pairs; else the mapping, or with
    `closing` (the first mapping's models, the revisit pairs and the files of their match parts) the mapping that
    closes the loop."""
    from firebim.reconstruct.stage import first_mapping, reconstruct
    kind, frames, store, names, match_files, work, params, cam_h, closing = args
    given = ({n: (store / f"{n}.npz").read_bytes() for n in names}, [f.read_bytes() for f in match_files])
    if kind == "first":
        return first_mapping(frames, work, params, parts=given)
    if closing is None:
        return reconstruct(frames, work, cam_h, params, parts=given)
    models, pairs, revisit_files = closing
    return reconstruct(frames, work, cam_h, params, parts=given, first=models,
                       revisits=(pairs, [f.read_bytes() for f in revisit_files]))


def _put(store: pathlib.Path, prefix: str, blobs: list[bytes]) -> list[pathlib.Path]:
    """Parts written once to the pool's store folder; their files."""
    files = [store / f"{prefix}-{k}.npz" for k in range(len(blobs))]
    for f, b in zip(files, blobs):
        f.write_bytes(b)
    return files


def run_parts(frames: pathlib.Path, names: list[str], work: pathlib.Path, params, workers: int, cam_h: float,
              pin: bool = True, settings: dict | None = None) -> dict:
    """The survey's parts cut as the coordinator cuts them (reconstruct/inputs.py), computed by `workers`
    processes (each held to a core of its own with `pin`), then the mapping, on one of them. Where the coordinator
    shares out the revisit pass (`revisits_as_tasks` of `settings`), the mapping is the first mapping, the revisit
    pairs' match parts, and the mapping that closes the loop: with one worker in the first mapping's folder (the same
    worker), with more in a folder of its own (another worker, which assembles the database again: the dearer
    case)."""
    import multiprocessing

    from firebim.reconstruct import parts
    from firebim.reconstruct.inputs import feature_inputs, match_inputs, revisit_inputs, revisits_as_tasks
    from firebim.v1 import stages_pb2, survey_pb2
    ingest = stages_pb2.IngestOutput(frames=[stages_pb2.Frame(name=n, index=i) for i, n in enumerate(names)])
    req = survey_pb2.SurveyRequest(survey_id="bench")
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_start_worker,
                                initargs=(ctx.Value("i", 0), pin)) as pool:
        list(pool.map(_warm, [0.5] * workers))   # workers are long-lived: their start-up is not the survey's
        t0 = time.perf_counter()
        feats = {}
        tasks = feature_inputs(req, ingest, params.frames_per_part)
        jobs = [([frames / f.name for f in t.frames], work / f"s-f{k}", params) for k, t in enumerate(tasks)]
        for blobs in pool.map(_extract, jobs):
            feats.update(blobs)
        t1 = time.perf_counter()
        refs = [stages_pb2.SfmPart(kind="features", frame=n, blob={"sha256": "0" * 64}) for n in feats]
        # the features where every worker reads them, written once (as the blob store holds them; counted in the
        # matches phase, as a put), not pickled to each match job that needs them (each frame is in ~9): that
        # copying, in this process, ran on the workers' cores
        store = work / "store"
        store.mkdir(parents=True, exist_ok=True)
        for n, blob in feats.items():
            (store / f"{n}.npz").write_bytes(blob)
        jobs = [([(p.first, p.second) for p in t.pairs], frames, store, [f.name for f in t.frames],
                 work / f"s-m{k}", params)
                for k, t in enumerate(match_inputs(req, ingest, refs, params.overlap, params.match_frames_per_part))]
        matches = list(pool.map(_match, jobs))
        t2 = time.perf_counter()
        # the mapping tasks on a worker of the pool too, as the queue gives them to one (in this driver, which holds
        # every part, they ran 19-52 % slower after the two-worker pool than after the one-worker one in sessions
        # 29-30, and 2x slower than alone in session 32's first runs)
        match_files = _put(store, "match", matches)
        common = (frames, store, sorted(feats), match_files)
        shared, revisits = revisits_as_tasks(settings or {}), []
        if shared:
            models, pairs, _ = pool.submit(_mapping, ("first", *common, work / "sfm", params, cam_h, None)).result()
            t_first = time.perf_counter()
            jobs = [([(p.first, p.second) for p in t.pairs], frames, store, [f.name for f in t.frames],
                     work / f"s-r{k}", params)
                    for k, t in enumerate(revisit_inputs(req, ingest, refs, pairs, params.revisit_pairs_per_part))]
            revisits = list(pool.map(_match, jobs))
            t_revisits = time.perf_counter()
            closing = (models, pairs, _put(store, "revisit", revisits))
            res = pool.submit(_mapping, ("close", *common, work / ("sfm" if workers == 1 else "close"), params,
                                         cam_h, closing)).result()
        else:
            res = pool.submit(_mapping, ("map", *common, work / "sfm", params, cam_h, None)).result()
        t3 = time.perf_counter()
    phases = ({"first_mapping_s": t_first - t2, "revisit_matches_s": t_revisits - t_first, "close_s": t3 - t_revisits,
               "revisit_tasks": len(revisits)} if shared else {})
    return {"res": res, "features_s": t1 - t0, "matches_s": t2 - t1, "mapping_s": t3 - t2, **phases, "wall_s": t3 - t0,
            # the CPU each part took its worker, as the part records it
            "features_cpu_s": sum(parts.summary(b, "features", n)[2] for n, b in feats.items()),
            "matches_cpu_s": sum(parts.summary(b, "matches", f"match part {k}")[2]
                                 for k, b in enumerate(matches + revisits))}


def accuracy(res, gt: dict | None) -> dict:
    from firebim.runtime.similarity import residuals, umeyama
    reg = [f for f in res.frames if f.registered]
    out = {"registered": len(reg), "frames": len(res.frames), "points": int(len(res.xyz)),
           **{k: res.stats[k] for k in ("extract_seconds", "match_seconds", "assemble_seconds", "map_seconds",
                                        "revisit_seconds", "points_seconds", "revisit_pairs", "revisit_pairs_verified",
                                        "revisit_used")
              if k in res.stats}}
    if gt:
        A = np.array([f.world_from_camera[:3, 3] for f in reg])
        B = np.array([gt[f.name][:3, 3] for f in reg])
        sim = umeyama(A, B)
        out.update(rmse_m=round(float(np.sqrt(np.mean(residuals(sim, A, B) ** 2))), 4),
                   scale_error=round(float(abs(sim.scale - 1.0)), 5))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", help="a bundled scene (rendered when missing), e.g. case-one")
    ap.add_argument("--frames", type=pathlib.Path, help="a folder of equirectangular frames instead of a scene")
    ap.add_argument("--first", type=int, default=0, help="only the first N frames (0: all)")
    ap.add_argument("--workers", default="1,2", help="worker counts to run, e.g. 1,2")
    ap.add_argument("--camera-height", type=float, default=1.6)
    ap.add_argument("--no-baseline", action="store_true", help="skip the one-task run")
    ap.add_argument("--no-pin", action="store_true",
                    help="do not hold each worker (and the one-task run) to one core of its own")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a stage.reconstruct setting")
    a = ap.parse_args()
    if bool(a.scene) == bool(a.frames):
        ap.error("give a scene or --frames DIR")
    from firebim.reconstruct.stage import ReconstructParams, reconstruct
    from firebim.runtime.config import ConfigError, build
    from firebim.serve import parse_sets
    try:
        settings = parse_sets(a.set)
        params = build(ReconstructParams, {**settings, "num_threads": 1}, "--set")
    except ConfigError as exc:
        ap.error(str(exc))
    gt, cam_h = None, a.camera_height
    if a.scene:
        import yaml
        from firebim.demo import ensure_scene
        from sfmcache import scene_yaml
        d = ensure_scene(scene_yaml(a.scene))
        src = d / "frames"
        cam_h = float(yaml.safe_load((d / "scene.yaml").read_text())["survey"].get("camera_height_m", 1.6))
        gt = {f["name"]: np.array(f["world_from_camera"]) for f in json.loads((d / "poses.json").read_text())["frames"]}
    else:
        src = a.frames
    names = sorted(p.name for p in src.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    names = names[:a.first] if a.first else names
    rows = []
    with tempfile.TemporaryDirectory(prefix="sfm-workers-") as tmp:
        frames = pathlib.Path(tmp) / "frames"
        frames.mkdir()
        for n in names:
            shutil.copyfile(src / n, frames / n)
        if not a.no_baseline:
            t0 = time.perf_counter()
            with _pinned(not a.no_pin):
                res = reconstruct(frames, pathlib.Path(tmp) / "one-task", cam_h, params)
            row = {"run": "one task, 1 thread", "wall_s": round(time.perf_counter() - t0, 1), **accuracy(res, gt)}
            rows.append(row)
            print(json.dumps(row), flush=True)
        for w in [int(x) for x in a.workers.split(",") if x]:
            r = run_parts(frames, names, pathlib.Path(tmp) / f"w{w}", params, w, cam_h, pin=not a.no_pin,
                          settings=settings)
            row = {"run": f"{w} worker(s), 1 thread each", **{k: round(v, 1) for k, v in r.items() if k != "res"},
                   **accuracy(r["res"], gt)}
            rows.append(row)
            print(json.dumps(row), flush=True)
    one = next((r["wall_s"] for r in rows if r["run"].startswith("1 worker")), None)
    task = next((r["wall_s"] for r in rows if r["run"].startswith("one task")), None)
    for r in rows:
        if one:
            r["ratio_to_one_worker"] = round(r["wall_s"] / one, 3)
        if task:
            r["ratio_to_one_task"] = round(r["wall_s"] / task, 3)
    print(json.dumps({"frames": len(names), "settings": settings, "pinned": not a.no_pin,
                      "ratios": {r["run"]: {k: r[k] for k in ("ratio_to_one_worker", "ratio_to_one_task") if k in r}
                                 for r in rows}}))
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "sfm-workers.json").write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
