"""`firebim demo` and `firebim eval`: benchmark-world surveys through the pipeline, scored like the paper.

demo: synthesises (and caches) the demo scene, writes the control frames a
surveyor would mark on the floor plan (4 frames, 2 cm error), runs the survey
through the local stack over the bus with progress shown, and prints the
per-class table against the scene's ground truth.
eval: the same for case-one and case-two, each table beside the paper's.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import pathlib
import sys
import time

import numpy as np
import yaml

from firebim import resources, stack
from firebim.runner import build_request, run_in_process, write_timings
from firebim.runtime.surveys import fetch_outcome, submit, wait
from firebim.v1 import survey_pb2
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

CACHE = pathlib.Path(os.environ.get("FIREBIM_CACHE", pathlib.Path.home() / ".cache" / "firebim"))

PAPER = {
    "case-one": {"precision": 0.82, "recall": 0.67, "f1": 0.73, "distance_m": 0.620},
    "case-two": {"precision": 0.94, "recall": 0.84, "f1": 0.88, "distance_m": 0.428},
}


def scene_dir(scene_path: pathlib.Path) -> pathlib.Path:
    """The cached rendering of a scene (keyed by the scene file and the renderer's version)."""
    from firebim.world.synth import RENDER_VERSION
    h = hashlib.sha256(scene_path.read_bytes() + RENDER_VERSION.encode())
    return CACHE / "scenes" / f"{scene_path.stem}-{h.hexdigest()[:12]}"


def ensure_scene(scene_path: pathlib.Path, video: bool = False) -> pathlib.Path:
    from firebim.world.scene import load_scene
    from firebim.world.synth import synth
    d = scene_dir(scene_path)

    def cached() -> bool:
        return (d / "gt.json").exists() and (not video or (d / "video.mp4").exists())
    if cached():
        print(f"scene {scene_path.stem}: cached in {d}", file=sys.stderr)
        return d
    d.parent.mkdir(parents=True, exist_ok=True)
    # one renderer per scene: a second process (another run, a parallel test) waits for the first and then
    # uses its frames, instead of both writing the same files (a reader could see a frame half written)
    with open(d.parent / f".{d.name}.lock", "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"scene {scene_path.stem}: another process is rendering it into {d}; waiting", file=sys.stderr)
            fcntl.flock(lock, fcntl.LOCK_EX)
        if cached():
            print(f"scene {scene_path.stem}: cached in {d}", file=sys.stderr)
            return d
        print(f"scene {scene_path.stem}: rendering into {d}", file=sys.stderr)

        def progress(i, n):
            if i % 10 == 0 or i == n:
                print(f"  rendered {i}/{n} frames", file=sys.stderr, flush=True)
        synth(load_scene(scene_path), d, video, progress)
    return d


def control_frames(d: pathlib.Path, n: int = 4, noise_m: float = 0.02, seed: int = 0) -> pathlib.Path:
    """Where the camera stood at n frames spread along the walk, with surveyor-like error."""
    frames = json.loads((d / "poses.json").read_text())["frames"]
    rng = np.random.default_rng(seed)
    idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
    lines = ["frame,x_m,y_m"]
    for i in idx:
        c = np.array(frames[i]["world_from_camera"])[:3, 3]
        lines.append(f"{frames[i]['name']},{c[0] + rng.normal(0, noise_m):.3f},{c[1] + rng.normal(0, noise_m):.3f}")
    p = d / "control_frames.csv"
    tmp = p.with_suffix(f".{os.getpid()}.tmp")   # atomic: another run may be reading the same scene's file
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(p)
    return p


def camera_height(d: pathlib.Path) -> float:
    """The camera height a rendered scene's survey is given: its `stated_camera_height_m` if it has one, else the
    height it was rendered at."""
    survey = yaml.safe_load((d / "scene.yaml").read_text())["survey"]
    stated = survey.get("stated_camera_height_m")
    return float(stated if stated is not None else survey.get("camera_height_m", DEFAULT_CAMERA_HEIGHT_M))


def run_scene(scene: str, out: pathlib.Path, in_process: bool = False, timeout_s: float = 7200,
              auto_align: bool = False) -> dict:
    """One benchmark scene through the pipeline and the paper's evaluator. The survey is aligned by
    the scene's control frames (4 frames, 2 cm error), or with `auto_align` by the bim-writer's
    automatic alignment with no control input."""
    from firebim.world.evaluate import evaluate_files, format_table
    scene_path = resources.scene_path(scene)
    d = ensure_scene(scene_path)
    ctl = None if auto_align else control_frames(d)
    out.mkdir(parents=True, exist_ok=True)
    sid = f"{scene_path.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    t0 = time.time()
    if in_process:
        st = run_in_process(lambda store: build_request(store, sid, d / "frames", None, d / "model.ifc",
                                                        camera_height(d), ctl), str(out))
    else:
        with stack.client_session() as s:
            stack.wait_ready(s)
            submit(s, frames=d / "frames", ifc=d / "model.ifc", survey_id=sid, camera_height_m=camera_height(d),
                   control_frames=ctl)
            st = wait(s, sid, None, timeout_s, on_poll=stack.heal)
            if st is None:
                raise SystemExit(f"survey {sid} did not finish in {timeout_s:.0f}s")
            if st.outcome.inventory_json.sha256:
                fetch_outcome(s, st.outcome, out)
        timings = write_timings(st, out)
        peaks = stack.peak_memory()
        if peaks:
            timings["peak_rss_mib"] = peaks
            (out / "timings.json").write_text(json.dumps(timings, indent=1))
            print("peak memory per service (MiB): " + ", ".join(f"{k} {v:.0f}" for k, v in sorted(peaks.items())),
                  file=sys.stderr)
    wall = time.time() - t0
    if st.state != survey_pb2.SURVEY_STATE_SUCCEEDED:
        raise SystemExit(f"survey {sid} failed: {st.failure.message}")
    res = evaluate_files(out / "inventory.json", d / "gt.json")
    (out / "evaluation.json").write_text(json.dumps(res, indent=1))
    print(format_table(res, f"\n{scene}: {len(json.loads((d / 'poses.json').read_text())['frames'])} frames, "
                            f"{wall:.0f} s end to end"))
    return {"scene": scene, "dir": str(d), "result": res, "wall_seconds": wall}


def demo_main(a) -> int:
    started = False
    if not a.in_process:
        started = stack.ensure(stack.parse_workers(a.workers))
    try:
        out = pathlib.Path(a.out)
        r = run_scene(a.scene, out, a.in_process)
        print("\noutputs:")
        for n in ("enriched.ifc", "inventory.json", "report.html", "timings.json", "evaluation.json"):
            print(f"  {out / n}")
        print(f"  ground truth: {pathlib.Path(r['dir']) / 'gt.json'}")
    finally:
        if started and not a.keep:
            stack.down()
    return 0


def eval_main(a) -> int:
    from firebim.world.evaluate import _pct
    started = False
    if not a.in_process:
        started = stack.ensure(stack.parse_workers(a.workers))
    try:
        rows = []
        for scene in a.scenes:
            r = run_scene(scene, pathlib.Path(a.out) / pathlib.Path(scene).stem, a.in_process, auto_align=a.auto_align)
            rows.append((scene, r["result"]["average"], PAPER.get(scene)))
        print(f"\n{'scene':<10}{'':>6}{'P':>7}{'R':>7}{'F1':>7}{'d (m)':>9}")
        for scene, ours, paper in rows:
            d = "-" if ours["distance_m"] is None else f"{ours['distance_m']:.3f}"
            print(f"{scene:<10}{'ours':>6}{_pct(ours['precision']):>7}{_pct(ours['recall']):>7}{_pct(ours['f1']):>7}{d:>9}")
            if paper:
                print(f"{'':<10}{'paper':>6}{_pct(paper['precision']):>7}{_pct(paper['recall']):>7}"
                      f"{_pct(paper['f1']):>7}{paper['distance_m']:>9.3f}")
    finally:
        if started:
            stack.down()
    return 0


def register(sub) -> None:
    p = sub.add_parser("demo", help="synthesise the demo scene, run it through the local stack, print the scores")
    p.add_argument("--scene", default="smoke", help="scene under scenes/ (default smoke)")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--workers", nargs="*", default=[], metavar="STAGE=N")
    p.add_argument("--in-process", action="store_true", help="run the stages in this process instead of the stack")
    p.add_argument("--keep", action="store_true", help="leave the stack running afterwards")
    p.set_defaults(func=demo_main)
    p = sub.add_parser("eval", help="case-one and case-two beside the paper's Tables 5 and 6",
                       description="Render (once, cached) each benchmark scene, run it through the local stack "
                                   "(started if not running, stopped afterwards), score its inventory with the "
                                   "paper's Eqs. (4)-(7) and print it beside the paper's Table 5 / 6.")
    p.add_argument("--scenes", nargs="*", default=["case-one", "case-two"],
                   help="bundled scene names or scene files (e.g. scenes/shared/fzk-haus-survey.yaml)")
    p.add_argument("--out", default="out/eval", help="output folder, one sub-folder per scene (default out/eval)")
    p.add_argument("--workers", nargs="*", default=["segment=2"], metavar="STAGE=N",
                   help="workers per stage when the stack is started here (default segment=2)")
    p.add_argument("--in-process", action="store_true", help="run the stages in this process instead of the stack")
    p.add_argument("--auto-align", action="store_true",
                   help="no control frames: the bim-writer aligns the survey to the model by itself")
    p.set_defaults(func=eval_main)
