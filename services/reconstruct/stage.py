"""Reconstruct: camera poses and a sparse point cloud from equirectangular frames (pycolmap).

Default: the native EQUIRECTANGULAR camera with SIFT, sequential matching
(linear in frames: each frame is matched to those 1, 2, 4 ... 2^(overlap-1) ahead) and the global
mapper — what registered every frame here where the incremental mapper found
no initial pair (DESIGN §3.5). Fallback when too few frames register: a rig of
virtual pinhole views per panorama (`pycolmap.panorama`). Options that hazard
the run are never used: guided matching aborts the process with a spherical
camera; loop detection and vocabulary trees need a download. Loops are closed
without them: the first mapping's camera centres say where the walk comes back
to a place it has been (frames near each other that the verified matches join
only through a long chain), those frames are matched too, and the mapping runs
again (`revisit_radius_steps`, `revisit_min_hops`). The mappings stop after
their bundle adjustment; the model kept gets its points from COLMAP's point
triangulator and one more bundle adjustment (`points_after_mapping`).

The surveyor stands at the nadir: a camera mask blanks the cap within
`nadir_mask_deg` of straight down.

Resumable: the COLMAP database in the work folder keeps features and matches;
a restart skips the steps whose stamp files exist for the same inputs.

Gravity and metric scale: the floor is the dominant plane below the cameras
(RANSAC, Open3D); its normal is "up". Each camera's height above the floor
points around it (`local_floor_heights`; a long walk bends, so one plane
misjudges it), their median equated with the known `camera_height_m`, gives
the scale; the plane's median height where too few cameras see a floor. The
camera is carried at one height, so a height that drifts along the walk is a
scale that drifts, and refuses the reconstruction (`max_height_drift`).
Without a floor plane, "up" is minus the mean camera down axis (the camera is
held level).
The output frame: z up, floor at z = 0, metres, the first camera above the
origin looking along +x.
"""
from __future__ import annotations

import collections
import dataclasses
import functools
import hashlib
import json
import logging
import os
import pathlib
import shutil
import tempfile
import time

import cv2
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M
from firebim.runtime.similarity import AlignmentError, residuals, umeyama

from .inputs import (DEFAULT_OVERLAP, FRAMES_PER_PART, MAPPER, MATCH_FRAMES_PER_PART, PER_FRAME_TASKS,
                     POINTS_AFTER_MAPPING, REVISIT_PAIRS_PER_PART, REVISIT_RADIUS_STEPS)

log = logging.getLogger(__name__)


class ReconstructionError(RuntimeError):
    """The frames could not be reconstructed; the message says why."""


@dataclasses.dataclass
class ReconstructParams:
    # "global" (default, registers sparse indoor tours) or "incremental".
    mapper: str = MAPPER
    # Longest image side given to SIFT; larger frames are downscaled by COLMAP. 1600 costs 0.6x the extraction
    # but loses accuracy on a long loop (case-two 3.1 cm against 2.6) and a quarter of the points on real frames.
    max_image_size_px: int = 2048
    # Sequential matching: each frame is matched to the frames 2^k ahead of it for k < overlap (1, 2, 4, ... 32 for
    # 6: COLMAP's quadratic overlap; not the next `overlap` frames). 6 since session 31 (COLMAP's default 10 before,
    # up to 512 ahead): frames 64 or more ahead in a walk are far apart, and where the walk comes back to them the
    # revisit pass pairs them by place. In the cached databases of overlap 10, of the pairs 64 and 128 apart
    # case-two verified 0 of 202, case-one 0 of 60, case-two-plain-floor 1 of 202, case-one-plain-floor 8 of 60,
    # FZK-Haus 5 of 14. Those pairs taken out and the rest mapped again (camera RMSE after the loop's closure,
    # 10 -> 6): case-two 1.18 -> 1.18 cm, case-one 1.73 -> 1.73 mm, case-two-plain-floor 4.54 -> 4.49 cm,
    # case-one-plain-floor 2.03 -> 1.95 cm, fzk-haus-plain 1.86 -> 1.87 mm; every frame registered both ways but
    # one of case-two-plain-floor's. The real flat's 11 frames pair no further than 8 either way. It drops 15 % of
    # case-two's pairs, and 27 % of the frames its match tasks load.
    overlap: int = DEFAULT_OVERLAP
    # SfM's per-frame work (features; matches of a frame with its partners) as tasks of their own that any
    # reconstruct worker takes, only the mapping one task per survey (#17; read by the coordinator). False: the
    # whole reconstruction in one task, as before session 14.
    per_frame_tasks: bool = PER_FRAME_TASKS
    # Frames per features task: a few, so that COLMAP's threads share one task's frames on a worker with several
    # cores (read by the coordinator).
    frames_per_part: int = FRAMES_PER_PART
    # Frames per matches task (the pairs of those frames with their partners): more, since each task loads and
    # indexes the features of every frame its pairs touch (inputs.MATCH_FRAMES_PER_PART; read by the coordinator).
    match_frames_per_part: int = MATCH_FRAMES_PER_PART
    # Revisit pairs per matches task (inputs.REVISIT_PAIRS_PER_PART): with per-frame tasks, a survey's mapping is
    # cut in two around the revisit pass's matching, a "mapping" task (the first mapping; it chooses the pairs),
    # "matches" tasks of the pairs, and the mapping that closes the loop with them, so that added workers share that
    # matching too. 0 (the default, session 32: it did not pay in the scale-out bench): the revisit pairs are
    # matched inside the one mapping task (read by the coordinator).
    revisit_pairs_per_part: int = REVISIT_PAIRS_PER_PART
    # Whose SIFT finds the features: "colmap" (COLMAP's own, VLFeat's detector) or "opencv" (OpenCV's SIFT: the
    # same DoG detector and 128-D descriptor, written into COLMAP's database as RootSIFT bytes as COLMAP writes its
    # own). Matching and mapping are COLMAP's either way. OpenCV's extraction is ~3x cheaper: case-two 3.93 CPU s per
    # frame against 6.0 at 7.9 mm against 7.4 mm (session 24). Not the default: on plain walls the loop came out
    # 10.4 cm off (COLMAP's 7.3-7.9 cm), and on the real flat it keeps 84 % of the points (4,281 against 5,123):
    # at the same keypoint count its features give 80 % of COLMAP's verified matches on real frames.
    sift: str = "colmap"
    # Lower SIFT peak threshold finds features on low-contrast (white) walls.
    peak_threshold: float = 0.004
    max_num_features: int = 8192
    # SIFT's first octave: -1 upsamples the image 2x before the pyramid (finds the smallest blobs, at about
    # 3x the extraction cost: 3.25 against 1.08 CPU s per 2048-px frame), 0 starts at the image's own size.
    first_octave: int = -1
    # ... chosen per frame when `first_octave` is -1 (COLMAP's SIFT only): a frame rich in large features is
    # extracted from octave 0, the rest from -1. Rich: SIFT from octave 0 on a 512-px-wide copy of the frame (the
    # survey's peak threshold and nadir mask; ~2 % of an extraction) finds at least this many locations per 10,000
    # unmasked pixels, scaled by the extraction's area against 2048 px wide (extracted at 1024 px, a frame needs 4x
    # the density: octave 0 at half the size finds about a quarter of the features). At 2048 px, rendered textured
    # walls find 35-47 there (case-two, case-one) and 5,400-6,500 locations per frame at octave 0 (enough: octave
    # -1's 8,700-11,000 are cut to `max_num_features` anyway, and 96 % of octave 0's have a twin among them); the
    # real flat's frames find 13-20 (octave 0 keeps only 1,350-1,750 of their 4,500-5,000 locations, and a third of
    # their 3-D points), plain walls over a textured floor 2-10 (case-two-plain-floor): those keep octave -1.
    # case-two: 2.73 against 3.44 CPU s per frame, camera RMSE 1.2 against 0.74 cm, 120,555 points against 163,767;
    # assets from perfect masks 2.6 -> 3.2 cm and one false extinguisher; case-one 1.68 against 3.64 s, 1.5
    # against 0.65 mm, its assets as before (session 25). 0: off (every frame from `first_octave`).
    octave0_min_density: float = 30.0
    # COLMAP's affine-adapted SIFT (each keypoint's shape fitted to its blob, so a patch of floor or wall seen at
    # another slant from another place still matches): "off", "poor" (the frames extracted from octave -1, those
    # poor in large features: real and plain-walled ones) or "all". "poor", session 25, same machine, fresh
    # features: case-two-plain-floor 197/197, camera RMSE 4.4 and 4.9 cm (two runs), scale 0.13 / 0.05 %, against
    # 7.7 cm (195/197), 1.1-1.2x the CPU (the revisit pass verifies 32 of 177 pairs, against 21 of 411); the real flat
    # 11/11, 6,371 points against 5,121, at least 1,713 per frame against 1,353, 1.15x the CPU; case-one-plain-floor
    # 2.6 against 2.3 cm, 8,232 points against 6,164, the same CPU; case-two and case-one (octave 0) unchanged. On
    # plain walls over a plain floor (case-one-plain) 114-116 of 124 frames register from ~2,400 points with no floor
    # plane found, 7.7 m wrong: the default since session 26, once `require_floor` refuses that.
    # OpenCV's SIFT has no affine shapes: "poor" leaves it as it is, "all" is refused.
    estimate_affine_shape: str = "poor"
    # Global positioning solves on a subset of the tracks, enough that each frame keeps this many (0: all);
    # retriangulation afterwards restores the full point cloud. Session 10 kept it off: without revisits,
    # case-two's 197-frame loop got worse with it (4.7 cm against 3.1). With the revisit pass (on by default,
    # below) the loop holds: 6.2 mm (max 1.1 cm) against 5.3 mm, scale 0.008 %; 0.84x the CPU on case-two's
    # first 50 frames (4.42 against 5.26 s per frame, same run); the real flat's 11 frames keep their points
    # (4,802 against 4,803, at least 1,322 per frame) at 0.91x the CPU (session 13). On by default since. 500
    # since session 30 (the loop closed by bundle adjustment from the first mapping's poses): `tools/measure_sfm.py
    # SCENE --set num_threads=1`, 1000 -> 500 tracks, first mapping's seconds (camera RMSE after the closure):
    # case-two 40.0 -> 22.2 s (1.14 -> 1.18 cm), case-one 20.8 -> 14.1 s (1.5 -> 1.4 mm), case-two-plain-floor
    # 10.1 -> 10.5 s (4.56 -> 4.67 cm), case-one-plain-floor 4.6 -> 4.7 s (2.52 -> 2.61 cm); the real flat 11/11,
    # 6,420 points against 6,408, at least 1,714 per frame. The revisit pairs the first mapping picks: case-two 175
    # of which 172 the same as with 1000 (a probe on the cached database, not kept), the others the same. Plain walls
    # have fewer tracks than either limit keeps, so they cost the same.
    positioning_tracks_per_frame: int = 500
    # Revisits (loop closure without a vocabulary tree): after a first mapping, frames that sit within this many
    # walking steps (median distance between consecutive frames) of each other but more than `overlap` frames
    # apart in the walk are matched too (at most `revisit_pairs_per_frame` nearest per frame), and the loop is
    # closed with those matches (`revisit_close`). Sequential matching alone lets a loop drift on plain walls
    # (case-two with plain walls and a textured floor: 1.01 m RMSE; with revisits 0.065 m). 0 disables.
    revisit_radius_steps: float = REVISIT_RADIUS_STEPS
    revisit_pairs_per_frame: int = 8
    # How the revisit matches close the loop: "bundle" triangulates every match, the revisit pairs' too, from the
    # first mapping's poses (COLMAP's point triangulator merges the tracks the walk's return joins) and bundle-adjusts
    # poses and points together, which spreads the drift along the walk, in rounds until the walk settles, and maps
    # again only when it does not (REVISIT_BUNDLE_MAX_CHANGE, REVISIT_BUNDLE_ROUNDS); "remap" always runs the global
    # mapping again with the revisit matches (before session 28). Session 28, same databases, one thread: case-two
    # 1.29 cm against 1.11 (first mapping 4.6 cm), 22 CPU s against 52 (the second mapping 36 s, then its points
    # 16 s); case-one 1.8 mm against 1.5 mm; the plain-walled scenes, whose first mappings drift more, settle in 2-4
    # cheap rounds (case-two-plain-floor 4.63 cm, case-one-plain-floor 2.04 cm; a second mapping 4.8-5.3 and 2.03).
    # The mapping is the part of a survey's SfM that no added worker shares (#17's scale-out; `revisit_pairs_per_part`
    # shares out the revisit pairs' matching).
    revisit_close: str = "bundle"
    # The revisit pairs are matched on the features of each frame that its sequential matching verified in at least
    # this many pairs (inlier matches; `parts.match_repeated`), their indices mapped back to the frame's own: a
    # feature the walk's neighbouring frames saw again is one a frame of the walk's return can see too, and the
    # matching's CPU goes with the features matched (measured: with the number, not its square), inside the
    # survey's one mapping task, which no added worker shares. Session 33, case-two's first mapping, one core (the
    # training running niced beside): every feature 7,631 a frame, 37.4 CPU s, 36 of 176 pairs verified, 1.22 cm
    # after the closure; in 2 pairs 1,322 a frame, 6.5 s, 18 verified, 1.25 cm; in 1 pair 3,947, 15.1 s, 30, 1.27 cm;
    # the first mapping's tracks alone (540) 2.3 s, 18, 1.48 cm. A frame that repeats fewer than
    # REVISIT_MIN_REPEATED (plain walls) is matched on every feature: then case-two 1,465 a frame, 5.8 against
    # 39.4 s, 26 verified, 1.27 against 1.20 cm (docs/results.md). 0: every feature (before session 33).
    revisit_feature_min_pairs: int = 2
    # ... and only frames that the verified sequential matches join through at least this many pairs: with quadratic
    # overlap (offsets 1, 2, 4, 8 ...) any two frames of a straight stretch that are within the radius (12 steps) are
    # joined by at most three once the offsets up to 8 verify, so a pair that needs more is one the walk brings back,
    # or one across a stretch where sequential matching failed: the pairs the revisit pass is for. Closer ones tie nothing new and, when they are all there is, cost a
    # second mapping for nothing (case-one's first 40 frames, a straight corridor: 57 pairs, all within 3; the
    # second mapping 42 s of one thread, the result the same to 0.1 mm). 0: no such filter (before session 15).
    revisit_min_hops: int = 4
    # The global mapper stops after its bundle adjustment (poses from a few thousand tracks), and the model chosen
    # in the end gets its points from COLMAP's point triangulator (`pycolmap.triangulate_points`, the poses held):
    # the mapper's own retriangulation and refinement is more than half of a mapping (case-one's first 40 frames,
    # one thread: 23 of 40 s), and with the revisit pass it was run for a first model that the second replaces.
    # False: every mapping retriangulates and refines as the global mapper does (before session 15).
    points_after_mapping: bool = POINTS_AFTER_MAPPING
    # Blank the cap within this angle of the nadir (the surveyor); 0 disables.
    nadir_mask_deg: float = 35.0
    # Below this share of registered frames, the perspective-rig fallback runs.
    min_registered_ratio: float = 0.5
    # Use the rig fallback at all.
    rig_fallback: bool = True
    # Quality gates (a degenerate reconstruction registers frames from a handful of points and reports a
    # small reprojection error while its poses are metres wrong): fewest 3-D points in all; fewest points a
    # registered frame must observe (else it is dropped as weak); the largest share of the frames that may sit
    # in a second, separate reconstruction (more: the walk is broken, or the frames show unrelated places).
    min_points: int = 150
    min_frame_points: int = 40
    max_second_model_share: float = 0.25
    # The longest run of consecutive frames (walk order) inside the walk that may be unregistered or weak: the
    # parts on either side are joined only through frames that see too little, so the walk's shape is not known
    # (case-one with plain walls: frames 36-57 unregistered or weak, every gate above passed, the path 8 m wrong).
    max_gap_frames: int = 5
    # How far the camera's height above the floor around it may drift along the walk (the range of its median over
    # 15 registered frames at a time, as a share of its median). The camera is carried at one height, so a drift
    # is the reconstruction's scale drifting: a loop left open or folded (case-two-plain-floor without the revisit
    # pass: 12.8 %, path 0.89 m wrong; with it: 2.6 %, 7.9 cm). 0: not judged.
    max_height_drift: float = 0.08
    # Refuse a reconstruction in which no floor plane is found under the cameras: the floor gives the survey its up
    # direction and its metric scale (the camera's carried height), so without one the poses are at unit scale,
    # tilted as the cameras' mean axis says, and untested by the height gate above. It is also what a degenerate
    # reconstruction lacks: case-one-plain (plain walls over a plain floor) with affine shapes registered 116 of 124
    # frames from 2,378 points, every other gate passed, no floor plane among them, the path 7.7 m wrong
    # (session 25). False: accept it at unit scale (the model's own units), as before session 26.
    require_floor: bool = True
    random_seed: int = 0
    num_threads: int = -1
    # The reconstruct worker's work folder (frames, COLMAP databases and models, cached parts, kept so that a survey
    # submitted again resumes) is trimmed to this size, least recently used first, after each task; 0: no limit.
    work_limit_gb: float = 20.0


@dataclasses.dataclass
class FrameResult:
    name: str
    registered: bool
    world_from_camera: np.ndarray  # 4x4, identity when not registered


@dataclasses.dataclass
class Result:
    frames: list[FrameResult]
    xyz: np.ndarray          # (N, 3) float64, metres (gravity-aligned frame)
    rgb: np.ndarray          # (N, 3) uint8
    track_length: np.ndarray  # (N,) uint32
    observers: list[list[str]]  # per point: frames that observe it
    stats: dict

    def centres(self) -> dict[str, np.ndarray]:
        return {f.name: f.world_from_camera[:3, 3] for f in self.frames if f.registered}


def check_frames(paths: list[pathlib.Path]) -> tuple[list[pathlib.Path], list[tuple[str, str]], tuple]:
    """Frames usable by SfM (readable, 2:1, all one size); the rest with reasons."""
    good, bad, size = [], [], None
    for p in paths:
        img = cv2.imread(str(p), cv2.IMREAD_REDUCED_GRAYSCALE_8)
        head = cv2.imread(str(p), cv2.IMREAD_UNCHANGED) if img is not None else None
        if img is None or head is None:
            bad.append((p.name, "unreadable image"))
            continue
        h, w = head.shape[:2]
        if w != 2 * h:
            bad.append((p.name, f"not 2:1 ({w}x{h})"))
            continue
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            bad.append((p.name, f"size {w}x{h} differs from the survey's {size[0]}x{size[1]}"))
            continue
        good.append(p)
    return good, bad, size


def nadir_mask(width: int, height: int, deg: float) -> np.ndarray:
    m = np.full((height, width), 255, np.uint8)
    if deg > 0:
        row = int(round((90.0 - deg + 90.0) / 180.0 * height))
        m[min(row, height):] = 0
    return m


_NOT_IN_DIGEST = ("min_points", "min_frame_points", "max_second_model_share", "max_gap_frames", "max_height_drift",
          "require_floor",
          # (how the work is cut into tasks does not change the result either)
          "per_frame_tasks", "frames_per_part", "match_frames_per_part", "revisit_pairs_per_part",
          "work_limit_gb")
# Settings of the revisit pass only: they do not change the features, sequential matches or first mapping, so they
# are kept out of that digest (a cached first pass stays valid) and stamp the revisit pass's own folder.
_REVISIT = ("revisit_radius_steps", "revisit_pairs_per_frame", "revisit_min_hops", "revisit_close",
            "revisit_feature_min_pairs")
# How the mapping is done, not what it is done from: out of the digest (the features and matches stay valid); the
# first mapping's stamp says which way its models were made (`_mapping_stamp`), so one made another way is mapped again.
_MAPPING = ("points_after_mapping", "positioning_tracks_per_frame")


# Settings added after reconstructions were cached, with the value that does what was done before them: at that
# value they stay out of the digest, so caches made before they existed (hours of SfM) stay valid.
_ADDED_LATER = {"first_octave": -1, "sift": "colmap", "octave0_min_density": 0.0,
                "estimate_affine_shape": "off"}


def sfm_settings(params: ReconstructParams) -> str:
    """The settings that change the features, matches and first mapping, as canonical JSON (cache keys)."""
    # the quality gates judge a finished reconstruction: they do not change it, so they are not in its digest
    settings = {k: v for k, v in dataclasses.asdict(params).items()
                if k not in _NOT_IN_DIGEST + _REVISIT + _MAPPING and not (k in _ADDED_LATER and v == _ADDED_LATER[k])}
    if params.sift == "opencv":   # how OpenCV's threshold follows the peak threshold changes its features too
        settings["opencv_contrast_per_peak"] = OPENCV_CONTRAST_PER_PEAK
    return json.dumps(settings, sort_keys=True)


def _digest(paths: list[pathlib.Path], params: ReconstructParams) -> str:
    h = hashlib.sha256(sfm_settings(params).encode())
    for p in paths:
        st = p.stat()
        h.update(f"{p.name}:{st.st_size}:{int(st.st_mtime)}".encode())
    return h.hexdigest()[:16]


# pycolmap and open3d are imported where they are used: every process that validates its configuration imports this
# module for ReconstructParams (stageparams), and only a reconstruct worker needs them.


def colmap_extraction(params: ReconstructParams, mask_path: pathlib.Path, first_octave: int | None = None):
    """COLMAP's reader and SIFT options for a survey's frames (the one-task path and the parts share them);
    `first_octave`: the one chosen for the frames at hand (`first_octaves`), else the setting's."""
    import pycolmap

    reader = pycolmap.ImageReaderOptions(camera_model="EQUIRECTANGULAR", camera_mask_path=str(mask_path))
    ext = pycolmap.FeatureExtractionOptions(max_image_size=params.max_image_size_px, num_threads=params.num_threads,
                                            use_gpu=False)
    ext.sift.peak_threshold = params.peak_threshold
    ext.sift.max_num_features = params.max_num_features
    ext.sift.first_octave = params.first_octave if first_octave is None else first_octave
    ext.sift.estimate_affine_shape = params.estimate_affine_shape == "all" or (
        params.estimate_affine_shape == "poor" and ext.sift.first_octave == -1)
    return reader, ext


def image_size(image: pathlib.Path) -> tuple[int, int]:
    """(width, height) from the header only (COLMAP decodes the image itself); ReconstructionError naming it when
    it is not an image."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(image) as im:
            return im.size
    except (OSError, UnidentifiedImageError, ValueError):
        raise ReconstructionError(f"{pathlib.Path(image).name}: unreadable image") from None


PROBE_WIDTH = 512


@functools.lru_cache(maxsize=4)
def _probe_sift(peak_threshold: float):
    """COLMAP's SIFT from octave 0 at the probe's size, uncapped (the count is the measure); one per threshold."""
    import pycolmap

    opts = pycolmap.FeatureExtractionOptions(max_image_size=PROBE_WIDTH, num_threads=1, use_gpu=False)
    opts.sift.first_octave = 0
    opts.sift.peak_threshold = peak_threshold
    opts.sift.max_num_features = PROBE_WIDTH * PROBE_WIDTH
    return pycolmap.FeatureExtractor.create(opts)


def octave0_density(image: pathlib.Path, params: ReconstructParams) -> tuple[float, int]:
    """SIFT locations from octave 0 per 10,000 unmasked pixels of a `PROBE_WIDTH`-wide copy of a panorama (the
    survey's peak threshold and nadir mask): how rich the frame is in large features (`octave0_min_density`); and
    the frame's width. JPEG frames are decoded at a reduced size where that is still at least the probe's width
    (the real flat's 5376-px frames at 1/8). ReconstructionError naming the frame when it is not an image."""
    w = image_size(image)[0]
    flag = next((f for k, f in ((8, cv2.IMREAD_REDUCED_GRAYSCALE_8), (4, cv2.IMREAD_REDUCED_GRAYSCALE_4),
                                (2, cv2.IMREAD_REDUCED_GRAYSCALE_2)) if w // k >= PROBE_WIDTH), cv2.IMREAD_GRAYSCALE)
    img = cv2.imread(str(image), flag)
    if img is None:
        raise ReconstructionError(f"{pathlib.Path(image).name}: unreadable image")
    size = (PROBE_WIDTH, PROBE_WIDTH // 2)
    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    kp, _ = _probe_sift(params.peak_threshold).extract_from_uint8_array(np.ascontiguousarray(img))
    xy = np.array([(k.x, k.y) for k in kp], np.float64).reshape(-1, 2)
    mask = nadir_mask(*size, params.nadir_mask_deg)
    at = np.clip(xy.astype(int), 0, [size[0] - 1, size[1] - 1])
    xy = xy[mask[at[:, 1], at[:, 0]] > 0]
    locations = len(np.unique(np.round(xy, 2), axis=0))
    return locations / max(1, int((mask > 0).sum())) * 1e4, w


def octaves_per_frame(params: ReconstructParams) -> bool:
    """Whether SIFT's first octave is chosen frame by frame (`octave0_min_density`)."""
    return params.sift == "colmap" and params.first_octave == -1 and params.octave0_min_density > 0


def first_octaves(images: list[pathlib.Path], params: ReconstructParams) -> dict[pathlib.Path, int]:
    """The SIFT first octave each frame is extracted from: the setting's, or with `octave0_min_density` on (and
    `first_octave` -1, COLMAP's SIFT) 0 for a frame at least that rich in large features, -1 for the rest; a frame
    that cannot be read keeps the setting's (its extraction reports it)."""
    if not octaves_per_frame(params):
        return {p: params.first_octave for p in images}
    out = {}
    for p in images:
        try:
            density, w = octave0_density(p, params)
        except ReconstructionError:
            out[p] = params.first_octave
            continue
        if params.max_image_size_px > 0:
            w = min(w, params.max_image_size_px)
        out[p] = 0 if density * (w / 2048.0) ** 2 >= params.octave0_min_density else -1
    return out


# OpenCV's contrastThreshold for a COLMAP peak threshold. The two scale the DoG differently: on the real flat's
# frames (5376 px, taken at 2048, the nadir masked) OpenCV at 2x COLMAP's peak threshold finds as many keypoints
# (6.1k against 6.2k per frame at 0.004; at 3x 4.9k); rendered textured frames reach `max_num_features` either way.
OPENCV_CONTRAST_PER_PEAK = 2.0


def check_settings(params: ReconstructParams) -> None:
    """ReconstructionError naming the setting when one of the stage's choices (`sift`, `estimate_affine_shape`, the
    revisit pass's `revisit_close`) is not one this stage has, or cannot do what is asked: before any work is done."""
    if params.sift not in ("colmap", "opencv"):
        raise ReconstructionError(f"stage.reconstruct.sift: {params.sift!r} is neither 'colmap' nor 'opencv'")
    if params.estimate_affine_shape not in ("off", "poor", "all"):
        raise ReconstructionError(f"stage.reconstruct.estimate_affine_shape: {params.estimate_affine_shape!r} is "
                                  "not 'off', 'poor' or 'all'")
    if params.revisit_close not in ("bundle", "remap"):
        raise ReconstructionError(f"stage.reconstruct.revisit_close: {params.revisit_close!r} is neither 'bundle' "
                                  "nor 'remap'")
    if params.sift == "opencv" and params.estimate_affine_shape == "all":   # ("poor": a no-op there)
        raise ReconstructionError("stage.reconstruct.sift: 'opencv' has no affine shapes; estimate_affine_shape "
                                  f"{params.estimate_affine_shape!r} needs sift 'colmap'")
    if params.sift == "opencv" and params.first_octave != -1:
        # OpenCV's SIFT always doubles the image before its first octave
        raise ReconstructionError("stage.reconstruct.sift: 'opencv' starts at octave -1 only; "
                                  f"first_octave {params.first_octave} needs sift 'colmap'")


def opencv_features(image: pathlib.Path, params: ReconstructParams, mask: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints (N x 6: x, y and the affine shape, COLMAP's layout and pixel convention, in the frame's own
    pixels) and descriptors (N x 128 uint8, RootSIFT scaled as COLMAP stores them) of one frame by OpenCV's SIFT:
    the image downscaled to `max_image_size_px` as COLMAP does, the features under `mask` (0: none) dropped, the
    largest-scale `max_num_features` locations kept with all their orientations, as COLMAP's extractor keeps them
    (OpenCV's own cap keeps the strongest responses, which cut case-one's low-contrast floor until no floor plane
    was found). ReconstructionError naming the frame when it is not an image."""
    img = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ReconstructionError(f"{pathlib.Path(image).name}: unreadable image")
    h, w = img.shape
    s = 1.0
    if params.max_image_size_px > 0 and max(w, h) > params.max_image_size_px:
        s = max(w, h) / params.max_image_size_px
        img = cv2.resize(img, (round(w / s), round(h / s)), interpolation=cv2.INTER_AREA)
    if mask is not None:
        mask = cv2.resize(mask, (img.shape[1], img.shape[0]), interpolation=cv2.INTER_NEAREST)
    sift = cv2.SIFT_create(nfeatures=0, nOctaveLayers=3,
                           contrastThreshold=OPENCV_CONTRAST_PER_PEAK * params.peak_threshold,
                           edgeThreshold=10, sigma=1.6, enable_precise_upscale=True)
    kps, desc = sift.detectAndCompute(img, mask)
    if not kps:
        return np.zeros((0, 6), np.float32), np.zeros((0, 128), np.uint8)
    xy = np.array([k.pt for k in kps], np.float64)
    size = np.array([k.size for k in kps], np.float64)
    # OpenCV's angle is in degrees, COLMAP's orientation the same angle in radians (measured: the same keypoints of
    # the two extractors agree in position to 0 px median, scale to 0.01 %, descriptor cosine 0.996)
    theta = np.deg2rad(np.array([k.angle for k in kps], np.float64))
    if params.max_num_features > 0:
        # one location per keypoint position (a second orientation shares it), the largest scales first
        _, first, loc = np.unique(np.round(xy, 3), axis=0, return_index=True, return_inverse=True)
        loc = loc.ravel()
        if len(first) > params.max_num_features:
            keep_loc = np.zeros(len(first), bool)
            keep_loc[np.argsort(-size[first], kind="stable")[:params.max_num_features]] = True
            keep = keep_loc[loc]
            xy, size, theta, desc = xy[keep], size[keep], theta[keep], desc[keep]
    scale = size / 2.0 * s
    c, n = scale * np.cos(theta), scale * np.sin(theta)
    kp = np.column_stack([(xy + 0.5) * s, c, -n, n, c]).astype(np.float32)   # COLMAP: pixel centres at +0.5
    d = desc.astype(np.float64)
    d = np.sqrt(d / np.maximum(d.sum(axis=1, keepdims=True), 1e-12))        # L1 then square root: RootSIFT
    return kp, np.clip(np.round(512.0 * d), 0, 255).astype(np.uint8)


def opencv_features_of(images: list[pathlib.Path], params: ReconstructParams, mask: np.ndarray | None = None):
    """`opencv_features` of each image, as (image, (keypoints, descriptors) or the ReconstructionError), in order:
    one frame per thread (`num_threads`; -1: every core), as COLMAP's extractor spreads its frames, each frame on
    one OpenCV thread (OpenCV's SIFT releases the GIL)."""
    import concurrent.futures

    def one(image):
        try:
            return image, opencv_features(image, params, mask)
        except ReconstructionError as exc:
            return image, exc

    threads = params.num_threads if params.num_threads > 0 else (os.cpu_count() or 1)
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        with concurrent.futures.ThreadPoolExecutor(max(1, threads)) as pool:
            yield from pool.map(one, images)
    finally:
        cv2.setNumThreads(before)


def colmap_matching(params: ReconstructParams):
    """COLMAP's matching options for a survey's frames."""
    import pycolmap

    matching = pycolmap.FeatureMatchingOptions(num_threads=params.num_threads, use_gpu=False)
    matching.guided_matching = False  # aborts the process with a spherical camera
    return matching


def _write_octaves(work: pathlib.Path, octaves: dict[str, int]) -> None:
    """The SIFT first octave each frame's features came from, kept beside the database it describes."""
    (work / "first_octaves.json").write_text(json.dumps(octaves, sort_keys=True))


def _octave_counts(work: pathlib.Path, names: list[str]) -> dict[str, int]:
    """{"0": frames extracted from octave 0, "-1": ...} of the survey's frames; {} for a cache made before it was
    kept (session 25)."""
    try:
        octaves = json.loads((work / "first_octaves.json").read_text())
    except (OSError, ValueError):
        return {}
    return {str(k): v for k, v in sorted(collections.Counter(octaves[n] for n in names if n in octaves).items())}


def _run_native(image_dir: pathlib.Path, work: pathlib.Path, names: list[str], size, params, progress, parts=None):
    import pycolmap

    db = work / "database.db"
    timings = {}
    mask_path = work / "nadir_mask.png"
    cv2.imwrite(str(mask_path), nadir_mask(size[0], size[1], params.nadir_mask_deg))
    t0 = time.perf_counter()
    if parts is not None and not (work / "matched.stamp").exists():
        # features and matches computed as the survey's per-frame tasks (parts.py): only their assembly here
        from .parts import assemble, first_octave_of
        assemble(db, image_dir, names, parts[0], parts[1], params)
        _write_octaves(work, first_octave_of(parts[0]))
        (work / "extracted.stamp").write_text("parts")
        (work / "matched.stamp").write_text("parts")
        timings["assemble_seconds"] = time.perf_counter() - t0
    if not (work / "extracted.stamp").exists():
        db.unlink(missing_ok=True)
        if params.sift == "opencv":
            # the per-frame tasks' extraction and database writer, so the two paths' databases are the same
            from .parts import _new_database, extract, first_octave_of
            features, _ = extract([image_dir / n for n in names], work, params)
            _new_database(db, image_dir, names, mask_path, params, features)[0].close()
            _write_octaves(work, first_octave_of(features))
        else:
            # one extraction per first octave (most surveys: one); with several, the frames are imported first, so
            # that their ids (the order COLMAP matches each pair in) are those of one extraction and of the parts
            chosen = first_octaves([image_dir / n for n in names], params)
            octaves = {n: chosen[image_dir / n] for n in names}
            if len(set(octaves.values())) > 1:
                pycolmap.Database.open(str(db)).close()
                pycolmap.import_images(db, image_dir, camera_mode=pycolmap.CameraMode.SINGLE, image_names=names,
                                       options=colmap_extraction(params, mask_path)[0])
            for octave in sorted(set(octaves.values()), reverse=True):
                reader, ext = colmap_extraction(params, mask_path, octave)
                pycolmap.extract_features(db, image_dir, image_names=[n for n in names if octaves[n] == octave],
                                          reader_options=reader, camera_mode=pycolmap.CameraMode.SINGLE,
                                          extraction_options=ext)
            _write_octaves(work, octaves)
        (work / "extracted.stamp").write_text("ok")
    timings["extract_seconds"] = time.perf_counter() - t0
    progress(0.3)
    t0 = time.perf_counter()
    if not (work / "matched.stamp").exists():
        pairing = pycolmap.SequentialPairingOptions(overlap=params.overlap, loop_detection=False)
        pycolmap.match_sequential(db, pairing_options=pairing, matching_options=colmap_matching(params))
        (work / "matched.stamp").write_text("ok")
    timings["match_seconds"] = time.perf_counter() - t0
    progress(0.6)
    t0 = time.perf_counter()
    sparse = work / "sparse"
    how = _mapping_stamp(params)
    if (work / "mapped.stamp").exists() and (work / "mapped.stamp").read_text() == how:
        # a crash after mapping: the models on disk are the result
        recs = {int(d.name): pycolmap.Reconstruction(str(d)) for d in sorted(sparse.iterdir()) if d.is_dir()}
        if recs:
            timings["map_seconds"] = time.perf_counter() - t0
            return recs, timings
    recs = _map(db, image_dir, sparse, params)
    (work / "mapped.stamp").write_text(how)
    timings["map_seconds"] = time.perf_counter() - t0
    return recs, timings


def _aliases(db_path: pathlib.Path, image_dir: pathlib.Path, folder: pathlib.Path, names: list[str]
             ) -> tuple[dict[str, str], pathlib.Path]:
    """Frames whose names hold whitespace renamed in the database at `db_path` (and linked under the new name in
    `folder`/images): ({name: alias}, the image folder to map with). Nothing to rename: ({}, image_dir)."""
    import pycolmap

    odd = [n for n in names if any(c.isspace() for c in n)]
    if not odd:
        return {}, image_dir
    alias = {n: f"firebim_alias_{k:06d}{pathlib.Path(n).suffix}" for k, n in enumerate(odd)}
    images = folder / "images"
    shutil.rmtree(images, ignore_errors=True)
    images.mkdir(parents=True)
    for n in names:
        os.symlink((image_dir / n).resolve(), images / alias.get(n, n))
    db = pycolmap.Database.open(str(db_path))
    try:
        for im in db.read_all_images():
            if im.name in alias:
                im.name = alias[im.name]
                db.update_image(im)
    finally:
        db.close()
    return alias, images


def _mapping_kind(params) -> str:
    """What a first mapping's stamp says of its models: "ok" (points as the mapper makes them, as before session 15),
    or "poses" (the mapper's points only, until `_add_points`)."""
    return "poses" if params.points_after_mapping and params.mapper == "global" else "ok"


def _mapping_stamp(params) -> str:
    """What a first mapping's stamp says: its kind (`_mapping_kind`), and for the global mapper the tracks per frame
    its positioning solved on."""
    kind = _mapping_kind(params)
    return f"{kind} tracks={params.positioning_tracks_per_frame}" if params.mapper == "global" else kind


def _map(db: pathlib.Path, image_dir: pathlib.Path, sparse: pathlib.Path, params, rename: dict | None = None) -> dict:
    """Map the matches in `db` into models written under `sparse` (emptied first); `rename`: image names to give
    back in the models (see `_aliases`). With `points_after_mapping`, the global mapper stops after its bundle
    adjustment (`_add_points` completes the model that is kept)."""
    import pycolmap

    if sparse.exists():
        shutil.rmtree(sparse)
    sparse.mkdir()
    if params.mapper == "global":
        opts = pycolmap.GlobalPipelineOptions(num_threads=params.num_threads, random_seed=params.random_seed)
        if params.positioning_tracks_per_frame > 0:
            opts.mapper.track_required_tracks_per_view = params.positioning_tracks_per_frame
        opts.mapper.skip_retriangulation = params.points_after_mapping
        recs = pycolmap.global_mapping(db, image_dir, sparse, opts)
    else:
        opts = pycolmap.IncrementalPipelineOptions(num_threads=params.num_threads, random_seed=params.random_seed)
        recs = pycolmap.incremental_mapping(db, image_dir, sparse, opts)
    for rec in recs.values():
        for im in rec.images.values():
            if rename and im.name in rename:
                im.name = rename[im.name]
    _write_models(recs, sparse)
    return recs


def _write_models(recs: dict, sparse: pathlib.Path) -> None:
    """Each model of `recs` under `sparse`/<its index>, as the mapping's cache (a resumed pass reads them back)."""
    for idx, rec in recs.items():
        (sparse / str(idx)).mkdir(parents=True, exist_ok=True)
        rec.write(str(sparse / str(idx)))


def _add_points(rec, params, db: pathlib.Path, image_dir: pathlib.Path, rename: dict | None = None):
    """The model `rec` (mapped from `db` with `points_after_mapping`) with the points COLMAP's point triangulator
    finds from its poses (the poses and the camera held; `rename` as in `_map`, the names the database has being
    its keys' aliases); `rec` itself when the model was mapped with its points already."""
    if _mapping_kind(params) != "poses":
        return rec
    return _triangulate_and_adjust(rec, params, db, image_dir, rename)


# Rounds of refinement COLMAP's point triangulator runs after triangulating (IncrementalPipelineOptions.
# ba_global_max_refinements, default 5: a bundle adjustment of the points with the poses held, then its tracks merged,
# completed and filtered, until few observations change). The bundle adjustment of poses and points that follows
# refines the points again, so one round is kept. Session 29, the loop closure's rounds from the same first mappings
# (CPU s, one thread; camera RMSE after; 5 rounds -> 1): case-two 32.1 -> 22.7 s (1.19 -> 1.16 cm), case-one
# 31.8 -> 21.5 s (1.8 -> 1.7 mm), case-two-plain-floor 12.2 -> 10.7 s (4.65 -> 4.40 cm), case-one-plain-floor
# 13.2 -> 11.1 s (1.91 -> 2.18 cm), each settling in as many rounds as before.
TRIANGULATION_REFINEMENTS = 1


def _triangulate_and_adjust(rec, params, db: pathlib.Path, image_dir: pathlib.Path, rename: dict | None = None):
    """`rec` with its points replaced by those COLMAP's point triangulator finds from its poses in `db`'s matches
    (with TRIANGULATION_REFINEMENTS rounds of its own refinement), then one bundle adjustment of poses and points
    (`rename` as in `_add_points`). In place: pycolmap's triangulator works on the model it is given and returns it."""
    import pycolmap

    rename = rename or {}
    to_db = {v: k for k, v in rename.items()}

    def named(model, names: dict):
        for im in model.images.values():
            im.name = names.get(im.name, im.name)

    named(rec, to_db)
    opts = pycolmap.IncrementalPipelineOptions(num_threads=params.num_threads, random_seed=params.random_seed)
    opts.ba_global_max_refinements = TRIANGULATION_REFINEMENTS
    try:
        with tempfile.TemporaryDirectory() as out:
            full = pycolmap.triangulate_points(rec, db, image_dir, out, clear_points=True, options=opts,
                                               refine_intrinsics=False)
    finally:
        named(rec, rename)
    named(full, rename)
    # and one bundle adjustment of the poses with all those points, in place of the mapper's rounds of refinement
    # (case-one's first 40 frames: 1.17 mm RMSE from the triangulated points alone, 0.52 mm after it, 0.41 mm from
    # the mapper's own)
    ba = pycolmap.BundleAdjustmentOptions(print_summary=False)
    ba.ceres.solver_options.num_threads = params.num_threads
    pycolmap.bundle_adjustment(full, ba)
    return full


def revisit_pairs(centres: dict[str, np.ndarray], names: list[str], overlap: int, radius_steps: float,
                  per_frame: int, hops: np.ndarray | None = None, min_hops: int = 0) -> list[tuple[str, str]]:
    """Pairs of frames the walk brings back to the same place: within `radius_steps` walking steps (the median
    distance between frames consecutive in the walk) of each other by the first mapping's camera centres, more
    than `overlap` frames apart in the walk (closer ones the sequential matching has paired already), and, given
    `hops` (`match_hops`), joined by the verified matches through at least `min_hops` pairs; at most `per_frame`
    nearest for each frame. Sorted, each pair once, in walk order."""
    at = {n: i for i, n in enumerate(names)}
    reg = sorted((n for n in centres if n in at), key=at.get)
    if len(reg) < 3 or radius_steps <= 0 or per_frame <= 0:
        return []
    P = np.array([centres[n] for n in reg], np.float64)
    idx = np.array([at[n] for n in reg])
    steps = np.linalg.norm(np.diff(P, axis=0), axis=1)[np.diff(idx) == 1]   # between frames consecutive in the walk
    if not len(steps) or np.median(steps) <= 0:
        return []
    radius = radius_steps * float(np.median(steps))
    pairs = set()
    for k in range(len(reg)):
        d = np.linalg.norm(P - P[k], axis=1)
        ok = (np.abs(idx - idx[k]) > overlap) & (d < radius)
        if hops is not None and min_hops > 0:
            ok &= hops[idx[k], idx] >= min_hops
        for m in [m for m in np.argsort(d, kind="stable") if ok[m]][:per_frame]:
            pairs.add((min(idx[k], idx[m]), max(idx[k], idx[m])))
    return [(names[i], names[j]) for i, j in sorted(pairs)]


def choose_revisits(work: pathlib.Path, names: list[str], recs: dict, params) -> list[tuple[str, str]]:
    """The revisit pairs of a survey's first mapping `recs` (its largest model; `revisit_pairs`), its matches in
    `work`/database.db; [] when the pass is off or nothing registered."""
    if params.revisit_radius_steps <= 0 or not recs:
        return []
    best = max(recs.values(), key=lambda r: r.num_reg_images())
    hops = match_hops(work / "database.db", names) if params.revisit_min_hops > 0 else None
    return revisit_pairs(_poses_centres(best), names, params.overlap, params.revisit_radius_steps,
                         params.revisit_pairs_per_frame, hops, params.revisit_min_hops)


def _revisit(work: pathlib.Path, image_dir: pathlib.Path, names: list[str], recs: dict, params,
             timings: dict, given: tuple[list[tuple[str, str]], list[bytes]] | None = None
             ) -> tuple[dict, dict, tuple | None]:
    """The revisit pass (see ReconstructParams.revisit_radius_steps): the first mapping's models, or the loop closed
    with the revisit pairs matched too (`revisit_close`), when that registers no fewer frames and reshapes the walk
    no more than closing a loop does (`path_change`). `given`: the revisit pairs (`choose_revisits`, by the
    survey's "mapping" task) and their match parts (`parts.match`, by "matches" tasks), instead of choosing and
    matching them here. Works on a copy of the database, so the first pass's cache stays as it was; resumable by its
    own stamp. Returns (models, the pass's figures for the stats, (the database, image folder and names given back)
    the models were mapped from, for `_add_points`; None when the models have their points already: the loop closed
    by bundle adjustment)."""
    import pycolmap

    source = (work / "database.db", image_dir, None)
    if params.revisit_radius_steps <= 0 or not recs:
        return recs, {}, source
    t0 = time.perf_counter()
    folder = work / "revisit"
    key = json.dumps({"inputs": (work / "inputs.digest").read_text(),
                      **{k: getattr(params, k) for k in _REVISIT + _MAPPING},
                      **({"bundle": [REVISIT_BUNDLE_MAX_CHANGE, REVISIT_BUNDLE_ROUNDS, TRIANGULATION_REFINEMENTS]}
                         if params.revisit_close == "bundle" else {}),
                      **({"repeated": REVISIT_MIN_REPEATED} if params.revisit_feature_min_pairs > 0 else {})},
                     sort_keys=True)
    stamp = folder / "done.stamp"
    done = json.loads(stamp.read_text()) if stamp.exists() else {}
    if done.get("key") == key:
        if done["used"]:
            recs = {int(d.name): pycolmap.Reconstruction(str(d)) for d in sorted((folder / "sparse").iterdir())
                    if d.is_dir()}
            alias, map_dir = _aliases(folder / "database.db", image_dir, folder, names)
            source = (None if done.get("closed_by") == "bundle" else
                      (folder / "database.db", map_dir, {v: k for k, v in alias.items()}))
    else:
        best = max(recs.values(), key=lambda r: r.num_reg_images())
        first = _poses_centres(best)
        pairs = list(given[0]) if given is not None else choose_revisits(work, names, recs, params)
        done = {"key": key, "pairs": len(pairs), "verified": 0, "used": False}
        if pairs:
            if folder.exists():
                shutil.rmtree(folder)
            folder.mkdir()
            db = folder / "database.db"
            shutil.copyfile(work / "database.db", db)
            # COLMAP's pairs file splits names at whitespace ("IMG 0001.JPG" matched nothing, silently): such
            # frames are renamed inside this copy of the database, and back in the models mapped from it
            alias, map_dir = _aliases(db, image_dir, folder, names)
            (folder / "pairs.txt").write_text("".join(f"{alias.get(a, a)} {alias.get(b, b)}\n" for a, b in pairs))
            back = {v: k for k, v in alias.items()}
            if given is None and params.revisit_feature_min_pairs > 0:
                from .parts import match_repeated
                t_match = time.process_time()
                blob, done["features_per_frame"] = match_repeated(work / "database.db", image_dir, pairs,
                                                                  folder / "scratch", params)
                done["match_cpu_seconds"] = round(time.process_time() - t_match, 2)
                shutil.rmtree(folder / "scratch", ignore_errors=True)
                given = (pairs, [blob])
            if given is not None:
                from .parts import write_matches
                opened = pycolmap.Database.open(str(db))
                try:
                    write_matches(opened, {back.get(im.name, im.name): im.image_id for im in opened.read_all_images()},
                                  list(given[1]), "revisit match part")
                finally:
                    opened.close()
            else:
                t_match = time.process_time()
                pycolmap.match_image_pairs(db, matching_options=colmap_matching(params),
                                           pairing_options=pycolmap.ImportedPairingOptions(
                                               match_list_path=str(folder / "pairs.txt")))
                done["match_cpu_seconds"] = round(time.process_time() - t_match, 2)
            done["verified"] = _verified(db, [(alias.get(a, a), alias.get(b, b)) for a, b in pairs])
            if done["verified"]:
                closed_by = "remap"
                if params.revisit_close == "bundle":
                    # (on a copy: the rounds work in place, and an unsettled or refused closure keeps the first)
                    closed, moves, settled = settle(
                        pycolmap.Reconstruction(best), lambda m: _triangulate_and_adjust(m, params, db, map_dir, back),
                        _poses_centres, names)
                    done["bundle_moves"] = moves
                    if settled:
                        closed_by, again = "bundle", {0: closed}
                        shutil.rmtree(folder / "sparse", ignore_errors=True)
                        _write_models(again, folder / "sparse")
                    else:
                        log.info("closing the loop by bundle adjustment still moved the walk by %s of its length after "
                                 "%d rounds: mapping again with the revisit matches", moves[-1], len(moves))
                if closed_by == "remap":
                    again = _map(db, map_dir, folder / "sparse", params, back)
                done["closed_by"] = closed_by
                n_before = best.num_reg_images()
                after = max(again.values(), key=lambda r: r.num_reg_images()) if again else None
                n_after = after.num_reg_images() if after is not None else 0
                change = path_change(first, _poses_centres(after), names) if after else None
                if n_after < n_before:
                    log.warning("revisit pass registered %d frames against %d without it: not used", n_after, n_before)
                elif change is None or change[0] > REVISIT_MAX_PATH_CHANGE or change[1] > REVISIT_MAX_STEP_CHANGE:
                    # a loop closure spreads the drift along the walk: a bigger change is a wrong pair (two
                    # look-alike places matched) or a failed mapping, not a correction
                    log.warning("revisit pass reshaped the walk (%s): not used", change)
                else:
                    recs, done["used"] = again, True
                    source = None if closed_by == "bundle" else (db, map_dir, back)
                if change is not None:
                    done["path_change"], done["step_change_p95"] = round(change[0], 5), round(change[1], 4)
        folder.mkdir(exist_ok=True)
        stamp.write_text(json.dumps(done))
    timings["revisit_seconds"] = time.perf_counter() - t0
    return recs, {"revisit_pairs": done["pairs"], "revisit_pairs_verified": done["verified"],
                  "revisit_used": done["used"],
                  **{f"revisit_{k}": done[k] for k in ("path_change", "step_change_p95", "closed_by", "bundle_moves",
                                                       "features_per_frame", "match_cpu_seconds")
                     if k in done}}, source


# A frame with fewer repeated features than this is matched on all it has in the revisit pass (`parts.match_repeated`):
# plain walls repeat few (case-two-plain-floor: 185 a frame in 2 pairs or more), too few to verify a revisit pair on
# (0 of 187 verified, the loop left open at 14.2 cm against 5.3 cm with every feature; session 33), and their
# frames have few features to match anyway (the whole pass's matching there 7.9 CPU s against case-two's 39).
REVISIT_MIN_REPEATED = 1000
# How much the revisit pass may reshape the walk: the RMS change of the camera centres after the best similarity, as
# a share of the walk's length (case-two-plain-floor closing a metre of drift: 0.65 %), and the 95th percentile of
# the change of a step between consecutive frames (|log| of the ratio; there 0.08).
REVISIT_MAX_PATH_CHANGE = 0.03
REVISIT_MAX_STEP_CHANGE = 0.25
# The loop closed by bundle adjustment (`revisit_close` "bundle"): rounds of triangulation and bundle adjustment, each
# from the last one's poses, until one moves the walk by at most REVISIT_BUNDLE_MAX_CHANGE of its length (RMS, after
# the best similarity), at most REVISIT_BUNDLE_ROUNDS; not settled by then, the walk is mapped again instead. COLMAP's
# triangulator joins the revisit pairs' tracks only within its reprojection and angle tolerances, so a first mapping
# that drifted far (plain walls) needs several rounds: each joins what the last one's poses bring within reach.
# Session 28, same databases, the move of each round (camera RMSE after it): case-two 0.025 % (1.29 cm; a second
# mapping 1.11 cm), case-one 0.016 % (1.8 mm; 1.5 mm); case-two-plain-floor 0.078, 0.020 % (4.87, 4.65 cm; 4.8-5.3),
# case-one-plain-floor 0.15, 0.09, 0.04, 0.027 % (10.5, 4.5, 2.9, 2.1 cm; 2.05).
REVISIT_BUNDLE_MAX_CHANGE = 0.0003
REVISIT_BUNDLE_ROUNDS = 6


def settle(model, step, centres_of, names: list[str], max_change: float = REVISIT_BUNDLE_MAX_CHANGE,
           rounds: int = REVISIT_BUNDLE_ROUNDS) -> tuple[object, list[float | None], bool]:
    """`step` applied to `model` again and again until a round moves the walk (`centres_of`: a model's camera
    centres by frame name, `names` the walk's order) by at most `max_change` of its length (`path_change`), at most
    `rounds` times. Returns (the last model, each round's move, None where it could not be told, whether it settled)."""
    before, moves, settled = centres_of(model), [], False
    for _ in range(rounds):
        model = step(model)
        now = centres_of(model)
        moved = path_change(before, now, names)
        before = now
        moves.append(round(moved[0], 6) if moved else None)
        settled = moved is not None and moved[0] <= max_change   # (the move itself: the figure kept is rounded)
        if moved is None or settled:
            break
    return model, moves, settled


def path_change(first: dict[str, np.ndarray], second: dict[str, np.ndarray], names: list[str]
                ) -> tuple[float, float] | None:
    """How differently two reconstructions shape one walk: (RMS distance between the frames' centres after the best
    similarity, as a share of the first's walk length; 95th percentile of |log| of the ratio of the steps between
    consecutive frames). None when fewer than 3 frames are in both."""
    common = [n for n in names if n in first and n in second]
    if len(common) < 3:
        return None
    A = np.array([second[n] for n in common], np.float64)
    B = np.array([first[n] for n in common], np.float64)
    try:
        sim = umeyama(A, B)
    except AlignmentError:   # every frame at one place
        return None
    rms = float(np.sqrt(np.mean(residuals(sim, A, B) ** 2)))
    s1 = np.linalg.norm(np.diff(B, axis=0), axis=1)
    s2 = np.linalg.norm(np.diff(A, axis=0), axis=1) * sim.scale
    length = float(s1.sum())
    if length <= 0:
        return None
    ratio = np.abs(np.log(np.maximum(s2, 1e-12) / np.maximum(s1, 1e-12)))
    return rms / length, float(np.percentile(ratio, 95))


def match_hops(db_path: pathlib.Path, names: list[str], min_inliers: int = 15) -> np.ndarray:
    """(len(names), len(names)) float array: the fewest verified pairs (at least `min_inliers` inlier matches, as
    `_verified` counts them) that join two frames in the database at `db_path`; inf where none do."""
    import pycolmap
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    index = {n: i for i, n in enumerate(names)}
    db = pycolmap.Database.open(str(db_path))
    try:
        at = {im.image_id: index[im.name] for im in db.read_all_images() if im.name in index}
        pair_ids, inliers = db.read_two_view_geometry_num_inliers()
    finally:
        db.close()
    edges = [(at[a], at[b]) for pid, k in zip(pair_ids, inliers) if k >= min_inliers
             for a, b in [pycolmap.pair_id_to_image_pair(pid)] if a in at and b in at]
    n = len(names)
    if not edges:
        none = np.full((n, n), np.inf)
        np.fill_diagonal(none, 0)
        return none
    i, j = np.array(edges).T
    graph = csr_matrix((np.ones(2 * len(i)), (np.r_[i, j], np.r_[j, i])), shape=(n, n))
    return shortest_path(graph, directed=False, unweighted=True)


def _verified(db_path: pathlib.Path, pairs: list[tuple[str, str]], min_inliers: int = 15) -> int:
    """How many of the pairs have a verified two-view geometry (at least `min_inliers` inlier matches)."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        return sum(len(db.read_two_view_geometry(ids[a], ids[b]).inlier_matches) >= min_inliers
                   for a, b in pairs if a in ids and b in ids)
    finally:
        db.close()


def _poses_centres(rec) -> dict[str, np.ndarray]:
    return {n: T[:3, 3] for n, T in _poses_from_native(rec, []).items()}


def _rig_fallback(image_dir: pathlib.Path, work: pathlib.Path, params):
    import pycolmap
    from pycolmap import panorama as pano_rec

    out = work / "rig"
    if out.exists():
        shutil.rmtree(out)
    opts = pano_rec.PanoramaReconstructionOptions(matcher=pano_rec.Matcher.SEQUENTIAL,
                                                  mapper=pano_rec.Mapper.INCREMENTAL,
                                                  render_type=pano_rec.PanoRenderType.PERSPECTIVE_OVERLAPPING,
                                                  random_seed=params.random_seed, use_gpu=False,
                                                  show_progress=False)
    recs = pano_rec.reconstruct(image_dir, out, opts)
    return recs, pycolmap


def _poses_from_native(rec, names: list[str]) -> dict[str, np.ndarray]:
    out = {}
    for img in rec.images.values():
        if img.has_pose:
            out[img.name] = np.linalg.inv(_m44(img.cam_from_world().matrix()))
    return out


def _poses_from_rig(rec) -> dict[str, np.ndarray]:
    """Panorama poses from a rig reconstruction: the rig frame is the panorama's camera."""
    out = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        pano_name = img.name.split("/", 1)[-1]
        if pano_name in out:
            continue
        frame = rec.frame(img.frame_id)
        out[pano_name] = np.linalg.inv(_m44(frame.rig_from_world.matrix()))
    return out


def _m44(m34) -> np.ndarray:
    T = np.eye(4)
    T[:3, :4] = np.asarray(m34)
    return T


def _frame_names(rec) -> set[str]:
    """The frames (file names) a pycolmap model registered (a rig model registers several views per frame)."""
    return {im.name.split("/", 1)[-1] for im in rec.images.values() if im.has_pose}


def judge(names: list[str], registered: list[str], observers: list[list[str]], models: list[set[str]],
          params: ReconstructParams, seen: collections.Counter | None = None
          ) -> tuple[list[str], dict[str, str], str | None]:
    """Quality gates on a reconstruction: (frames kept, {weak frame: reason}, refusal or None).

    Judged by what a degenerate reconstruction lacks: enough 3-D points, enough points seen from each frame,
    and one connected walk (a second model holding a good share of the frames means the walk broke, or the
    frames show two unrelated places; a long run of frames inside the walk that see too little means its two
    parts are joined through almost nothing)."""
    seen = seen if seen is not None else collections.Counter(n for obs in observers for n in obs)
    weak = {n: f"sees only {seen[n]} 3-D points (< {params.min_frame_points})" for n in registered
            if seen[n] < params.min_frame_points}
    kept = [n for n in registered if n not in weak]
    others = sorted((m for m in models if not m & set(registered)), key=len, reverse=True)
    if others and len(others[0]) >= max(2, params.max_second_model_share * len(names)):
        sizes = ", ".join(str(len(m)) for m in [set(registered), *others[:3]])
        return kept, weak, (f"the frames form {1 + len(others)} separate reconstructions ({sizes} frames): the walk "
                            f"does not connect (frames of unrelated places, or a gap with no overlap between "
                            f"{', '.join(sorted(others[0])[:3])}... and the rest)")
    gap = _longest_inner_gap(names, set(kept))
    if gap is not None and len(gap) > params.max_gap_frames:
        return kept, weak, (f"{len(gap)} consecutive frames inside the walk ({gap[0]} to {gap[-1]}) are not registered "
                            f"or see fewer than {params.min_frame_points} 3-D points: the walk is not connected "
                            f"through them, so its shape is unknown (too little texture there: plain walls? Walk "
                            f"closer to doors, signs and fixtures, or add frames)")
    if len(observers) < params.min_points:
        return kept, weak, (f"only {len(observers)} 3-D points for {len(registered)} registered frames "
                            f"(< {params.min_points}): a reconstruction this sparse cannot be trusted (too little "
                            f"texture: plain walls?)")
    if len(kept) < 2:
        return kept, weak, f"only {len(kept)} of {len(names)} frames see enough of the scene ({params.min_frame_points}+ points)"
    return kept, weak, None


def _longest_inner_gap(names: list[str], kept: set[str]) -> list[str] | None:
    """The longest run of frames not kept with kept frames on both sides (a run at the walk's start or end only
    shortens the walk), or None."""
    at = [i for i, n in enumerate(names) if n in kept]
    gaps = [(b - a, a) for a, b in zip(at, at[1:]) if b - a > 1]   # (gap + 1, index of the kept frame before it)
    if not gaps:
        return None
    width, a = max(gaps, key=lambda g: (g[0], -g[1]))                 # the longest; the first of equals
    return names[a + 1:a + width]


def _points(rec) -> tuple:
    ids = list(rec.points3D.keys())
    xyz = np.array([rec.points3D[i].xyz for i in ids], np.float64).reshape(-1, 3)
    rgb = np.array([rec.points3D[i].color for i in ids], np.uint8).reshape(-1, 3)
    tl = np.array([rec.points3D[i].track.length() for i in ids], np.uint32)
    observers = []
    for i in ids:
        names = sorted({rec.images[el.image_id].name.split("/", 1)[-1] for el in rec.points3D[i].track.elements})
        observers.append(names)
    err = float(rec.compute_mean_reprojection_error()) if ids else 0.0
    return xyz, rgb, tl, observers, err


# Each camera's own floor: the points this far (metres, horizontally) around it whose drop below it is 0.8-1.2 times
# its height above the floor plane. A long walk bends a little (case-two-plain-floor, a 52 x 32 m loop on plain
# walls: camera heights above the one plane 1.70-1.94 m for 1.75), so the plane's median height misjudged the scale
# by 1.9 %; the local floors by 0.2 %. The walls beside a camera run through the same band, spread evenly, so the
# floor is the band's sharp peak, not its median.
LOCAL_FLOOR_RADIUS_M = 2.0
LOCAL_FLOOR_MIN_POINTS = 20
_BAND, _BIN, _HALF = (0.8, 1.2), 0.01, 0.02     # drop band, histogram bin and the peak's half-width, x the height


def local_floor_heights(centres: np.ndarray, xyz: np.ndarray, up: np.ndarray, heights: np.ndarray,
                        radius: float) -> np.ndarray:
    """Per camera, its height above the floor around it: the median drop, along `up`, to the points within
    `radius` (horizontally) at the densest drop of the band 0.8-1.2 x the camera's height above the floor plane
    (`heights`). NaN where that peak holds fewer than LOCAL_FLOOR_MIN_POINTS points or is not sharp (under three
    times its width's share of the band: walls and furniture, no floor)."""
    up = up / np.linalg.norm(up)
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    flat = cKDTree(np.c_[xyz @ a, xyz @ b])
    z = xyz @ up
    edges = np.arange(_BAND[0], _BAND[1] + _BIN / 2, _BIN)
    share = 2 * _HALF / (_BAND[1] - _BAND[0])
    out = np.full(len(centres), np.nan)
    for i, (c, h) in enumerate(zip(centres, heights)):
        if not h > 0:
            continue
        rel = (c @ up - z[flat.query_ball_point([c @ a, c @ b], radius)]) / h
        rel = rel[(rel > _BAND[0]) & (rel < _BAND[1])]
        if len(rel) < LOCAL_FLOOR_MIN_POINTS:
            continue
        k = int(np.argmax(np.convolve(np.histogram(rel, edges)[0], [1, 2, 1], "same")))
        peak = 0.5 * (edges[k] + edges[k + 1])
        near = rel[np.abs(rel - peak) <= _HALF]
        if len(near) >= LOCAL_FLOOR_MIN_POINTS and len(near) >= 3 * share * len(rel):
            out[i] = float(np.median(near)) * h
    return out


def gravity_and_scale(centres: np.ndarray, down_axes: np.ndarray, xyz: np.ndarray, camera_height_m: float):
    """Similarity (as 4x4) into the gravity-aligned metric frame, and its diagnostics."""
    import open3d as o3d

    up = -down_axes.mean(axis=0)
    up /= np.linalg.norm(up)
    info = {"up_source": "camera axes"}
    floor_normal, floor_d = None, None
    if len(xyz) > 50:
        # candidate floor points: the lowest band of heights along the rough up direction;
        # walls also run through it, so planes are peeled off until a horizontal one appears
        h = (xyz - centres.mean(0)) @ up
        lo, hi = np.percentile(h, [2, 98])
        cand = xyz[h < min(lo + 0.15 * (hi - lo), -1e-6)]
        o3d.utility.random.seed(0)   # RANSAC samples at random: seeded, the same frames give the same floor
        for _ in range(4):
            if len(cand) < 30:
                break
            pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cand))
            plane, inl = pcd.segment_plane(distance_threshold=0.005 * (hi - lo) + 1e-9, ransac_n=3,
                                           num_iterations=2000, probability=0.9999)
            n = np.asarray(plane[:3], np.float64)
            norm = np.linalg.norm(n)
            n, d = n / norm, plane[3] / norm
            if abs(n @ up) > 0.95 and len(inl) > 20:
                if n @ up < 0:
                    n, d = -n, -d
                floor_normal, floor_d = n, d
                up = n
                info.update(up_source="floor plane", floor_inliers=int(len(inl)))
                break
            cand = np.delete(cand, inl, axis=0)
    if floor_normal is not None:
        heights = centres @ floor_normal + floor_d
    else:
        heights = None
    R_up = _rotation_to(up, np.array([0.0, 0.0, 1.0]))
    scale = 1.0
    if heights is not None and np.median(heights) > 0:
        h0 = float(np.median(heights))
        scale = camera_height_m / h0
        info["height_cv"] = float(np.std(heights) / np.mean(heights))
        local = local_floor_heights(centres, xyz, up, heights, LOCAL_FLOOR_RADIUS_M * h0 / camera_height_m)
        ok = np.isfinite(local)
        info["local_heights"] = local   # (taken out by to_metric_frame, which judges their drift)
        if ok.sum() >= max(3, 0.3 * len(centres)):
            info.update(scale_source=f"the floor under {int(ok.sum())} of {len(centres)} cameras",
                        local_height_cv=float(np.std(local[ok]) / np.mean(local[ok])), global_scale=scale)
            scale = camera_height_m / float(np.median(local[ok]))
        else:
            info["scale_source"] = "the floor plane"
    else:
        info["scale_source"] = "none (no floor plane): unit scale"
    T = np.eye(4)
    T[:3, :3] = scale * R_up
    if floor_normal is not None:
        # floor to z = 0
        T[:3, 3] = [0, 0, scale * floor_d]
    c0 = (T[:3, :3] @ centres[0]) + T[:3, 3]
    T[:2, 3] -= c0[:2]
    info["metric_scale"] = scale
    return T, info


HEIGHT_DRIFT_WINDOW = 15


def height_drift(local: np.ndarray, names: list[str], scale: float) -> dict | None:
    """How the camera's height above the floor around it (`local`, model units, walk order) moves along the walk:
    its median over HEIGHT_DRIFT_WINDOW frames at a time (windows holding at least 5 heights), the lowest and the
    highest, in metres (x `scale`), where they are, and their range as a share of the median. None when the walk
    is too short or too few frames see a floor."""
    w = HEIGHT_DRIFT_WINDOW
    meds = [(float(np.nanmedian(local[i:i + w])), i) for i in range(0, len(local) - w + 1)
            if np.isfinite(local[i:i + w]).sum() >= 5]
    if len(meds) < 2:
        return None
    (lo, i), (hi, j) = min(meds), max(meds)
    return {"drift": (hi - lo) / float(np.nanmedian(local)), "low_m": lo * scale, "high_m": hi * scale,
            "low_at": names[i + w // 2], "high_at": names[j + w // 2]}


def _rotation_to(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction a onto direction b (scipy; a half turn when they are opposite)."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    return Rotation.align_vectors(b[None], a[None])[0].as_matrix()


def _heading_align(T: np.ndarray, R0_world: np.ndarray) -> np.ndarray:
    """Rotate about z so the first camera's forward axis projects onto +x."""
    fwd = T[:3, :3] @ R0_world[:, 2]
    ang = np.arctan2(fwd[1], fwd[0])
    c, s = np.cos(-ang), np.sin(-ang)
    Rz = np.eye(4)
    Rz[:2, :2] = [[c, -s], [s, c]]
    return Rz @ T


def to_metric_frame(poses: dict[str, np.ndarray], order: list[str], xyz: np.ndarray, camera_height_m: float):
    """Poses and points moved into the gravity-aligned metric frame (see module docstring).

    `order` gives the registered frames in walk order: the first one fixes the heading."""
    centres = np.array([poses[n][:3, 3] for n in order])
    downs = np.array([poses[n][:3, 1] for n in order])
    T, info = gravity_and_scale(centres, downs, xyz, camera_height_m)
    local = info.pop("local_heights", None)
    drift = height_drift(local, order, info["metric_scale"]) if local is not None else None
    if drift is not None:
        info.update({f"height_{k}": (round(v, 4) if isinstance(v, float) else v) for k, v in drift.items()})
    T = _heading_align(T, poses[order[0]][:3, :3])
    R = T[:3, :3] / info["metric_scale"]
    moved = {}
    for n in order:
        W = np.eye(4)
        W[:3, :3] = R @ poses[n][:3, :3]
        W[:3, 3] = T[:3, :3] @ poses[n][:3, 3] + T[:3, 3]
        moved[n] = W
    xyz_m = xyz @ T[:3, :3].T + T[:3, 3] if len(xyz) else xyz
    return moved, xyz_m, info


def _prepare(frames_dir: pathlib.Path, work: pathlib.Path, params: ReconstructParams,
             frame_paths: list[pathlib.Path] | None):
    """A survey's frames checked and linked into `work`/images, and its cache stamps reset when its inputs or
    settings changed. Returns (every frame, the usable ones, the skipped ones with why, the frame size, the usable
    frames' names, the image folder)."""
    work.mkdir(parents=True, exist_ok=True)
    paths = frame_paths or sorted(p for p in frames_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    check_settings(params)
    good, bad, size = check_frames(paths)
    for name, why in bad:
        log.warning("skipping frame %s: %s", name, why)
    if len(good) < 2:
        raise ReconstructionError(f"{frames_dir}: only {len(good)} usable frame(s) of {len(paths)}; "
                                  f"need at least 2 ({'; '.join(f'{n}: {w}' for n, w in bad[:5])})")
    digest = _digest(good, params)
    stamp = work / "inputs.digest"
    if not stamp.exists() or stamp.read_text() != digest:
        for f in ("extracted.stamp", "matched.stamp", "mapped.stamp"):
            (work / f).unlink(missing_ok=True)
        stamp.write_text(digest)
    image_dir = work / "images"
    if image_dir.exists():
        shutil.rmtree(image_dir)
    image_dir.mkdir()
    for p in good:
        os.symlink(p.resolve(), image_dir / p.name)
    return paths, good, bad, size, [p.name for p in good], image_dir


def _require_poses_mapping(params: ReconstructParams) -> None:
    """A first mapping travels between tasks as poses alone (`parts.pack_models`): only one that keeps no points."""
    if _mapping_kind(params) != "poses":
        raise ReconstructionError("a survey's mapping is shared out only for a first mapping of poses alone (the "
                                  "global mapper with points_after_mapping): map it in one task "
                                  "(stage.reconstruct.revisit_pairs_per_part=0)")


def first_mapping(frames_dir: str | pathlib.Path, work_dir: str | pathlib.Path,
                  params: ReconstructParams = ReconstructParams(), progress=lambda r: None,
                  frame_paths: list[pathlib.Path] | None = None,
                  parts: tuple[dict[str, bytes], list[bytes]] | None = None
                  ) -> tuple[bytes, list[tuple[str, str]], dict]:
    """A survey's first mapping, as `reconstruct` maps it before its revisit pass (from `parts` as there), and the
    revisit pairs it calls for (`choose_revisits`): the work of a survey's "mapping" task, whose pairs "matches"
    tasks then match, so that the revisit pass's matching too is shared out among the workers (#17). Returns (its
    models, `parts.pack_models`; the revisit pairs; frames registered and the timings). Only for a first mapping
    that keeps no points of its own (the default: the global mapper with `points_after_mapping`): the models travel
    as poses."""
    from .parts import pack_models

    _require_poses_mapping(params)
    frames_dir, work = pathlib.Path(frames_dir), pathlib.Path(work_dir)
    _, good, _, size, names, image_dir = _prepare(frames_dir, work, params, frame_paths)
    recs, timings = _run_native(image_dir, work, names, size, params, progress, parts)
    t0 = time.perf_counter()
    pairs = choose_revisits(work, names, recs, params)
    timings["choose_seconds"] = time.perf_counter() - t0
    registered = max((r.num_reg_images() for r in recs.values()), default=0)
    return pack_models(recs), pairs, {"frames_registered": registered, "frames_usable": len(good),
                                      **{k: round(v, 3) for k, v in timings.items()}}


def reconstruct(frames_dir: str | pathlib.Path, work_dir: str | pathlib.Path,
                camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M,
                params: ReconstructParams = ReconstructParams(), progress=lambda r: None,
                frame_paths: list[pathlib.Path] | None = None,
                parts: tuple[dict[str, bytes], list[bytes]] | None = None, first: bytes | None = None,
                revisits: tuple[list[tuple[str, str]], list[bytes]] | None = None) -> Result:
    """`parts`: (features by frame name, match parts) computed by the per-frame tasks (`parts.extract`,
    `parts.match`); the database is assembled from them instead of extracting and matching here. `first`: the
    survey's first mapping (`first_mapping`'s models), used instead of mapping here; `revisits`: with it, the
    revisit pairs it chose and their match parts, for the revisit pass instead of choosing and matching them here."""
    frames_dir = pathlib.Path(frames_dir)
    work = pathlib.Path(work_dir)
    paths, good, bad, size, names, image_dir = _prepare(frames_dir, work, params, frame_paths)
    t_all = time.perf_counter()
    if first is not None:
        from .parts import unpack_models
        _require_poses_mapping(params)
        unpack_models(first, work / "sparse")
        (work / "mapped.stamp").write_text(_mapping_stamp(params))
    recs, timings = _run_native(image_dir, work, names, size, params, progress, parts)
    recs, revisit_stats, source = _revisit(work, image_dir, names, recs, params, timings,
                                           revisits if first is not None else None)
    mode = f"equirectangular-{params.mapper}"
    rig_recs: dict = {}
    best = max(recs.values(), key=lambda r: r.num_reg_images()) if recs else None
    if best is not None and source is not None:   # (None: the revisit pass's loop closure made its points)
        t0 = time.perf_counter()
        best = _add_points(best, params, *source)
        timings["points_seconds"] = time.perf_counter() - t0
    poses = _poses_from_native(best, names) if best is not None else {}
    if len(poses) < params.min_registered_ratio * len(good) and params.rig_fallback:
        log.warning("only %d/%d frames registered natively; trying the perspective-rig fallback",
                    len(poses), len(good))
        t0 = time.perf_counter()
        rig_recs, _ = _rig_fallback(image_dir, work, params)
        timings["rig_seconds"] = time.perf_counter() - t0
        rbest = max(rig_recs.values(), key=lambda r: r.num_reg_frames()) if rig_recs else None
        rposes = _poses_from_rig(rbest) if rbest is not None else {}
        if len(rposes) > len(poses):
            best, poses, mode = rbest, rposes, "rig-incremental"
    if len(poses) < 2:
        raise ReconstructionError(f"{frames_dir}: SfM registered {len(poses)} of {len(good)} frames "
                                  "(too little texture or overlap between consecutive frames)")
    progress(0.9)
    xyz, rgb, tl, observers, err = _points(best)
    models = [_frame_names(r) for r in (rig_recs if mode == "rig-incremental" else recs).values()]
    seen = collections.Counter(n for obs in observers for n in obs)  # 3-D points each frame observes
    kept, weak, refusal = judge(names, [n for n in names if n in poses], observers, models, params, seen)
    for n, why in weak.items():
        log.warning("dropping frame %s: %s", n, why)
    if refusal:
        raise ReconstructionError(f"{frames_dir}: reconstruction refused: {refusal}")
    poses = {n: poses[n] for n in kept}
    moved, xyz_m, info = to_metric_frame(poses, [n for n in names if n in poses], xyz, camera_height_m)
    if params.require_floor and info["up_source"] != "floor plane":
        raise ReconstructionError(
            f"{frames_dir}: reconstruction refused: no floor plane was found under the cameras among the "
            f"{len(xyz)} 3-D points of {len(poses)} registered frames, so the survey has neither a metric scale (the "
            f"camera's height above the floor) nor a known up direction, and a reconstruction this short of floor is "
            f"often one whose shape is wrong (too little texture: plain walls and a plain floor?). Walk closer to "
            f"doors, signs and fixtures, or put a patterned mat or tape on the floor along the walk; "
            f"`--set stage.reconstruct.require_floor=false` accepts it at the model's own unit scale")
    if 0 < params.max_height_drift < info.get("height_drift", 0.0):
        raise ReconstructionError(
            f"{frames_dir}: reconstruction refused: the camera stands {info['height_low_m']:.2f} m above the floor "
            f"around {info['height_low_at']} and {info['height_high_m']:.2f} m around {info['height_high_at']} "
            f"({info['height_drift']:.0%} apart, more than {params.max_height_drift:.0%}), though it was carried at "
            f"one height: the reconstruction's scale drifts along the walk, so its shape is wrong (a loop not "
            f"closed, or walls too bare to hold it). Walk the loop's start again at the end, or add frames near "
            f"doors, signs and fixtures; `--set stage.reconstruct.max_height_drift=0` accepts it as it is")
    out_frames = [FrameResult(p.name, True, moved[p.name]) if p.name in moved
                  else FrameResult(p.name, False, np.eye(4)) for p in paths]
    stats = {"frames_total": len(paths), "frames_usable": len(good), "frames_registered": len(poses),
             "frame_points": {n: int(seen[n]) for n in names}, "weak_frames": weak,
             "skipped": [{"name": n, "reason": w} for n, w in bad], "points": int(len(xyz)),
             "mean_reprojection_error_px": err, "mode": mode, "first_octave_frames": _octave_counts(work, names),
             **revisit_stats,
             **{k: round(v, 3) for k, v in timings.items()},
             "total_seconds": round(time.perf_counter() - t_all, 3), **info}
    progress(1.0)
    return Result(out_frames, xyz_m, rgb, tl, observers, stats)


def write_outputs(res: Result, out_dir: str | pathlib.Path) -> None:
    """poses.json (benchmark-world format + "registered") and points.ply."""
    import open3d as o3d

    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    doc = {"frames": [{"name": f.name, "registered": f.registered,
                       "world_from_camera": np.round(f.world_from_camera, 9).tolist()} for f in res.frames],
           "stats": res.stats}
    (out / "poses.json").write_text(json.dumps(doc, indent=1))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(res.xyz))
    pcd.colors = o3d.utility.Vector3dVector(res.rgb.astype(np.float64) / 255.0)
    o3d.io.write_point_cloud(str(out / "points.ply"), pcd, write_ascii=False)


def import_colmap_model(model_dir: str | pathlib.Path, camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M) -> Result:
    """An existing COLMAP reconstruction (text or binary model folder), gravity-aligned and scaled."""
    import pycolmap

    d = pathlib.Path(model_dir)
    if not d.is_dir():
        raise ReconstructionError(f"{d}: not a COLMAP model folder")
    try:
        rec = pycolmap.Reconstruction(str(d))
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError on bad folders
        raise ReconstructionError(f"{d}: not a readable COLMAP model ({exc})") from None
    poses = _poses_from_native(rec, [])
    if len(poses) < 2:
        raise ReconstructionError(f"{d}: model has {len(poses)} registered images")
    xyz, rgb, tl, observers, err = _points(rec)
    names = sorted(poses)
    moved, xyz_m, info = to_metric_frame(poses, names, xyz, camera_height_m)
    return Result([FrameResult(n, True, moved[n]) for n in names], xyz_m, rgb, tl, observers,
                  {"frames_registered": len(names), "points": len(xyz), "mode": "import",
                   "mean_reprojection_error_px": err, **info})
