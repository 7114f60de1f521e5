"""What the stages other than the model and SfM cost, against the model's own time (issue 7).

    python tools/measure_stage_cost.py case-two [--control-frames] [--faces 90]

Runs the scene in this process, one stage at a time on an idle machine (no contention to flatter
or blame anyone): every stage real except segmentation, which answers with the benchmark world's
ground truth (services/world/oracle_segment.py) so that its time can be left out; the SfM is
resumed from the cache of tools/measure_sfm.py / the local stack. The model's time is then
measured on its own: the bundled model through the segment stage function on `--faces` faces of
the same scene, half before the stages and half after (median of all), times the survey's face
count. Alignment is automatic unless --control-frames.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

NOT_COUNTED = ("segment", "reconstruct")


def model_times(d: pathlib.Path, n_faces: int) -> list[float]:
    import cv2
    from firebim.segment.service import load
    from firebim.segment.stage import segment_face
    from firebim.split.stage import Layout, split_panorama
    model, person = load({})
    layout = Layout()
    frames = sorted((d / "frames").glob("*.jpg"))
    step = max(1, len(frames) * 18 // max(n_faces, 1))
    times: list[float] = []
    for f in frames[::step]:
        img = cv2.imread(str(f))
        for face, pix in split_panorama(img, layout):
            t0 = time.perf_counter()
            segment_face(model, pix, face.pitch_deg, face.yaw_deg, face.fov_deg, person)
            times.append(time.perf_counter() - t0)
        if len(times) >= n_faces:
            break
    return times


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--control-frames", action="store_true", help="align by the scene's control frames")
    ap.add_argument("--faces", type=int, default=90, help="faces to time the model on (default 90)")
    a = ap.parse_args()
    from firebim.demo import camera_height, control_frames, ensure_scene
    from firebim.runner import build_request, run_in_process, write_timings
    from firebim.world.oracle_segment import SPEC, write_index
    from sfmcache import STACK_SFM_CACHE
    d = ensure_scene(ROOT / "scenes" / f"{a.scene}.yaml")
    work = pathlib.Path(tempfile.mkdtemp(prefix="firebim-cost-"))
    (work / "work").mkdir()
    STACK_SFM_CACHE.mkdir(parents=True, exist_ok=True)
    os.symlink(STACK_SFM_CACHE, work / "work" / "reconstruct")     # resume the cached SfM
    index = work / "oracle.json"
    write_index(index, [(d, "")])
    os.environ["FIREBIM_ORACLE_INDEX"] = str(index)
    out = work / "out"
    out.mkdir()
    ctl = control_frames(d) if a.control_frames else None
    # the model is timed before and after the stages (half the faces each): this machine's speed
    # drifts by up to 2x over minutes, and the two medians show by how much it did this time
    before = model_times(d, a.faces // 2)
    st = run_in_process(lambda store: build_request(store, f"cost-{a.scene}", d / "frames", None, d / "model.ifc",
                                                    camera_height(d), ctl),
                        str(out), work_dir=str(work), handlers={"segment": SPEC})
    doc = write_timings(st, out)
    if doc["state"] != "SURVEY_STATE_SUCCEEDED":
        print(f"survey failed: {doc.get('failure')}", file=sys.stderr)
        return 1
    faces = doc["stages"]["segment"]["tasks"]
    after = model_times(d, a.faces - a.faces // 2)
    per_face = float(np.median(before + after))
    model_s = per_face * faces
    print(f"model: median {np.median(before) * 1000:.0f} ms/face before the stages, {np.median(after) * 1000:.0f} after")
    others = {k: v["busy_seconds"] for k, v in doc["stages"].items() if k not in NOT_COUNTED}
    print(f"\n{a.scene}: {faces} faces; model {per_face * 1000:.0f} ms/face -> {model_s:.0f} s "
          f"({'control frames' if a.control_frames else 'automatic alignment'})")
    for k, v in others.items():
        print(f"  {k:<12}{v:8.1f} s  {100 * v / model_s:5.1f} % of the model")
    total = sum(others.values())
    print(f"  {'all':<12}{total:8.1f} s  {100 * total / model_s:5.1f} % of the model")
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / f"stage_cost_{a.scene}.json").write_text(json.dumps(
        {"scene": a.scene, "faces": faces, "model_s_per_face": per_face, "model_s": model_s, "stages_s": others,
         "model_s_per_face_before": float(np.median(before)), "model_s_per_face_after": float(np.median(after)),
         "share_of_model": total / model_s, "control_frames": a.control_frames}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
