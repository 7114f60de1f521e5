"""Localisers side by side with the benchmark world's ground-truth masks (perfect recognition), so the
table measures localisation alone (issue 10): the paper's projection + DBSCAN (radius and visibility
modes) vs triangulation of detections.

    python tools/eval_localisers.py case-one case-two

Uses the SfM of tools/measure_sfm.py (run it first; same cache), aligns with the demo's control frames
(4 frames, 2 cm error), and prints per-class tables and the time of each localiser.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time


ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def main() -> int:
    from services.bim_writer.align import from_control_frames, read_control_frames
    from services.cluster.stage import ClusterParams, cluster_instances
    from services.cluster.triangulate import instance_rays, triangulate
    from services.demo import control_frames
    from sfmcache import scene_sfm
    from services.project.stage import FrameView, ProjectParams, project_labels
    from services.world.evaluate import averages, format_table, match
    from services.world.oracle import gt_masks
    summary = {}
    for scene in sys.argv[1:]:
        d, res, cam_h = scene_sfm(scene)
        poses = {f.name: f.world_from_camera for f in res.frames if f.registered}
        sim, _ = from_control_frames(read_control_frames(control_frames(d).read_text(), cam_h), res.centres())
        masks = gt_masks(d)
        views = [FrameView(n, poses[n], masks[n][0]) for n in sorted(poses)]
        gt = json.loads((d / "gt.json").read_text())["assets"]

        def table(name, inst, dt):
            pred = [{"id": f"{name}{i}", "class": a.class_name, "position_m": sim.apply(a.centroid_m[None])[0].tolist()}
                    for i, a in enumerate(inst)]
            rows, _ = match(pred, gt)
            r = {"classes": [x.as_dict() for x in rows], "average": averages(rows)}
            print(format_table(r, f"\n{scene} — {name} ({dt:.1f} s, {1000 * dt / len(views):.0f} ms/frame)"))
            return r["average"] | {"seconds": dt}

        out = {}
        for mode, params in (("projection r=5m", ProjectParams(radius_m=5.0)),
                             ("projection visibility", ProjectParams(radius_m=8.0, visibility=True))):
            t0 = time.perf_counter()
            labels, votes = project_labels(res.xyz, views, params)
            inst = cluster_instances(res.xyz, labels, votes, [], ClusterParams())
            out[mode] = table(mode, inst, time.perf_counter() - t0)
        t0 = time.perf_counter()
        rays = [r for n in sorted(poses) for r in instance_rays(n, poses[n], masks[n][1], masks[n][2])]
        inst = triangulate(rays, views)
        out["triangulation"] = table("triangulation", inst, time.perf_counter() - t0)
        summary[scene] = out
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "localisers_gt_masks.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
