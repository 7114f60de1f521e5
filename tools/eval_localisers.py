"""Localisers side by side with the benchmark world's ground-truth masks (perfect recognition), so the
table measures localisation alone (issue 10): the paper's projection + DBSCAN (radius and visibility
modes) vs triangulation of detections, alone and with the visibility projection's point
labels arbitrating the class (the default), and BIM-surface rays.

    python tools/eval_localisers.py case-one case-two [--masks gt|model] [--set KEY=VALUE]

Uses the SfM of tools/measure_sfm.py (run it first; same cache), aligns with the demo's control frames
(4 frames, 2 cm error), and prints per-class tables and the time of each localiser.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time


ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))


def model_masks(d: pathlib.Path, names: list[str], model_path: str | None = None, verifier: str = "auto") -> dict:
    """Per frame (class map, instance map, {instance: label}) from a model (default the bundled one), as the
    pipeline computes them (split -> segment with person suppression -> merge); cached beside the scene."""
    import cv2
    import numpy as np
    from firebim.merge.stage import FaceLabels, merge_label_maps
    from firebim.segment.service import load
    from firebim.segment.stage import segment_face
    from firebim.split.stage import Layout, split_panorama
    import hashlib
    from firebim.segment.service import DEFAULT_MODEL
    model_path = model_path or DEFAULT_MODEL
    verifier = "" if verifier == "none" else verifier
    model, person = load({"segment": {"model": str(model_path), "verifier": verifier}})
    key = model.sha256[:12]   # the loaded model's own hash of its file
    if model.verifier is not None:  # what re-judged the masks is part of their cache key
        key += "-v" + model.verifier.sha256[:12]
    # and so is the code that made them from the detections (segment's and merge's rules)
    import firebim.merge.stage as merge_stage
    import firebim.segment.stage as segment_stage
    key += "-c" + hashlib.sha256(b"".join(pathlib.Path(m.__file__).read_bytes()
                                          for m in (segment_stage, merge_stage))).hexdigest()[:8]
    cache = d / f"model-masks-{key}"
    cache.mkdir(exist_ok=True)
    layout = Layout()
    out = {}
    t0 = time.perf_counter()
    for k, name in enumerate(names):
        npz = cache / (name + ".npz")
        if not npz.exists():
            img = cv2.imread(str(d / "frames" / name))
            maps = []
            for face, pix in split_panorama(img, layout):
                r = segment_face(model, pix, face.pitch_deg, face.yaw_deg, face.fov_deg, person)
                maps.append(FaceLabels(face.index, r.label_map, r.instance_map))
            m = merge_label_maps(maps, img.shape[1], img.shape[0], layout)
            np.savez_compressed(npz, classes=m.classes, instances=m.instances, instance_class=m.instance_class)
            if k % 10 == 0:
                print(f"  model masks {k + 1}/{len(names)} ({time.perf_counter() - t0:.0f} s)", flush=True)
        z = np.load(npz)
        out[name] = (z["classes"], z["instances"],
                     {i: int(c) for i, c in enumerate(z["instance_class"]) if i > 0})
    return out


def main() -> int:
    from firebim.bim_writer.align import from_control_frames, read_control_frames
    from firebim.cluster.stage import ClusterParams, cluster_instances
    from firebim.cluster.triangulate import arbitrate, instance_rays, triangulate
    from firebim.demo import control_frames
    from sfmcache import scene_sfm
    from firebim.project.stage import FrameView, ProjectParams, project_labels
    from firebim.world.evaluate import averages, format_table, match
    from firebim.world.oracle import gt_masks
    from firebim.cluster.surface import rays_to_model, surface_position, surface_scene
    from firebim.runtime.ifcmodel import open_model, tessellate
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--masks", choices=["gt", "model"], default="gt",
                    help="ground-truth masks (localisation alone) or the bundled model's (recognition + localisation)")
    ap.add_argument("--model", help="with --masks model: this ONNX instead of the bundled one")
    ap.add_argument("--verifier", default="auto", help="with --masks model: the second-stage verifier "
                    "(stage.segment.verifier): auto (the bundled one with the bundled model), none, or an ONNX")
    ap.add_argument("--json", help="write the summary here (default build/localisers_<masks>_masks_<scenes>.json)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a stage.reconstruct setting: localise on the SfM tools/measure_sfm.py --set made with it")
    args = ap.parse_args()
    from firebim.runtime.config import ConfigError
    from firebim.serve import parse_sets
    try:
        settings = parse_sets(args.set)
    except ConfigError as exc:
        ap.error(str(exc))
    summary = {}
    for scene in args.scenes:
        d, res, cam_h = scene_sfm(scene, settings)
        poses = {f.name: f.world_from_camera for f in res.frames if f.registered}
        sim, _ = from_control_frames(read_control_frames(control_frames(d).read_text(), cam_h), res.centres())
        masks = gt_masks(d) if args.masks == "gt" else model_masks(d, sorted(poses), args.model, args.verifier)
        views = [FrameView(n, poses[n], masks[n][0]) for n in sorted(poses)]
        gt = json.loads((d / "gt.json").read_text())["assets"]

        def table(name, inst, dt, positions=None):
            pred = [{"id": f"{name}{i}", "class": a.class_name,
                     "position_m": (positions[i] if positions is not None else sim.apply(a.centroid_m[None])[0]).tolist()}
                    for i, a in enumerate(inst)]
            rows, _ = match(pred, gt)
            r = {"classes": [x.as_dict() for x in rows], "average": averages(rows)}
            print(format_table(r, f"\n{scene} — {name}, {args.masks} masks ({dt:.1f} s, {1000 * dt / len(views):.0f} ms/frame)"))
            # pooled over classes too: the per-class average counts a class with only false positives as F1 0
            tp, fp, fn = (sum(getattr(x, k) for x in rows) for k in ("tp", "fp", "fn"))
            pooled = {"tp": tp, "fp": fp, "fn": fn, "f1": 2 * tp / max(2 * tp + fp + fn, 1)}
            return r["average"] | {"seconds": dt, "pooled": pooled}

        out, point_labels = {}, {}
        for mode, params in (("projection r=5m", ProjectParams(radius_m=5.0, visibility=False)),
                             ("projection visibility", ProjectParams(radius_m=8.0, visibility=True))):
            t0 = time.perf_counter()
            labels, votes = project_labels(res.xyz, views, params)
            point_labels[mode] = labels
            inst = cluster_instances(res.xyz, labels, votes, [], ClusterParams())
            out[mode] = table(mode, inst, time.perf_counter() - t0)
        t0 = time.perf_counter()
        rays = [r for n in sorted(poses) for r in instance_rays(n, poses[n], masks[n][1], masks[n][2])]
        inst = triangulate(rays, views)
        dt_tri = time.perf_counter() - t0
        out["triangulation"] = table("triangulation", inst, dt_tri)
        t0 = time.perf_counter()
        inst, _dropped = arbitrate(inst, res.xyz, point_labels["projection visibility"])
        dt_tri += out["projection visibility"]["seconds"] + time.perf_counter() - t0
        out["triangulation + point vote (default)"] = table("triangulation + point vote (default)", inst, dt_tri)
        # BIM-surface rays: the default's assets' rays cast into the model's walls, ceilings, slabs
        t0 = time.perf_counter()
        scene3d = surface_scene(tessellate(open_model(str(d / "model.ifc"))))
        positions, placed = [], 0
        for a in inst:
            prior = sim.apply(a.centroid_m[None])[0]
            pos = surface_position(a.class_name, rays_to_model(a.rays, sim), scene3d, prior)
            placed += pos is not None
            positions.append(pos if pos is not None else prior)
        print(f"surface rays placed {placed}/{len(inst)} assets; the others keep their triangulated position")
        out["surface rays"] = table("surface rays", inst, dt_tri + time.perf_counter() - t0, positions)
        summary[scene] = out
    (ROOT / "build").mkdir(exist_ok=True)
    out = pathlib.Path(args.json) if args.json else \
        ROOT / "build" / f"localisers_{args.masks}_masks_{'_'.join(args.scenes)}.json"
    out.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
