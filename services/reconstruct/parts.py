"""SfM's per-frame work, as tasks any reconstruct worker can take (#17): SIFT features of a few frames, and the
matches of a few frames against the frames sequential matching pairs them with; the survey's mapping then starts
from a COLMAP database assembled from those parts instead of extracting and matching everything in one task.

The parts are COLMAP's own computations, cut where COLMAP cuts them: `extract` runs `pycolmap.extract_features` on
a part's images with the survey's reader and SIFT options (`stage.colmap_extraction`); `match` runs
`pycolmap.match_image_pairs` (matching and geometric verification) on a small database holding only the frames of
a part's pairs; `assemble` writes the keypoints, descriptors, matches and two-view geometries into the survey's
database under the ids `pycolmap.import_images` gives there. The result is the database `stage._run_native` would
have built, pair for pair (tests/test_reconstruct.py compares them), so the mapping, the revisit pass and the
quality gates are unchanged. Parts travel as `.npz` bytes (numpy arrays only; `allow_pickle=False` when read).
"""
from __future__ import annotations

import io
import os
import pathlib
import shutil
import time

import cv2
import numpy as np

from .stage import (REVISIT_MIN_REPEATED, ReconstructionError, ReconstructParams, check_settings, colmap_extraction,
                    colmap_matching, first_octaves, image_size, nadir_mask, opencv_features_of)

# inlier matches that make a pair verified (stage._verified's threshold, COLMAP's min_num_inliers default)
MIN_VERIFIED = 15
# the name of the array that says what a blob holds, and the version of its layout
_KIND, _FEATURES, _MATCHES, _MODELS = ("kind", "firebim-sfm-features-1", "firebim-sfm-matches-1",
                                     "firebim-sfm-models-1")


def _mask(work: pathlib.Path, size: tuple[int, int], params: ReconstructParams) -> pathlib.Path:
    path = work / f"nadir_mask_{size[0]}x{size[1]}_{params.nadir_mask_deg:g}.png"
    if not path.exists():
        cv2.imwrite(str(path), nadir_mask(size[0], size[1], params.nadir_mask_deg))
    return path


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _features_part(name: str, size: tuple[int, int], keypoints: np.ndarray, descriptors: np.ndarray,
                   cpu_seconds: float, first_octave: int) -> bytes:
    """A frame's features part: its keypoints (N x 6) and descriptors (N x 128 uint8), of a `size` (w, h) frame."""
    return _npz(kind=np.array(_FEATURES), name=np.array(name), width=np.array(size[0]), height=np.array(size[1]),
                keypoints=keypoints, descriptors=descriptors, cpu_seconds=np.array(cpu_seconds),
                first_octave=np.array(first_octave))


def _load(blob: bytes, kind: str, what: str) -> dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as exc:
        raise ReconstructionError(f"{what}: not a readable SfM part ({exc})") from None
    if str(arrays.get(_KIND, "")) != kind:
        raise ReconstructionError(f"{what}: not {kind} (holds {arrays.get(_KIND, 'nothing recognisable')})")
    return arrays


def extract(images: list[pathlib.Path], work: pathlib.Path, params: ReconstructParams
            ) -> tuple[dict[str, bytes], dict[str, str]]:
    """SIFT keypoints (N x 6, COLMAP's affine layout) and descriptors (N x 128 uint8) of each frame, as the survey's
    extraction computes them (same reader, camera mask and SIFT options), in one COLMAP extraction per image size
    and first octave (so its threads share the frames). The images must share a folder. Returns (features by frame
    name, why each frame without features has none). `work`: a scratch folder."""
    import pycolmap

    images = [pathlib.Path(p) for p in images]
    if len({p.parent for p in images}) > 1:
        raise ValueError("extract: the images must share a folder")
    out: dict[str, bytes] = {}
    problems: dict[str, str] = {}
    by_size: dict[tuple[int, int], list[pathlib.Path]] = {}
    for p in images:
        try:
            size = image_size(p)
        except ReconstructionError as exc:
            problems[p.name] = str(exc).split(": ", 1)[1]
            continue
        if size[0] != 2 * size[1]:
            problems[p.name] = f"not 2:1 ({size[0]}x{size[1]})"
            continue
        by_size.setdefault(size, []).append(p)
    work.mkdir(parents=True, exist_ok=True)
    check_settings(params)
    if params.sift == "opencv":
        _opencv_extract(by_size, work, params, out, problems)
        return out, problems
    # one extraction per image size and SIFT first octave (`stage.first_octaves`: chosen per frame, or the setting's)
    t0 = time.process_time()
    octave = first_octaves([p for group in by_size.values() for p in group], params)
    probe_cpu = (time.process_time() - t0) / max(1, len(octave))
    groups: dict[tuple[tuple[int, int], int], list[pathlib.Path]] = {}
    for size, group in by_size.items():
        for p in group:
            groups.setdefault((size, octave[p]), []).append(p)
    for (size, first_octave), group in groups.items():
        db_path = work / f"features-{os.getpid()}-{size[0]}x{size[1]}-{first_octave}.db"
        db_path.unlink(missing_ok=True)
        reader, ext = colmap_extraction(params, _mask(work, size, params), first_octave)
        t0 = time.process_time()
        pycolmap.extract_features(db_path, group[0].parent, image_names=[p.name for p in group],
                                  reader_options=reader, camera_mode=pycolmap.CameraMode.SINGLE,
                                  extraction_options=ext)
        cpu = (time.process_time() - t0) / len(group) + probe_cpu
        db = pycolmap.Database.open(str(db_path))
        try:
            ids = {im.name: im.image_id for im in db.read_all_images()}
            for p in group:
                if p.name not in ids:   # COLMAP could not decode it
                    problems[p.name] = "unreadable image"
                    continue
                kp = np.asarray(db.read_keypoints(ids[p.name]), np.float32)
                de = np.asarray(db.read_descriptors(ids[p.name]).data, np.uint8)
                out[p.name] = _features_part(p.name, size, kp, de, cpu, first_octave)
        finally:
            db.close()
            db_path.unlink(missing_ok=True)
    return out, problems


def _opencv_extract(by_size: dict[tuple[int, int], list[pathlib.Path]], work: pathlib.Path, params: ReconstructParams,
                    out: dict[str, bytes], problems: dict[str, str]) -> None:
    """`extract` with OpenCV's SIFT (`stage.opencv_features_of`)."""
    for size, group in by_size.items():
        mask = cv2.imread(str(_mask(work, size, params)), cv2.IMREAD_GRAYSCALE)
        t0 = time.process_time()
        got = list(opencv_features_of(group, params, mask))
        cpu = (time.process_time() - t0) / len(group)
        for p, result in got:
            if isinstance(result, ReconstructionError):
                problems[p.name] = str(result).split(": ", 1)[1]
                continue
            out[p.name] = _features_part(p.name, size, result[0], result[1], cpu, -1)


def first_octave_of(features: dict[str, bytes]) -> dict[str, int]:
    """The SIFT first octave each frame's features came from (OpenCV's SIFT: -1), where its part says (those
    made before session 25 do not)."""
    out = {}
    for name, blob in features.items():
        with np.load(io.BytesIO(blob), allow_pickle=False) as z:
            if "first_octave" in z.files:
                out[name] = int(z["first_octave"])
    return out


def summary(blob: bytes, kind: str, what: str) -> tuple[int, int, float]:
    """(features, or pairs; verified pairs, 0 for features; the CPU seconds the part took its worker), read once."""
    m = _load(blob, _FEATURES if kind == "features" else _MATCHES, what)
    cpu = float(m.get("cpu_seconds", 0.0))
    if kind == "features":
        return int(len(m["keypoints"])), 0, cpu
    pairs = int(m["pairs"])
    return pairs, sum(len(m.get(f"p{k}_inliers", ())) >= MIN_VERIFIED for k in range(pairs)), cpu


def _new_database(path: pathlib.Path, image_dir: pathlib.Path, names: list[str], mask: pathlib.Path,
                  params: ReconstructParams, features: dict[str, bytes], real: dict[str, str] | None = None):
    """A database holding `names` (camera, rig, frame, image rows as `import_images` makes them) with their
    features written from the blobs (`real`: the frame name each of `names` stands for, where it is an alias).
    Returns it open, and the image id of each name."""
    import pycolmap

    path.unlink(missing_ok=True)
    pycolmap.Database.open(str(path)).close()
    reader, _ = colmap_extraction(params, mask)
    pycolmap.import_images(path, image_dir, camera_mode=pycolmap.CameraMode.SINGLE, image_names=names,
                           options=reader)
    db = pycolmap.Database.open(str(path))
    ids = {im.name: im.image_id for im in db.read_all_images()}
    real = real or {}
    for n in names:
        frame = real.get(n, n)
        if frame not in features:   # its extraction failed: imported without features, so it stays unregistered
            db.write_keypoints(ids[n], np.zeros((0, 6), np.float32))
            db.write_descriptors(ids[n], pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT,
                                                                     np.zeros((0, 128), np.uint8)))
            continue
        f = _load(features[frame], _FEATURES, f"features of {frame}")
        if str(f["name"]) != frame:
            db.close()
            raise ReconstructionError(f"features given for {frame} are those of {f['name']}")
        db.write_keypoints(ids[n], np.ascontiguousarray(f["keypoints"], np.float32))
        db.write_descriptors(ids[n], pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT,
                                                                 np.ascontiguousarray(f["descriptors"], np.uint8)))
    return db, ids


def _size(features: dict[str, bytes]) -> tuple[int, int]:
    name, blob = next(iter(features.items()))
    f = _load(blob, _FEATURES, f"features of {name}")
    return int(f["width"]), int(f["height"])


def match(pairs: list[tuple[str, str]], image_dir: pathlib.Path, features: dict[str, bytes], work: pathlib.Path,
          params: ReconstructParams) -> bytes:
    """The matches and verified two-view geometries of each pair (frame names; `features` holds every frame of
    them; `image_dir` the frames themselves, read for their size only), in one COLMAP matching run over a small
    database of those frames, so its threads share the pairs. `work`: scratch."""
    import pycolmap

    names = sorted({n for pair in pairs for n in pair})
    missing = [n for n in names if n not in features]
    if missing:
        raise ReconstructionError(f"no features for {', '.join(missing[:5])}, a frame to match")
    work.mkdir(parents=True, exist_ok=True)
    # the frames under plain aliases inside the scratch database: COLMAP's pairs file splits names at spaces
    scratch = work / f"match-{os.getpid()}"
    shutil.rmtree(scratch, ignore_errors=True)
    (scratch / "images").mkdir(parents=True)
    alias = {n: f"{k:06d}{pathlib.Path(n).suffix.lower()}" for k, n in enumerate(names)}
    for n in names:
        os.symlink(pathlib.Path(image_dir, n).resolve(), scratch / "images" / alias[n])
    mask = _mask(work, _size(features), params)
    db_path = scratch / "match.db"
    t0 = time.process_time()
    db, ids = _new_database(db_path, scratch / "images", sorted(alias.values()), mask, params, features,
                            {v: k for k, v in alias.items()})
    db.close()
    out: dict[str, np.ndarray] = {"kind": np.array(_MATCHES), "first": np.array(pairs[0][0] if pairs else "")}
    try:
        if pairs:
            pairs_txt = scratch / "pairs.txt"
            pairs_txt.write_text("".join(f"{alias[a]} {alias[b]}\n" for a, b in pairs))
            pycolmap.match_image_pairs(db_path, matching_options=colmap_matching(params),
                                       pairing_options=pycolmap.ImportedPairingOptions(
                                           match_list_path=str(pairs_txt)))
        db = pycolmap.Database.open(str(db_path))
        try:
            for k, (a, b) in enumerate(pairs):
                i, j = ids[alias[a]], ids[alias[b]]
                out[f"p{k}_names"] = np.array([a, b])
                if db.exists_matches(i, j):   # (COLMAP records a pair it matched even when it found nothing)
                    out[f"p{k}_matches"] = np.asarray(db.read_matches(i, j), np.uint32).reshape(-1, 2)
                if db.exists_two_view_geometry(i, j):
                    g = db.read_two_view_geometry(i, j)
                    out[f"p{k}_config"] = np.array(int(g.config))
                    for m_name in ("E", "F", "H"):   # those the verification estimated (3 x 3), the rest absent
                        mat = np.asarray(getattr(g, m_name), np.float64)
                        if mat.shape == (3, 3):
                            out[f"p{k}_{m_name}"] = mat
                    out[f"p{k}_inliers"] = np.asarray(g.inlier_matches, np.uint32).reshape(-1, 2)
                    out[f"p{k}_tri_angle"] = np.array(float(g.tri_angle))
                    if g.cam2_from_cam1 is not None:
                        out[f"p{k}_pose"] = np.asarray(g.cam2_from_cam1.matrix(), np.float64)
        finally:
            db.close()
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    out["pairs"] = np.array(len(pairs))
    out["cpu_seconds"] = np.array(time.process_time() - t0)
    return _npz(**out)


def repeated_features(db, names: list[str], min_pairs: int) -> dict[str, np.ndarray]:
    """The keypoints (sorted indices) of each of `names` that are inlier matches of at least `min_pairs` verified
    pairs (MIN_VERIFIED inliers) in the open database `db`; a frame with none has an empty array."""
    import pycolmap

    ids = {im.image_id: im.name for im in db.read_all_images()}
    want = set(names)
    seen: dict[str, list[np.ndarray]] = {n: [] for n in names}
    pair_ids, geometries = db.read_two_view_geometries()
    for pid, g in zip(pair_ids, geometries):
        inliers = np.asarray(g.inlier_matches, np.int64).reshape(-1, 2)
        if len(inliers) < MIN_VERIFIED:
            continue
        a, b = (ids.get(i) for i in pycolmap.pair_id_to_image_pair(pid))
        for name, column in ((a, 0), (b, 1)):
            if name in want:
                seen[name].append(inliers[:, column])
    out = {}
    for n, cols in seen.items():
        if not cols:
            out[n] = np.zeros(0, np.int64)
            continue
        kp, count = np.unique(np.concatenate(cols), return_counts=True)
        out[n] = kp[count >= min_pairs]
    return out


def match_repeated(db_path: pathlib.Path, image_dir: pathlib.Path, pairs: list[tuple[str, str]],
                   work: pathlib.Path, params: ReconstructParams) -> tuple[bytes, int]:
    """`match` on each frame's features that the survey's database at `db_path` (its sequential matches) verified
    in at least `params.revisit_feature_min_pairs` pairs (`repeated_features`; every feature of a frame with fewer
    than REVISIT_MIN_REPEATED of them), the matches' and inliers' indices
    mapped back to the frame's own keypoints, so the part is written into that database as any match part is: the
    revisit pass's matching (stage.ReconstructParams.revisit_feature_min_pairs). Returns (the part, the mean
    number of features a frame was matched with)."""
    import pycolmap

    names = sorted({n for pair in pairs for n in pair})
    db = pycolmap.Database.open(str(db_path))
    try:
        keep = repeated_features(db, names, params.revisit_feature_min_pairs)
        by_name = {im.name: im for im in db.read_all_images()}
        cameras = {c.camera_id: c for c in db.read_all_cameras()}
        features = {}
        for n in names:
            if n not in by_name:
                continue
            im = by_name[n]
            kp = np.asarray(db.read_keypoints(im.image_id), np.float32).reshape(-1, 6)
            de = np.asarray(db.read_descriptors(im.image_id).data, np.uint8).reshape(-1, 128)
            cam = cameras[im.camera_id]
            if len(keep[n]) < REVISIT_MIN_REPEATED:   # few repeat (plain walls): the frame's every feature
                keep[n] = np.arange(len(kp))
            k = keep[n]
            features[n] = _features_part(n, (cam.width, cam.height), kp[k], de[k], 0.0, 0)
    finally:
        db.close()
    m = _load(match([p for p in pairs if p[0] in features and p[1] in features], image_dir, features, work, params),
              _MATCHES, "revisit matches")
    for k in range(int(m["pairs"])):
        a, b = map(str, m[f"p{k}_names"])
        for key in (f"p{k}_matches", f"p{k}_inliers"):
            if key in m:
                x = m[key].astype(np.int64).reshape(-1, 2)
                m[key] = np.stack([keep[a][x[:, 0]], keep[b][x[:, 1]]], 1).astype(np.uint32)
    return _npz(**m), int(round(np.mean([len(keep[n]) for n in features]))) if features else 0


def assemble(db_path: pathlib.Path, image_dir: pathlib.Path, names: list[str], features: dict[str, bytes],
             matches: list[bytes], params: ReconstructParams) -> None:
    """The survey's database from its parts: every frame of `names` with its features, every pair of the match
    parts with its matches and two-view geometry. A frame without features is written without any (it stays
    unregistered, as a frame the one-task extraction finds nothing in)."""
    if not features:
        raise ReconstructionError("no frame has features")
    db_path = pathlib.Path(db_path)
    work = db_path.parent
    tmp = db_path.with_suffix(".assembling")
    db, ids = _new_database(tmp, image_dir, names, _mask(work, _size(features), params), params, features)
    try:
        write_matches(db, ids, matches)
    finally:
        db.close()
    shutil.move(str(tmp), str(db_path))


def write_matches(db, ids: dict[str, int], matches: list[bytes], what: str = "match part") -> int:
    """The matches and two-view geometries of every pair of the match parts `matches` written into the open
    database `db`, whose image id for each frame name is `ids` (a pair with a frame not in it is left out: one the
    survey's check dropped, unreadable or of another size; so is a pair the database has matches of already, as
    COLMAP's matching leaves it: a revisit pair that sequential matching paired too). Returns how many pairs were
    written."""
    import pycolmap

    written = 0
    for blob_i, blob in enumerate(matches):
        m = _load(blob, _MATCHES, f"{what} {blob_i}")
        for k in range(int(m["pairs"])):
            a, b = map(str, m[f"p{k}_names"])
            if a not in ids or b not in ids or db.exists_matches(ids[a], ids[b]):
                continue
            i, j = ids[a], ids[b]
            if f"p{k}_matches" in m:
                db.write_matches(i, j, np.ascontiguousarray(m[f"p{k}_matches"], np.uint32).reshape(-1, 2))
            if f"p{k}_config" in m:
                g = pycolmap.TwoViewGeometry()
                g.config = pycolmap.TwoViewGeometryConfiguration(int(m[f"p{k}_config"]))
                for m_name in ("E", "F", "H"):
                    if f"p{k}_{m_name}" in m:
                        setattr(g, m_name, np.asarray(m[f"p{k}_{m_name}"], np.float64))
                g.inlier_matches = np.ascontiguousarray(m[f"p{k}_inliers"], np.uint32).reshape(-1, 2)
                g.tri_angle = float(m[f"p{k}_tri_angle"])
                if f"p{k}_pose" in m:
                    g.cam2_from_cam1 = pycolmap.Rigid3d(m[f"p{k}_pose"])
                db.write_two_view_geometry(i, j, g)
            written += 1
    return written


# The files of a COLMAP model (Reconstruction.write, binary), as pack_models carries them.
_MODEL_FILES = ("cameras.bin", "rigs.bin", "frames.bin", "images.bin", "points3D.bin")


def pack_models(recs: dict) -> bytes:
    """A mapping's models (index -> pycolmap.Reconstruction) as one blob for the next task: cameras, rigs, frames and
    poses, without the 2-D and 3-D points (`Reconstruction.delete_all_points2D_and_points3D`). The poses are all a
    loop's closure and the point triangulator need: the triangulator reads each frame's keypoints from the
    database (case-two's first model: 37 MB written with its points, ~30 kB without; session 32)."""
    import tempfile

    import pycolmap

    arrays: dict[str, np.ndarray] = {_KIND: np.array(_MODELS), "models": np.array(sorted(recs), np.int64)}
    with tempfile.TemporaryDirectory() as tmp:
        for idx, rec in recs.items():
            slim = pycolmap.Reconstruction(rec)
            slim.delete_all_points2D_and_points3D()
            folder = pathlib.Path(tmp, str(idx))
            folder.mkdir()
            slim.write(str(folder))
            for f in _MODEL_FILES:
                if (folder / f).exists():
                    arrays[f"m{idx}_{f}"] = np.frombuffer((folder / f).read_bytes(), np.uint8)
    return _npz(**arrays)


def unpack_models(blob: bytes, folder: pathlib.Path, what: str = "first mapping") -> dict:
    """The models of a `pack_models` blob, written under `folder`/<index> (emptied first) and read back."""
    import pycolmap

    m = _load(blob, _MODELS, what)
    folder = pathlib.Path(folder)
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    recs = {}
    for idx in (int(i) for i in m["models"]):
        sub = folder / str(idx)
        sub.mkdir()
        for f in _MODEL_FILES:
            if f"m{idx}_{f}" in m:
                (sub / f).write_bytes(m[f"m{idx}_{f}"].tobytes())
        try:
            recs[idx] = pycolmap.Reconstruction(str(sub))
        except Exception as exc:   # (pycolmap raises its own errors for a damaged model)
            raise ReconstructionError(f"{what}: model {idx} unreadable ({exc})") from None
    return recs
