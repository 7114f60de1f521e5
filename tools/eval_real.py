"""Recall and precision of a segmentation model on real labelled photographs (`make eval-real`).

    .venv/bin/python tools/eval_real.py [--data ../shared/data/real/exit-signs-ccby] [--model M.onnx] [--json OUT]

The photos are scored two ways, with the project's own decoder (services/segment):
  - as photographed: the whole photo letterboxed into the model's 640² input;
  - at survey scale: the photo scaled so that its median labelled asset is `--survey-px` (100) pixels
    across, as in a cube-map face 2-3 m from it, then covered by 640² windows (overlap 200 px) whose
    detections are merged as sliced inference merges them (an asset cut by one window's edge and whole in the
    next is one detection: `merge_windows`), then by class-wise NMS.
A detection matches a labelled asset of its class at box IoU >= 0.5 (one-to-one, by score). Only the
classes the dataset labels are scored: a photo's unlabelled extinguishers or detectors found by the model
are neither true nor false positives. The default set is "Exit-Sign v1" by Roboflow user kcw-xuoju
(CC BY 4.0, https://universe.roboflow.com/kcw-xuoju/exit-sign-niflv-xfgxm): its classes lit_exit_sign and
unlit_exit_sign are our fire_exit_sign; its class `exit` marks the exit door itself (not an asset) and is
left out. The data lives outside the project (../shared/data) and is never copied into it; without it
the tool says so and exits 0 (`--require` makes that an error).

Real panoramas without labels (`--panoramas`, default the shared openMVG flat: 11 Ricoh Theta frames of a
furnished flat, CC BY-NC 4.0, Pierre Moulon): every frame is split into the survey's 18 faces and segmented as
a survey segments it (nadir cone and person suppression on), and the detections are counted by class. The flat
holds one ceiling smoke detector (seen from several frames; the data README) and no other asset of the 15
classes that we could see in its faces, so nearly
every detection there is a false one: what a user's first survey of an ordinary furnished interior gets.
Then the frames are reconstructed and their assets located as a survey locates them (the stages' own functions,
their defaults, before the BIM writer: the flat has no IFC model): what the inventory of such a survey would
list, each asset with its height above the floor and the frames that saw it (`--no-locate` skips this).

The bundled model is fine-tuned on the set's `train` split (40 photos), so by default only its `valid` and
`test` splits (17 photos, 17 signs), which no model of ours has trained on, are scored (`--splits all`
scores every photo, training photos included: a figure that flatters such a model).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import cv2
import numpy as np

from firebim import resources
from firebim.runtime.classes import CLASS_NAMES, PERSON, normalise
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M
from firebim.segment.stage import SegmentModel, SegmentParams, judged, nms

REPO = pathlib.Path(__file__).resolve().parents[1]

DEFAULT_DATA = REPO.parent / "shared" / "data" / "real" / "exit-signs-ccby"
DEFAULT_PANORAMAS = REPO.parent / "shared" / "data" / "pano" / "openmvg-360-flat"
PANORAMA_CREDIT = "openMVG 360_Flat by Pierre Moulon, CC BY-NC 4.0 (openMVG/Image_datasets)"
# the dataset's class names -> ours (None: not an asset, left out)
DEFAULT_MAP = {"lit_exit_sign": "fire_exit_sign", "unlit_exit_sign": "fire_exit_sign", "exit": None}
CREDIT = ('"Exit-Sign v1" by Roboflow user kcw-xuoju, CC BY 4.0, '
          "https://universe.roboflow.com/kcw-xuoju/exit-sign-niflv-xfgxm")


def map_name(name: str, table: dict) -> str | None:
    if name in table:
        return table[name]
    key = normalise(name)
    return key if key in CLASS_NAMES else None


def load_set(data: pathlib.Path, table: dict, splits: list[str] | None = None):
    import yaml
    doc = yaml.safe_load((data / "data.yaml").read_text())
    names = doc["names"]
    names = [names[i] for i in sorted(names)] if isinstance(names, dict) else list(names)
    items = []
    for img in sorted(data.glob("*/images/*")):
        if img.suffix.lower() not in (".jpg", ".jpeg", ".png"):
            continue
        if splits is not None and img.parent.parent.name not in splits:
            continue
        lbl = img.parent.parent / "labels" / (img.stem + ".txt")
        im = cv2.imread(str(img))
        if im is None:
            print(f"eval-real: {img}: not a readable image, skipped", file=sys.stderr)
            continue
        h, w = im.shape[:2]
        gts = []
        for line in (lbl.read_text().splitlines() if lbl.is_file() else []):
            v = line.split()
            if len(v) < 5:
                continue
            ours = map_name(names[int(v[0])], table)
            if ours is None:
                continue
            xy = np.array(v[1:], np.float64).reshape(-1, 2) * [w, h]
            gts.append((ours, np.array([*xy.min(0), *xy.max(0)])))
        items.append((img, im, gts))
    return items


def _area(a: np.ndarray) -> float:
    return (a[2] - a[0]) * (a[3] - a[1])


def _intersection(a: np.ndarray, b: np.ndarray) -> float:
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


def iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = _intersection(a, b)
    union = _area(a) + _area(b) - inter
    return inter / union if union > 0 else 0.0


def detections(model: SegmentModel, img: np.ndarray, windows: bool) -> list[tuple[str, float, np.ndarray]]:
    """(our class, score, box) of one image, whole or by 640² windows."""
    S = model.size
    h, w = img.shape[:2]
    tiles = [(0, 0, img)]
    if windows and (h > S or w > S):
        step = S - 200
        xs = list(range(0, max(w - S, 0) + 1, step)) + ([w - S] if w > S and (w - S) % step else [])
        ys = list(range(0, max(h - S, 0) + 1, step)) + ([h - S] if h > S and (h - S) % step else [])
        tiles = [(x, y, img[y:y + S, x:x + S]) for y in ys for x in xs]
    out, window = [], []
    for k, (x0, y0, tile) in enumerate(tiles):
        if windows and (tile.shape[0] < S or tile.shape[1] < S):  # pad, never upscale, a small photo
            pad = np.full((S, S, 3), 114, np.uint8)
            pad[:tile.shape[0], :tile.shape[1]] = tile
            tile = pad
        named, threshold = judged(model, tile)
        for c, score, box, _ in named:
            if c != PERSON and score > float(model.params.class_thresholds.get(c, threshold)):
                out.append((c, score, box + [x0, y0, x0, y0]))
                window.append(k)
    if len(tiles) > 1 and out:
        out = merge_windows(out, window)
        boxes = np.array([b for _, _, b in out])
        scores = np.array([s for _, s, _ in out])
        cls = np.array([CLASS_NAMES.index(c) for c, _, _ in out])
        keep = nms(boxes + (cls * 10000.0)[:, None], scores, 0.5)
        out = [out[k] for k in keep]
    return out


def merge_windows(dets: list[tuple[str, float, np.ndarray]], window: list[int], ios: float = 0.5):
    """One detection per asset from overlapping windows: an asset that a window's edge cuts is found there in part
    and in the next window whole, and the part (IoU with the whole often below 0.5, so NMS keeps both) would count
    as a false positive. Greedy non-maximum merging, as sliced inference does it (SAHI's default: GREEDYNMM, class-
    aware, intersection over the smaller box >= 0.5): by score, a detection absorbs those of its class from *other*
    windows that overlap it by `ios` of the smaller box; the merged box is their union, its score the highest.
    (The survey itself does this through the merge stage: a face's partial mask and its neighbour's whole one vote
    for the same pixels.) Hand-written: a dozen lines, where the library would add a dependency to a check tool."""
    order = sorted(range(len(dets)), key=lambda i: -dets[i][1])
    used, out = set(), []
    for i in order:
        if i in used:
            continue
        used.add(i)
        c, s, b = dets[i]
        box = np.asarray(b, np.float64).copy()
        for j in order:
            if j in used or dets[j][0] != c or window[j] == window[i]:
                continue
            o = dets[j][2]
            small = min(_area(b), _area(o))
            if small > 0 and _intersection(b, o) / small >= ios:
                used.add(j)
                box = np.concatenate([np.minimum(box[:2], o[:2]), np.maximum(box[2:], o[2:])])
        out.append((c, s, box))
    return out


def score(results) -> dict:
    """Per class: TP, FP, FN, recall, precision (IoU 0.5, one-to-one by score)."""
    rows = {}
    for gts, dets in results:
        for c in {g[0] for g in gts}:
            rows.setdefault(c, {"tp": 0, "fp": 0, "fn": 0})
        for c in rows:
            g = [b for k, b in gts if k == c]
            d = sorted([(s, b) for k, s, b in dets if k == c], key=lambda t: -t[0])
            used = set()
            for s, b in d:
                best, bi = 0.0, -1
                for i, gb in enumerate(g):
                    if i not in used and iou(b, gb) > best:
                        best, bi = iou(b, gb), i
                if best >= 0.5:
                    used.add(bi)
                    rows[c]["tp"] += 1
                else:
                    rows[c]["fp"] += 1
            rows[c]["fn"] += len(g) - len(used)
    for r in rows.values():
        r["recall"] = r["tp"] / max(r["tp"] + r["fn"], 1)
        r["precision"] = r["tp"] / max(r["tp"] + r["fp"], 1)
    return rows


def evaluate(model_path: str, data: pathlib.Path, survey_px: int, table: dict, threshold: float | None = None,
             splits: list[str] | None = None, verifier: str = "auto"):
    params = SegmentParams(nadir_cone_deg=0.0, person_suppression=False, verifier=verifier)
    if threshold is not None:
        params.score_threshold = threshold
    model = SegmentModel(model_path, params)
    items = load_set(data, table, splits)
    photographed, survey = [], []
    for _, im, gts in items:
        photographed.append((gts, detections(model, im, windows=False)))
        if gts:
            size = np.median([max(b[2] - b[0], b[3] - b[1]) for _, b in gts])
            s = survey_px / max(size, 1.0)
            scaled = cv2.resize(im, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
            sg = [(c, b * s) for c, b in gts]
            survey.append((sg, detections(model, scaled, windows=True)))
    return {"model": str(model_path), "data": str(data), "photos": len(items),
            "assets": sum(len(g) for _, _, g in items), "survey_px": survey_px, "splits": splits or "all",
            "as_photographed": score(photographed), "survey_scale": score(survey), "credit": CREDIT}


# The shared flat's one asset, marked by hand (session 22) at the centre of the smoke detector's dome in each of the
# 11 frames (pixels of the 5376 x 2688 originals, +-10 px; near the zenith, frames 218-219, the dome is stretched
# across the top rows): what the model is asked to find there, a real asset's score from checkpoint to checkpoint
# where the face counts above say only how many false ones there are.
FLAT_MARKS = {"class": "smoke_detector", "size": (5376, 2688), "frames": {
    "R0010210.JPG": (4088, 866), "R0010211.JPG": (4084, 817), "R0010212.JPG": (4092, 767),
    "R0010213.JPG": (4165, 701), "R0010214.JPG": (4192, 610), "R0010215.JPG": (4230, 507),
    "R0010216.JPG": (4226, 379), "R0010217.JPG": (4260, 234), "R0010218.JPG": (4548, 95),
    "R0010219.JPG": (1165, 75), "R0010220.JPG": (1393, 239)}}
# the lowest score the marked asset's detections are looked for at (the stage itself needs 0.25)
MARK_SCORE = 0.01


def _keep_max(best: dict, name: str, score) -> None:
    best[name] = max(best.get(name, 0.0), round(float(score), 3))


def panorama_detections(model_path: str, folder: pathlib.Path, width: int = 4096, verifier: str = "auto",
                        marks: dict | None = None) -> dict:
    """Detections by class on the 18 faces of each equirectangular frame in `folder`, segmented as a survey
    segments them (default SegmentParams: nadir cone, person suppression). Frames are resized to `width` x
    width/2 first (the faces sample a 4096-wide panorama at about their own resolution).
    `marks` (as FLAT_MARKS: a class, the frames' size, a pixel per frame): on every face that sees a marked
    pixel, whether the survey's detections (the stage's threshold, the verifier) hold it as that class or as
    another, and the detector's best score for each class there down to MARK_SCORE (under "known")."""
    from firebim.segment.stage import segment_face
    from firebim.split.stage import pano_to_face, split_panorama
    model = SegmentModel(model_path, SegmentParams(verifier=verifier))
    verified_by = getattr(model, "verifier", None)
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    by_class: dict[str, int] = {}
    faces = 0
    top = []
    known = []
    for p in frames:
        img = cv2.imread(str(p))
        if img is None or img.shape[1] != 2 * img.shape[0]:
            print(f"eval-real: {p}: not a readable 2:1 panorama, skipped", file=sys.stderr)
            continue
        size = img.shape[1::-1]
        img = cv2.resize(img, (width, width // 2), interpolation=cv2.INTER_AREA)
        mark = (marks or {}).get("frames", {}).get(p.name)
        if mark is not None and tuple(size) != tuple(marks["size"]):
            mark = None   # another camera's frame of that name: the marks are not for it
        seen = None
        if mark is not None:
            s = width / marks["size"][0]
            seen = {"frame": p.name, "faces": 0, "found": False, "as": {}, "detector": {}, "verified": {}}
        for spec, face in split_panorama(img):
            faces += 1
            dets = segment_face(model, face, spec.pitch_deg, spec.yaw_deg, spec.fov_deg).detections
            for d in dets:
                by_class[d.class_name] = by_class.get(d.class_name, 0) + 1
                top.append((round(float(d.score), 3), d.class_name, spec.name(p.stem)))
            if seen is None:
                continue
            i, j, ok = pano_to_face(np.array(mark[0] * s), np.array(mark[1] * s), width, width // 2, spec)
            if not ok:
                continue
            seen["faces"] += 1

            def holds(b):
                return b[0] <= i <= b[2] and b[1] <= j <= b[3]
            for d in dets:
                if holds(d.box):
                    seen["found"] |= d.class_name == marks["class"]
                    _keep_max(seen["as"], d.class_name, d.score)
            for c, sc, b, _m in model.detect(face, MARK_SCORE):
                name = CLASS_NAMES[model.label_of[c] - 1] if model.label_of[c] > 0 else PERSON
                if holds(b):
                    _keep_max(seen["detector"], name, sc)
            if verified_by is not None:
                # the verifier's re-judged score of the candidates there, whether or not it passes its threshold
                named, _threshold = judged(model, face)
                for name, sc, b, _m in named:
                    if holds(b):
                        _keep_max(seen["verified"], name, sc)
        if seen is not None:
            known.append(seen)
    n = faces // 18 if faces else 0
    out = {"folder": str(folder), "panoramas": n, "faces": faces, "detections": sum(by_class.values()),
           "per_panorama": sum(by_class.values()) / max(n, 1),
           "by_class": dict(sorted(by_class.items(), key=lambda kv: -kv[1])),
           "highest": sorted(top, reverse=True)[:10]}
    if known:
        cls = marks["class"]
        best = [k["detector"].get(cls, 0.0) for k in known]
        verified = [k["verified"].get(cls, 0.0) for k in known]
        # on_faces leaves out the frames where no face covers the mark (above the layout's top row, ~75 degrees up)
        out["known"] = {"class": cls, "frames": len(known), "on_faces": sum(k["faces"] > 0 for k in known),
                        "found": sum(k["found"] for k in known),
                        "verified_max": float(max(verified)) if verified_by is not None else None,
                        "threshold": float(model.verify_threshold if verified_by is not None
                                           else model.params.score_threshold),
                        "detector_median": float(np.median(best)), "detector_max": float(max(best)),
                        "per_frame": known}
    return out


def known_summary(k: dict) -> str:
    """One line on the marked asset: in how many frames the survey's detections hold it (and as what else), what
    the detector scores it, and which class it scores highest there frame by frame."""
    held: dict[str, int] = {}
    tops: dict[str, int] = {}
    for f in k["per_frame"]:
        if not f["faces"]:
            continue
        for c in f["as"]:
            if c != k["class"]:
                held[c] = held.get(c, 0) + 1
        top = max(f["detector"].items(), key=lambda kv: kv[1], default=(f"nothing above {MARK_SCORE}", 0))[0]
        tops[top] = tops.get(top, 0) + 1
    return (f"the marked {k['class']}: found in {k['found']} of {k['frames']} frames ({k['on_faces']} of them show "
            f"it on a face of the layout)"
            + ("".join(f", held as {c} in {n}" for c, n in held.items()))
            + f"; the detector's {k['class']} score there median {k['detector_median']:.2f}, "
            f"max {k['detector_max']:.2f}"
            + (f" (with the verifier at most {k['verified_max']:.2f}; it needs {k['threshold']:.2f})"
               if k.get("verified_max") is not None else f" (it needs {k.get('threshold', 0.25):.2f})")
            + "; its best class there: "
            + ", ".join(f"{c} in {n}" for c, n in sorted(tops.items(), key=lambda kv: -kv[1])))


def located_assets(model_path: str, folder: pathlib.Path, verifier: str = "auto",
                   camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M, work: pathlib.Path | None = None) -> dict:
    """The assets a survey of the panoramas in `folder` would locate, before the BIM writer: the frames
    reconstructed (the reconstruct stage, its default settings), each frame split, segmented and merged as the
    pipeline does (at its own resolution), then the default localiser (triangulation of the detections,
    arbitrated by the projected point labels, as the cluster stage runs it). Heights are above the
    reconstruction's floor (z = 0). The SfM is cached in `work` (default ~/.cache/firebim/sfm/<frames digest>);
    frames that do not reconstruct give {"error": the reason}."""
    import hashlib
    from firebim.bim_writer.stage import unusual_height
    from firebim.cluster.triangulate import TriangulationParams, arbitrate, instance_rays, triangulate
    from firebim.merge.stage import FaceLabels, merge_label_maps
    from firebim.project.stage import FrameView, ProjectParams, project_labels
    from firebim.reconstruct.service import frames_digest
    from firebim.reconstruct.stage import ReconstructParams, ReconstructionError, reconstruct
    from firebim.segment.service import load
    from firebim.segment.stage import segment_face
    from firebim.split.stage import Layout, split_panorama
    frames = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    if work is None:
        digest = frames_digest([(p.name, hashlib.sha256(p.read_bytes()).hexdigest()) for p in frames])
        work = pathlib.Path.home() / ".cache" / "firebim" / "sfm" / digest
    try:
        res = reconstruct(folder, work, camera_height_m, ReconstructParams(), frame_paths=frames)
    except ReconstructionError as exc:
        return {"folder": str(folder), "error": str(exc)}
    poses = {f.name: f.world_from_camera for f in res.frames if f.registered}
    model, person = load({"segment": {"model": str(model_path), "verifier": verifier}})   # as the segment stage
    layout = Layout()
    views, rays = [], []
    for p in frames:
        if p.name not in poses:
            continue
        img = cv2.imread(str(p))
        maps = []
        for face, pix in split_panorama(img, layout):
            r = segment_face(model, pix, face.pitch_deg, face.yaw_deg, face.fov_deg, person)
            maps.append(FaceLabels(face.index, r.label_map, r.instance_map))
        m = merge_label_maps(maps, img.shape[1], img.shape[0], layout)
        views.append(FrameView(p.name, poses[p.name], m.classes))
        labels = {i: int(c) for i, c in enumerate(m.instance_class) if i > 0}
        rays += instance_rays(p.name, poses[p.name], m.instances, labels)
    point_labels, _votes = project_labels(res.xyz, views, ProjectParams())
    found, _dropped = arbitrate(triangulate(rays, views, TriangulationParams()), res.xyz, point_labels)
    by_class: dict[str, int] = {}
    for a in found:
        by_class[a.class_name] = by_class.get(a.class_name, 0) + 1
    return {"folder": str(folder), "frames": len(frames), "registered": len(poses), "points": int(len(res.xyz)),
            "assets": len(found), "by_class": dict(sorted(by_class.items(), key=lambda kv: -kv[1])),
            "located": [{"class": a.class_name, "height_m": round(float(a.centroid_m[2]), 2),
                         "frames": len(a.frames), "confidence": round(float(a.confidence), 2),
                         # what the BIM writer would flag for review in the survey's inventory and report
                         "flag": unusual_height(a.class_name, float(a.centroid_m[2]))} for a in found]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--data", default=str(DEFAULT_DATA), help="a YOLO dataset folder (data.yaml, */images, */labels)")
    ap.add_argument("--model", default=str(resources.default_model()))
    ap.add_argument("--survey-px", type=int, default=100)
    ap.add_argument("--threshold", type=float, default=None, help="score threshold (default: the stage's 0.25)")
    ap.add_argument("--verifier", default="auto", help="the second-stage verifier (firebim.segment.verify) that "
                    "re-judges the detections, as `stage.segment.verifier` in a survey: auto (the default: the bundled "
                    "one with the bundled model), none (the detector alone) or an ONNX")
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--require", action="store_true", help="fail when the data is absent")
    ap.add_argument("--panoramas", default=str(DEFAULT_PANORAMAS),
                    help="a folder of real equirectangular frames without labels whose detections are counted "
                         "(default: the shared openMVG flat; 'none' skips it)")
    ap.add_argument("--no-locate", action="store_true",
                    help="count the panoramas' face detections only; by default they are also reconstructed and "
                         "their assets located as a survey locates them (about 2 min for the flat's 11 frames)")
    ap.add_argument("--splits", default="valid,test",
                    help="comma-separated splits to score (default valid,test: the photos never trained on), or all")
    a = ap.parse_args(argv)
    data = pathlib.Path(a.data)
    if not (data / "data.yaml").is_file():
        print(f"eval-real: no dataset at {data} (data.yaml missing); nothing to score", file=sys.stderr)
        return 2 if a.require else 0
    splits = None if a.splits == "all" else [x.strip() for x in a.splits.split(",") if x.strip()]
    verifier = "" if a.verifier == "none" else a.verifier
    res = evaluate(a.model, data, a.survey_px, DEFAULT_MAP, a.threshold, splits, verifier)
    if not res["photos"]:
        print(f"eval-real: {data}: no photos in the splits {a.splits}", file=sys.stderr)
        return 2
    print(f"{res['photos']} photos ({a.splits}), {res['assets']} labelled assets; model {pathlib.Path(a.model).name}")
    for mode in ("as_photographed", "survey_scale"):
        for c, r in sorted(res[mode].items()):
            print(f"  {mode:16s} {c:22s} recall {r['recall']:.2f}  precision {r['precision']:.2f}  "
                  f"(TP {r['tp']}, FP {r['fp']}, FN {r['fn']})")
    print(f"Photos: {CREDIT}")
    pano_dir = pathlib.Path(a.panoramas)
    if a.panoramas != "none" and pano_dir.is_dir():
        pr = panorama_detections(a.model, pano_dir, verifier=verifier,
                                 marks=FLAT_MARKS if pano_dir.resolve() == DEFAULT_PANORAMAS.resolve() else None)
        res["panoramas"] = pr
        print(f"{pr['panoramas']} real panoramas without labels ({pano_dir.name}; one smoke detector in view): "
              f"{pr['detections']} detections on {pr['faces']} faces, {pr['per_panorama']:.1f} per panorama: "
              + ", ".join(f"{c} {k}" for c, k in pr["by_class"].items()))
        if "known" in pr:
            print("  " + known_summary(pr["known"]))
        if not a.no_locate:
            lr = located_assets(a.model, pano_dir, verifier=verifier)
            res["panoramas"]["located"] = lr
            if "error" in lr:
                print(f"  located as a survey locates them: the frames do not reconstruct: {lr['error']}")
            else:
                print(f"  located as a survey locates them ({lr['registered']} of {lr['frames']} frames registered, "
                      f"{lr['points']} points): {lr['assets']} asset(s)"
                      + "".join(f"; {x['class']} {x['height_m']:.2f} m above the floor, seen in {x['frames']} "
                                f"frames" + (f" (flagged for review: {x['flag']})" if x["flag"] else "")
                                for x in lr["located"]))
        if pano_dir == DEFAULT_PANORAMAS:
            print(f"Panoramas: {PANORAMA_CREDIT}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
