"""A benchmark scene in this process with ground-truth recognition: the inventory, scored, and its fingerprint.

    python tools/oracle_inventory.py case-one [--out inventory.json]

Every stage real except segmentation, which answers with the benchmark world's ground truth
(services/world/oracle_segment.py); the SfM resumes from the local stack's cache (tools/sfmcache.py);
aligned by the scene's control frames (4 frames, 2 cm error). The fingerprint is the sha256 of the
assets' classes and positions (to the millimetre), so two trees (before and after a refactor) can be
compared: `PYTHONPATH=<other checkout's package> python tools/oracle_inventory.py case-one`.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import pathlib
import shutil
import sys
import tempfile

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))


def fingerprint(inventory: dict) -> str:
    rows = sorted((a["class"], *[round(float(v), 3) for v in a["position_m"]]) for a in inventory["assets"])
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()[:16]


def difference(a: dict, b: dict) -> dict:
    """How two inventories of one scene differ: assets per class in each, and the largest distance between
    matched assets of a class (optimal matching)."""
    import numpy as np
    from scipy.optimize import linear_sum_assignment
    by = {}
    for k, inv in (("a", a), ("b", b)):
        for x in inv["assets"]:
            by.setdefault(x["class"], {"a": [], "b": []})[k].append(x["position_m"])
    counts, worst = {}, 0.0
    for c, d in by.items():
        A, B = np.array(d["a"]).reshape(-1, 3), np.array(d["b"]).reshape(-1, 3)
        if len(A) != len(B):
            counts[c] = (len(A), len(B))
        if len(A) and len(B):
            D = np.linalg.norm(A[:, None] - B[None], axis=2)
            r, k = linear_sum_assignment(D)
            worst = max(worst, float(D[r, k].max()))
    return {"count_differences": counts, "max_distance_m": round(worst, 4)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", help="a bundled scene's name (smoke, case-one, case-two)")
    ap.add_argument("--out", help="write the inventory here too")
    ap.add_argument("--compare", help="an inventory of the same scene (e.g. --out of another tree's run): how it differs")
    a = ap.parse_args()
    import firebim
    from firebim import resources
    from firebim.demo import camera_height, control_frames, ensure_scene
    from firebim.runner import build_request, run_in_process
    from firebim.world.evaluate import evaluate_files
    from firebim.world.oracle_segment import SPEC, write_index
    from sfmcache import STACK_SFM_CACHE
    d = ensure_scene(resources.scene_path(a.scene))
    work = pathlib.Path(tempfile.mkdtemp(prefix="firebim-oracle-"))
    try:
        (work / "work").mkdir()
        STACK_SFM_CACHE.mkdir(parents=True, exist_ok=True)
        os.symlink(STACK_SFM_CACHE, work / "work" / "reconstruct")     # resume the cached SfM
        write_index(work / "oracle.json", [(d, "")])
        os.environ["FIREBIM_ORACLE_INDEX"] = str(work / "oracle.json")
        out = work / "out"
        ctl = control_frames(d)
        st = run_in_process(lambda store: build_request(store, f"oracle-{a.scene}", d / "frames", None,
                                                        d / "model.ifc", camera_height(d), ctl),
                            str(out), work_dir=str(work), handlers={"segment": SPEC})
        inv_path = out / "inventory.json"
        if not inv_path.exists():
            print(f"{a.scene}: the survey did not finish: {st.failure.message}", file=sys.stderr)
            return 1
        inv = json.loads(inv_path.read_text())
        res = evaluate_files(inv_path, d / "gt.json")["average"]
        if a.out:
            shutil.copyfile(inv_path, a.out)
        doc = {"scene": a.scene, "package": str(pathlib.Path(firebim.__file__).parent), "assets": len(inv["assets"]),
               "fingerprint": fingerprint(inv), "precision": res["precision"], "recall": res["recall"], "f1": res["f1"]}
        if a.compare:
            doc["compared_with"] = a.compare
            doc.update(difference(inv, json.loads(pathlib.Path(a.compare).read_text())))
        print(json.dumps(doc))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
