"""Subcommands of `firebim` other than `serve`: each a thin adapter over library code."""
from __future__ import annotations

import json
import sys


def register(sub) -> None:
    from services.runtime import stack
    stack.register(sub)
    from services import demo, runner
    runner.register(sub)
    demo.register(sub)

    p = sub.add_parser("synth", help="render a synthetic 360° survey with ground truth from a scene file",
                       description="Render a benchmark-world survey: frames/, instances/, poses.json, gt.json, "
                                   "model.ifc, scene.yaml, stats.json (and video.mp4 with --video).")
    p.add_argument("scene", help="scene YAML (see scenes/*.yaml)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--video", action="store_true", help="also write video.mp4 (3 fps)")
    p.set_defaults(func=lambda a: __import__("services.world.synth", fromlist=["x"]).main_cli(a.scene, a.out, a.video))

    p = sub.add_parser("evaluate", help="per-class P/R/F1/distance of predictions against ground truth (paper Eqs. 4-7)",
                       description="Match predicted assets to ground truth one-to-one per class within a distance "
                                   "and print the table of the paper's Tables 5-6.")
    p.add_argument("--pred", required=True, help="asset file (firebim.assets/v1) or an enriched IFC")
    p.add_argument("--gt", required=True, help="ground-truth asset file (gt.json)")
    p.add_argument("--max-dist-m", type=float, default=1.0, help="largest distance of a match (default 1.0 m)")
    p.add_argument("--json", help="write the table as JSON here")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("split", help="cut panoramas into the 18 faces of the modified cube-map",
                       description="Write <stem>_p<pitch>_y<yaw>.jpg per face and faces.json (rotations, intrinsics).")
    p.add_argument("panoramas", nargs="+", help="equirectangular images (2:1)")
    p.add_argument("--out", required=True)
    p.add_argument("--res", type=int, default=640, help="face side in pixels (default 640)")
    p.add_argument("--fov-deg", type=float, default=90.0)
    p.set_defaults(func=_split)


def _evaluate(a) -> int:
    from services.world.evaluate import EvalError, evaluate_files, format_table
    try:
        res = evaluate_files(a.pred, a.gt, a.max_dist_m)
    except EvalError as exc:
        print(f"firebim evaluate: {exc}", file=sys.stderr)
        return 2
    print(format_table(res))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0


def _split(a) -> int:
    from services.split.stage import Layout, split_files
    doc = split_files(a.panoramas, a.out, Layout(face_res_px=a.res, fov_deg=a.fov_deg))
    for e in doc["errors"]:
        print(f"skipped {e['input']}: {e['error']}", file=sys.stderr)
    print(f"wrote {18 * len(doc['panoramas'])} faces of {len(doc['panoramas'])} panorama(s) to {a.out}")
    return 1 if doc["errors"] and not doc["panoramas"] else 0
