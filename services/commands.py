"""Subcommands of `firebim` other than `serve`: each a thin adapter over library code."""
from __future__ import annotations

import json
import pathlib
import sys

from firebim import resources
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M


# Function-local imports here are deliberate: each subcommand loads its implementation (and open3d, pycolmap, the
# benchmark world) only when it runs, so `firebim --help` and the light subcommands start in a fraction of a second.


def register(sub) -> None:
    from firebim import stack
    stack.register(sub)
    from firebim import demo, runner
    runner.register(sub)
    demo.register(sub)

    register_stage_commands(sub)
    from firebim import portfolio_cli
    portfolio_cli.register(sub)
    from firebim import review, usertrain
    usertrain.register(sub)
    review.register(sub)
    _register_certs(sub)

    p = sub.add_parser("synth", help="render a synthetic 360° survey with ground truth from a scene file",
                       description="Render a benchmark-world survey: frames/, instances/, poses.json, gt.json, "
                                   "model.ifc, scene.yaml, stats.json (and video.mp4 with --video).")
    p.add_argument("scene", help="scene YAML, or the name of a bundled scene (smoke, case-one, case-two)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--video", action="store_true", help="also write video.mp4 (3 fps)")
    p.add_argument("--spacing-m", type=float, help="a frame every this many metres of the walk (default: the scene's)")
    p.add_argument("--resolution", help="panorama size WxH, 2:1 (default: the scene's, e.g. 2048x1024)")
    p.set_defaults(func=_synth)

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
    from firebim.world.evaluate import EvalError, evaluate_files, format_table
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


SPLIT_RES_RANGE = (64, 4096)


def same_stems(paths: list[str]) -> str | None:
    """Inputs whose outputs would overwrite each other's (named by the input's file stem), or None."""
    seen: dict[str, str] = {}
    for p in paths:
        stem = pathlib.Path(p).stem
        if stem in seen and seen[stem] != p:
            return f"{seen[stem]} and {p} have the same name ({stem}): their outputs would overwrite each other"
        seen[stem] = p
    return None


def _split(a) -> int:
    from firebim.split.stage import Layout, split_files
    lo, hi = SPLIT_RES_RANGE
    if not lo <= a.res <= hi:
        print(f"firebim split: --res {a.res}: a face side from {lo} to {hi} px", file=sys.stderr)
        return 2
    if not 30.0 <= a.fov_deg <= 150.0:
        print(f"firebim split: --fov-deg {a.fov_deg}: a field of view from 30 to 150 degrees", file=sys.stderr)
        return 2
    clash = same_stems(a.panoramas)
    if clash:
        print(f"firebim split: {clash}; give them separate --out folders", file=sys.stderr)
        return 2
    doc = split_files(a.panoramas, a.out, Layout(face_res_px=a.res, fov_deg=a.fov_deg))
    for e in doc["errors"]:
        print(f"skipped {e['input']}: {e['error']}", file=sys.stderr)
    print(f"wrote {18 * len(doc['panoramas'])} faces of {len(doc['panoramas'])} panorama(s) to {a.out}")
    return 1 if doc["errors"] and not doc["panoramas"] else 0


def _synth(a) -> int:
    from firebim.world.synth import main_cli
    try:
        scene = resources.scene_path(a.scene)
    except FileNotFoundError as exc:
        print(f"firebim synth: {exc}", file=sys.stderr)
        return 2
    return main_cli(str(scene), a.out, a.video, a.spacing_m, a.resolution)


def _register_certs(sub) -> None:
    from firebim.runtime import security
    p = sub.add_parser("certs", help="the bus's certificates: a CA and one identity per service (mutual TLS)",
                       description="firebim certs init [FOLDER]: make the deployment's CA and a certificate per "
                                   "identity (router, coordinator, portfolio, submitter, operator and each stage; "
                                   "the common name is the identity the router's access rules know), and the "
                                   "portfolio database's password. Existing files are kept unless expired or "
                                   "named with --renew. Give each service its own three files (ca.pem, ID.pem, "
                                   "ID.key) as secrets (deploy/docker-compose.yml reads deploy/certs; Kubernetes: "
                                   "one Secret firebim-certs-ID each) and set bus.certs to their folder; keep "
                                   "ca.key off the service hosts once the certificates are made.")
    csub = p.add_subparsers(dest="certs_command", metavar="ACTION", required=True)
    c = csub.add_parser("init", help="make (or complete) a certificates folder",
                        description="Make the CA (once) and every identity's certificate and key in FOLDER "
                                    "(default $FIREBIM_HOME/certs, the local stack's). Keys are written 0600.")
    c.add_argument("folder", nargs="?", help="certificates folder (default $FIREBIM_HOME/certs)")
    c.add_argument("--hosts", default=",".join(security.DEFAULT_HOSTS),
                   help="comma-separated host names and IP addresses the router is reached at "
                        f"(default {','.join(security.DEFAULT_HOSTS)})")
    c.add_argument("--days", type=int, default=825, help="validity of the identities' certificates (default 825)")
    c.add_argument("--renew", default="", help="comma-separated identities to issue again (e.g. segment)")
    c.add_argument("--identity", action="append", default=[],
                   help="an extra identity to issue (repeatable), e.g. a second submitter's name")
    c.set_defaults(func=_certs_init)


def _certs_init(a) -> int:
    from firebim import stack
    from firebim.runtime import security
    folder = pathlib.Path(a.folder) if a.folder else stack.home() / "certs"
    hosts = tuple(h.strip() for h in a.hosts.split(",") if h.strip())
    renew = tuple(x.strip() for x in a.renew.split(",") if x.strip())
    unknown = [x for x in renew if x not in security.IDENTITIES + tuple(a.identity)]
    if a.days < 1 or not hosts or unknown:
        print(f"firebim certs init: {'unknown identity ' + ', '.join(unknown) if unknown else ''}"
              f"{'--days must be at least 1' if a.days < 1 else ''}{'' if hosts else '--hosts is empty'}",
              file=sys.stderr)
        return 2
    try:
        made = security.make_certs(folder, security.IDENTITIES + tuple(a.identity), hosts, a.days, renew)
        db = security.make_db_secret(folder)
    except ValueError as exc:
        print(f"firebim certs init: {exc}", file=sys.stderr)
        return 2
    print(f"{folder}: CA and {len(security.IDENTITIES) + len(a.identity)} identities"
          f" ({'issued ' + ', '.join(made) if made else 'all current, none issued'}); hosts {', '.join(hosts)}"
          f"{'; the database password and URLs (postgres-password, portfolio-db-url, queue-db-url)' if db else ''}")
    return 0


def register_stage_commands(sub) -> None:
    p = sub.add_parser("reconstruct", help="camera poses and a point cloud from 360° frames (pycolmap)",
                       description="SfM on a folder of equirectangular frames: writes DIR/poses.json "
                                   "(world_from_camera + registered per frame) and DIR/points.ply, gravity-aligned, "
                                   "metric from the camera height. Resumable: rerun with the same --out.")
    p.add_argument("frames_dir")
    p.add_argument("--out", required=True)
    p.add_argument("--camera-height-m", type=float, default=DEFAULT_CAMERA_HEIGHT_M,
                   help="camera height above the floor (m; default %(default)s): the metric scale comes from it")
    p.add_argument("--mapper", choices=["global", "incremental"], default="global")
    p.add_argument("--max-image-size", type=int, default=2048)
    p.add_argument("--import-model", action="store_true", help="FRAMES_DIR is an existing COLMAP model folder")
    p.add_argument("--set", action="append", default=[], metavar="stage.reconstruct.KEY=VALUE",
                   help="a reconstruct setting, as in a stack's config (repeatable), e.g. "
                        "stage.reconstruct.require_floor=false, which a refusal may name")
    p.set_defaults(func=_reconstruct)

    p = sub.add_parser("segment", help="run the segmentation model on face images",
                       description="Writes per face <stem>_labels.png (0 = background, 1 + class index), "
                                   "<stem>_instances.png and <stem>.json (detections).")
    p.add_argument("faces", nargs="+")
    p.add_argument("--out", required=True)
    p.add_argument("--model", help="YOLO-seg ONNX export (default: the bundled model)")
    p.add_argument("--score-threshold", type=float, default=0.25)
    p.set_defaults(func=_segment)

    p = sub.add_parser("enrich", help="write located assets into a copy of an IFC model",
                       description="Assets (firebim.assets/v1, model coordinates) into OUT.ifc; an earlier survey's "
                                   "assets in the model are matched and updated, added or marked missing.")
    p.add_argument("--ifc", required=True)
    p.add_argument("--assets", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--survey-id", default="manual")
    p.set_defaults(func=_enrich)

    p = sub.add_parser("align", help="the similarity that maps a reconstruction into the IFC model",
                       description="From control frames (CSV frame,x_m,y_m[,z_m]) or automatically from the "
                                   "model's walls; writes transform.json with residuals / confidence.")
    p.add_argument("--poses", required=True)
    p.add_argument("--points", required=True)
    p.add_argument("--ifc", required=True)
    p.add_argument("--control-frames")
    p.add_argument("--camera-height-m", type=float, default=DEFAULT_CAMERA_HEIGHT_M,
                   help="the camera height the reconstruction was made with (m; default %(default)s): the automatic "
                        "alignment corrects a scale up to about 6 %% off and says so")
    p.add_argument("--storey", help="the storey walked (default: the automatic alignment tries each)")
    p.add_argument("--spaces", help="comma-separated glob patterns of the IfcSpaces walked ('A1*'): the walk is "
                                    "kept inside them")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_align)

    p = sub.add_parser("model", help="inspect a segmentation model (firebim model check M.onnx)",
                       description="firebim model check M.onnx: whether a YOLO-seg ONNX export can be used, what "
                                   "its classes map to among the 15 Fire-ART ids, its input size and sha256.")
    msub = p.add_subparsers(dest="model_command", metavar="ACTION", required=True)
    c = msub.add_parser("check", help="can this model be used, and what do its classes map to",
                        description="Load the model as the segment stage would; print its identity (file name, "
                                    "sha256, input size) and each class with the Fire-ART id it maps to (or that "
                                    "it is ignored). Exit 0 when usable, 2 when not (the reason is printed).")
    c.add_argument("model")
    c.add_argument("--json", action="store_true", help="print the report as JSON")
    c.set_defaults(func=_model_check)

    p = sub.add_parser("synth-faces", help="a YOLO-seg training set of cube-map faces from random scenes",
                       description="Random benchmark scenes -> faces of the modified cube-map. Train: native-scale "
                                   "crops with YOLO-seg polygons (15 classes + person), centred on the classes seen "
                                   "least so far, plus hard negatives (crops on distractors) and background. "
                                   "Validation: whole 640x640 faces of the last --val-fraction of scenes. Several "
                                   "processes can write one dataset (--part K/N), then --merge sums their counts.")
    p.add_argument("--out", required=True)
    p.add_argument("--scenes", type=int, default=44)
    p.add_argument("--seed", type=int, default=1000)
    # firebim.world.faces.DEFAULT_VAL_FRACTION (not imported here: the CLI starts without cv2); a test holds them equal
    p.add_argument("--val-fraction", type=float, default=4 / 44)
    p.add_argument("--look", choices=["mix", "real", "classic"], default="mix",
                   help="render look of the scenes; mix: each scene real with probability --real-share")
    p.add_argument("--real-share", type=float, default=0.75)
    p.add_argument("--assets", type=int, default=36, help="assets per scene (every class at least once)")
    p.add_argument("--crop-px", type=int, default=320)
    p.add_argument("--crops-per-face", type=int, default=2)
    p.add_argument("--background-keep", type=float, default=0.04, help="share of faces without assets kept")
    p.add_argument("--val-background-keep", type=float, default=0.1,
                   help="share of validation faces without assets kept (1: every face, as a survey sees them)")
    p.add_argument("--spacing-m", type=float, default=2.0, help="frame spacing of the random walks")
    p.add_argument("--clutter", type=int, default=0,
                   help="room-scale clutter with busy patterns per scene (textiles, pictures, screens, cabinets: "
                        "what real interiors have and the model mistook for assets; data version v5-clutter)")
    p.add_argument("--household", type=int, default=0,
                   help="household things per scene in the assets' signal colours (red and green items on the floor, "
                        "towels, cookers, laptops: what a real flat's false positives were; data version v6-household)")
    p.add_argument("--plain-ceilings", action="store_true",
                   help="real look: ceilings in plain white paint, lit by the room's bounce light, as real ceilings are "
                        "(the look drew them as the floor, dark and mottled), and half the smoke detectors low smooth "
                        "domes (render.asset_version 2; data version v7-ceilings)")
    p.add_argument("--clutter-crops", type=float, default=0.0,
                   help="chance that a face with assets and a distractor also gives a crop centred on the distractor")
    p.add_argument("--part", help="K/N: write only scenes with index %% N == K (run N processes, then --merge)")
    p.add_argument("--merge", action="store_true", help="sum the parts' counts into counts.json and write data.yaml")
    p.set_defaults(func=_synth_faces)


def _reconstruct(a) -> int:
    from firebim.reconstruct.stage import (ReconstructionError, ReconstructParams, check_settings, import_colmap_model,
                                            reconstruct, write_outputs)
    import pathlib
    from firebim.runtime.surveys import option_problems
    from firebim.runtime.config import ConfigError, build
    from firebim.serve import parse_sets
    problems = option_problems(a.camera_height_m)
    if problems:
        print(f"firebim reconstruct: --camera-height-m: {'; '.join(problems)}", file=sys.stderr)
        return 2
    try:
        sets = parse_sets(a.set)
        stage = sets.pop("stage", {})
        if not isinstance(stage, dict):
            raise ConfigError("--set stage: give stage.reconstruct.KEY=VALUE")
        given = stage.pop("reconstruct", {})
        other = sorted(sets) + sorted(f"stage.{k}" for k in stage)
        if other:
            raise ConfigError(f"--set {other[0]}: firebim reconstruct takes stage.reconstruct.* settings only")
        # the flags first, --set over them; `build` names a key it does not know, or a value that is no mapping
        flags = {"mapper": a.mapper, "max_image_size_px": a.max_image_size}
        params = build(ReconstructParams, {**flags, **given} if isinstance(given, dict) else given, "--set",
                       prefix=("stage", "reconstruct"))
        check_settings(params)
    except (ConfigError, ReconstructionError) as exc:
        print(f"firebim reconstruct: {exc}", file=sys.stderr)
        return 2
    try:
        if a.import_model:
            res = import_colmap_model(a.frames_dir, a.camera_height_m)
        else:
            res = reconstruct(a.frames_dir, pathlib.Path(a.out) / "work", a.camera_height_m, params,
                              lambda r: print(f"reconstruct: {100 * r:.0f}%", file=sys.stderr, flush=True))
    except ReconstructionError as exc:
        print(f"firebim reconstruct: {exc}", file=sys.stderr)
        return 2
    write_outputs(res, a.out)
    for s in res.stats.get("skipped", []):
        print(f"skipped {s['name']}: {s['reason']}", file=sys.stderr)
    print(json.dumps({k: v for k, v in res.stats.items() if k != "skipped"}, indent=1, default=str))
    return 0


def _segment(a) -> int:
    import pathlib
    import cv2
    from firebim.runtime.codec import encode_png
    from firebim.segment.service import DEFAULT_MODEL
    from firebim.segment.stage import ModelError, SegmentModel, SegmentParams, segment_face
    clash = same_stems(a.faces)
    if clash:
        print(f"firebim segment: {clash}; give them separate --out folders", file=sys.stderr)
        return 2
    try:
        model = SegmentModel(a.model or DEFAULT_MODEL, SegmentParams(score_threshold=a.score_threshold,
                                                                      nadir_cone_deg=0.0))
    except ModelError as exc:
        print(f"firebim segment: {exc}", file=sys.stderr)
        return 2
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    bad = 0
    for p in a.faces:
        img = cv2.imread(p)
        if img is None:
            print(f"skipped {p}: unreadable image", file=sys.stderr)
            bad += 1
            continue
        r = segment_face(model, img)
        stem = pathlib.Path(p).stem
        (out / f"{stem}_labels.png").write_bytes(encode_png(r.label_map))
        (out / f"{stem}_instances.png").write_bytes(encode_png(r.instance_map))
        (out / f"{stem}.json").write_text(json.dumps([{"class": d.class_name, "score": round(d.score, 4),
                                                       "box_px": [round(float(v), 1) for v in d.box],
                                                       "area_px": int(d.mask.sum())} for d in r.detections]))
        print(f"{p}: {len(r.detections)} detection(s)")
    return 1 if bad == len(a.faces) else 0


def _enrich(a) -> int:
    from firebim.bim_writer.writer import EnrichError, enrich
    from firebim.world.evaluate import EvalError, load_assets
    try:
        assets = load_assets(a.assets)
        res = enrich(a.ifc, a.out, assets, a.survey_id)
    except (EnrichError, EvalError) as exc:
        print(f"firebim enrich: {exc}", file=sys.stderr)
        return 2
    from collections import Counter
    print(f"wrote {a.out}: {dict(Counter(c['kind'] for c in res['changes']))}")
    return 0


def _align(a) -> int:
    import numpy as np
    import open3d as o3d
    from firebim.bim_writer.align import AlignmentError
    from firebim.bim_writer.stage import align
    from firebim.runtime.ifcmodel import parse_spaces
    doc = json.loads(open(a.poses).read())
    poses = {f["name"]: np.array(f["world_from_camera"]) for f in doc["frames"] if f.get("registered", True)}
    pts = np.asarray(o3d.io.read_point_cloud(a.points).points)
    try:
        sim, info = align(a.ifc, poses, pts, open(a.control_frames).read() if a.control_frames else None,
                          a.camera_height_m, storey=a.storey, spaces=parse_spaces(a.spaces))
    except AlignmentError as exc:
        print(f"firebim align: {exc}", file=sys.stderr)
        return 2
    out = {"model_from_reconstruction": sim.matrix().tolist(), "scale": sim.scale, **info}
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps(info, indent=1))
    return 0


def _synth_faces(a) -> int:
    from firebim.world.faces import merge_counts, write_dataset
    if a.merge:
        try:
            doc = merge_counts(a.out)
        except FileNotFoundError as exc:
            print(f"firebim synth-faces: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(doc["images"]))
        return 0
    ids = None
    if a.part:
        try:
            k, n = (int(v) for v in a.part.split("/"))
            assert 0 <= k < n
        except (ValueError, AssertionError):
            print(f"firebim synth-faces: --part {a.part!r}: expected K/N with 0 <= K < N", file=sys.stderr)
            return 2
        ids = [i for i in range(a.scenes) if i % n == k]
    doc = write_dataset(a.out, a.scenes, a.seed, val_fraction=a.val_fraction, crop_px=a.crop_px,
                        crops_per_face=a.crops_per_face, background_keep=a.background_keep, spacing_m=a.spacing_m,
                        look=a.look, real_share=a.real_share, n_assets=a.assets, scene_ids=ids,
                        n_clutter=a.clutter, clutter_crops=a.clutter_crops, n_household=a.household,
                        val_background_keep=a.val_background_keep, plain_ceilings=a.plain_ceilings,
                        progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(json.dumps(doc["images"]))
    return 0


def _model_check(a) -> int:
    import hashlib
    import pathlib
    from firebim.runtime.classes import CLASS_NAMES, PERSON
    from firebim.segment.stage import ModelError, SegmentModel, SegmentParams
    path = pathlib.Path(a.model)
    if not path.is_file():
        print(f"firebim model check: {path}: no such file", file=sys.stderr)
        return 2
    try:
        model = SegmentModel(str(path), SegmentParams())
    except ModelError as exc:
        print(f"firebim model check: cannot be used: {exc}", file=sys.stderr)
        return 2
    mapping = {}
    for i, name in sorted(model.names.items()):
        lab = int(model.label_of[i])
        mapping[name] = CLASS_NAMES[lab - 1] if lab > 0 else (PERSON if lab < 0 else None)
    doc = {"model": path.name, "sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "input_px": model.size,
           "classes": mapping, "fire_art_classes": sorted({v for v in mapping.values() if v and v != PERSON}),
           "missing": [c for c in CLASS_NAMES if c not in mapping.values()], "usable": True}
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(f"{path.name}: usable; input {model.size}x{model.size}; sha256 {doc['sha256']}")
    for name, ours in mapping.items():
        print(f"  {name:28s} -> {ours or 'ignored (not a Fire-ART id)'}")
    if doc["missing"]:
        print(f"  not detected by this model: {', '.join(doc['missing'])}")
    return 0
