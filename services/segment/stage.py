"""Segment: an Ultralytics YOLOv8/YOLO11-seg ONNX export run on onnxruntime, decoded as Ultralytics does.

Decoder (DESIGN §3.3, checked against ultralytics 8.4 `SegmentationPredictor`):
letterbox to the model size (grey 114, centred); `output0 [1, 4+nc+32, N]` holds
decoded boxes (cx, cy, w, h in input pixels), sigmoided class scores and 32 mask
coefficients; candidates above the score threshold take their best class;
class-aware NMS (IoU 0.7, boxes offset by class x 7680 as Ultralytics does);
at most 300 detections; mask logits = coefficients · prototypes (`output1`),
upsampled bilinearly to the input size, thresholded at 0, cropped to the box;
detections whose mask is empty are dropped. Boxes and masks are mapped back
from the letterbox to the face.

Then firebim's own steps: the model's class names (metadata `names`) are mapped
to the 15 Fire-ART ids by name; per-class score thresholds; person suppression
(the masks of a `person` class — from this model or a second one — removed from
every asset mask, Fig. 10); a nadir cone where the surveyor stands is cleared.
"""
from __future__ import annotations

import ast
import dataclasses
import functools
import hashlib
import logging
import math
import pathlib

import cv2
import numpy as np
import onnxruntime as ort

from firebim import resources
from firebim.runtime import panorama as pano
from firebim.runtime.classes import CLASS_NAMES, PERSON, normalise

from .verify import Verifier, VerifierError, combine

log = logging.getLogger(__name__)
MAX_WH = 7680


class ModelError(ValueError):
    """A model that cannot be used; the message says what is wrong with it."""


@dataclasses.dataclass
class SegmentParams:
    # Default score threshold (Ultralytics' predict default 0.25).
    score_threshold: float = 0.25
    # Per-class overrides {class id: threshold}.
    class_thresholds: dict = dataclasses.field(default_factory=dict)
    # NMS IoU threshold.
    iou_threshold: float = 0.7
    max_detections: int = 300
    # Remove asset pixels covered by a person mask (Fig. 10).
    person_suppression: bool = True
    # Score threshold of person masks.
    person_threshold: float = 0.25
    # Clear faces within this angle of the nadir (surveyor); 0 disables.
    nadir_cone_deg: float = 30.0
    # onnxruntime threads and graph optimisation ("all", "extended", "basic", "none").
    intra_op_threads: int = 2
    graph_optimization: str = "all"
    # A second-stage verifier (firebim.segment.verify): a patch classifier that re-judges each asset
    # detection's score (and class, with relabelling); "auto": the bundled one when the model is the bundled
    # model (the detector it is calibrated with), else none; "": none; or a path. With one, the detector proposes
    # down to `verifier_candidates` and the asset threshold is the verifier's calibrated one
    # (`verifier_threshold` < 0) instead of score_threshold; weight and relabelling likewise (negative /
    # "auto": the verifier's own).
    verifier: str = "auto"
    verifier_candidates: float = 0.05
    verifier_threshold: float = -1.0
    verifier_weight: float = -1.0
    verifier_relabel: str = "auto"
    # Drop a detection that is the union of two or more detections of its class (one box around a pair of
    # extinguishers side by side, next to the two boxes of its parts): left in, it joins the pair into one
    # instance and the pipeline finds one asset between them. A part lies at least `union_part_inside` inside
    # it, the parts overlap each other by at most `union_part_overlap` of the smaller; 0 disables.
    union_part_inside: float = 0.7
    union_part_overlap: float = 0.2


@dataclasses.dataclass
class Detection:
    class_name: str          # Fire-ART id, or "person"
    score: float
    box: np.ndarray          # x0, y0, x1, y1 in face pixels
    mask: np.ndarray         # (h, w) bool in face pixels


@dataclasses.dataclass
class FaceResult:
    label_map: np.ndarray     # (h, w) uint8: 0 background, 1 + class index
    instance_map: np.ndarray  # (h, w) uint16: 0 none, k = detections[k-1]
    detections: list[Detection]   # asset detections in the label map (after suppression)
    raw: list[Detection]          # every decoded detection, persons included
    suppressed_px: int


_OPT = {"all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL, "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC, "none": ort.GraphOptimizationLevel.ORT_DISABLE_ALL}


def letterbox(img: np.ndarray, size: int) -> tuple[np.ndarray, float, tuple[int, int]]:
    """Ultralytics LetterBox(auto=False, center=True): resize keeping aspect, pad with 114."""
    h, w = img.shape[:2]
    r = min(size / h, size / w)
    nw, nh = int(round(w * r)), int(round(h * r))
    if (nw, nh) != (w, h):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_LINEAR)
    dw, dh = (size - nw) / 2, (size - nh) / 2
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    out = cv2.copyMakeBorder(img, top, bottom, left, right, cv2.BORDER_CONSTANT, value=(114, 114, 114))
    return out, r, (left, top)


def nms(boxes: np.ndarray, scores: np.ndarray, iou: float) -> np.ndarray:
    """Greedy NMS (torchvision semantics: IoU without the +1, highest score first)."""
    order = np.argsort(-scores, kind="stable")
    x1, y1, x2, y2 = boxes.T
    area = (x2 - x1).clip(0) * (y2 - y1).clip(0)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(x1[i], x1[rest])
        yy1 = np.maximum(y1[i], y1[rest])
        xx2 = np.minimum(x2[i], x2[rest])
        yy2 = np.minimum(y2[i], y2[rest])
        inter = (xx2 - xx1).clip(0) * (yy2 - yy1).clip(0)
        ov = inter / (area[i] + area[rest] - inter + 1e-12)
        order = rest[ov <= iou]
    return np.array(keep, np.int64)


def _sha256_of(path: pathlib.Path) -> str:
    try:
        st = path.stat()
    except OSError:
        return ""
    return _sha256_cached(str(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=8)
def _sha256_cached(path: str, mtime_ns: int, size: int) -> str:
    return hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()


class SegmentModel:
    """An ONNX instance-segmentation model, validated at load."""

    def __init__(self, path: str, params: SegmentParams = SegmentParams()):
        self.path = path
        self.params = params
        try:
            self.sha256 = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()
        except OSError as exc:
            raise ModelError(f"{path}: cannot read the model: {exc.strerror}") from None
        so = ort.SessionOptions()
        so.intra_op_num_threads = params.intra_op_threads
        so.inter_op_num_threads = 1
        if params.graph_optimization not in _OPT:
            raise ModelError(f"graph_optimization {params.graph_optimization!r}: one of {', '.join(_OPT)}")
        so.graph_optimization_level = _OPT[params.graph_optimization]
        try:
            self.session = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for unreadable files
            raise ModelError(f"{path}: not a loadable ONNX model ({exc})") from None
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if len(ins) != 1 or len(ins[0].shape) != 4 or ins[0].shape[1] != 3:
            raise ModelError(f"{path}: expected one input [1, 3, S, S] (images), got "
                             f"{[(i.name, i.shape) for i in ins]}")
        if len(outs) != 2 or len(outs[0].shape) != 3 or len(outs[1].shape) != 4:
            raise ModelError(f"{path}: expected outputs output0 [1, 4+nc+32, N] and output1 [1, 32, S/4, S/4] "
                             f"(a YOLO-seg export), got {[(o.name, o.shape) for o in outs]}")
        meta = self.session.get_modelmeta().custom_metadata_map
        if "names" not in meta:
            raise ModelError(f"{path}: no class names in the model metadata ('names'); export with Ultralytics")
        try:
            names = ast.literal_eval(meta["names"])
        except (ValueError, SyntaxError):
            raise ModelError(f"{path}: metadata 'names' is not a dict literal: {meta['names'][:80]!r}") from None
        if isinstance(names, (list, tuple)):  # some exporters write the names as a list, in class order
            names = dict(enumerate(names))
        if not isinstance(names, dict) or not all(isinstance(k, int) for k in names):
            raise ModelError(f"{path}: metadata 'names' must map class ids to names, got {meta['names'][:80]!r}")
        self.names = {int(k): str(v) for k, v in names.items()}
        self.nc = len(self.names)
        self.nm = outs[1].shape[1]
        ch = outs[0].shape[1]
        if isinstance(ch, int) and ch != 4 + self.nc + self.nm:
            raise ModelError(f"{path}: output0 has {ch} channels but 4 + {self.nc} classes + {self.nm} mask "
                             f"coefficients = {4 + self.nc + self.nm}")
        size = ins[0].shape[2]
        if not isinstance(size, int):
            size = int(ast.literal_eval(meta.get("imgsz", "[640, 640]"))[0])
        self.size = size
        self.input_name = ins[0].name
        # model class index -> our label (1 + Fire-ART index), -1 = person, 0 = not ours
        self.label_of = np.zeros(self.nc, np.int64)
        unknown = []
        for i, n in self.names.items():
            key = normalise(n)
            if key in CLASS_NAMES:
                self.label_of[i] = CLASS_NAMES.index(key) + 1
            elif key == PERSON:
                self.label_of[i] = -1
            else:
                unknown.append(n)
        if unknown:
            log.warning("%s: classes not among the 15 Fire-ART ids are ignored: %s", path, ", ".join(unknown))
        if not (self.label_of > 0).any() and not (self.label_of < 0).any():
            raise ModelError(f"{path}: none of its classes ({', '.join(self.names.values())}) is a Fire-ART id or person")
        self.verifier = None
        if params.verifier_relabel not in ("auto", "yes", "no"):
            raise ModelError(f"verifier_relabel {params.verifier_relabel!r}: one of auto, yes, no")
        if params.verifier == "auto":
            self.verifier = self._bundled_verifier()
        elif params.verifier:
            try:
                self.verifier = Verifier(params.verifier, threads=params.intra_op_threads)
            except VerifierError as exc:
                raise ModelError(str(exc)) from None
        if self.verifier is not None:
            d = self.verifier.defaults
            self.verify_weight = params.verifier_weight if params.verifier_weight >= 0 else float(d.get("weight", 0.5))
            self.verify_relabel = (params.verifier_relabel == "yes" if params.verifier_relabel != "auto"
                                   else bool(d.get("relabel", False)))
            self.verify_threshold = (params.verifier_threshold if params.verifier_threshold >= 0
                                     else float(d.get("threshold", params.score_threshold)))

    def _bundled_verifier(self) -> Verifier | None:
        """The bundled verifier, when this model is the bundled model: its weight and threshold are tuned to that
        detector's scores, not to a user's model (stage.segment.verifier names one explicitly for those). The
        training campaign replaces the bundled model only if it is no worse with this verifier
        (tools/promote_check.py)."""
        path = resources.default_verifier()
        if not path.is_file() or self.sha256 != _sha256_of(resources.default_model()):
            return None
        try:
            return Verifier(path, threads=self.params.intra_op_threads)
        except VerifierError as exc:
            log.warning("the bundled verifier cannot be used (%s); detections are not re-judged", exc)
            return None

    def run_raw(self, blob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        out0, out1 = self.session.run(None, {self.input_name: blob})
        return out0, out1

    def preprocess(self, face_bgr: np.ndarray):
        img, r, pad = letterbox(face_bgr, self.size)
        blob = np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1)[None], np.float32) / 255.0
        return blob, r, pad

    def decode(self, out0: np.ndarray, out1: np.ndarray, face_shape, r: float, pad, conf: float | None = None):
        p = self.params
        conf = p.score_threshold if conf is None else conf
        if p.class_thresholds:
            conf = min([conf, p.person_threshold] + [float(v) for v in p.class_thresholds.values()])
        pred = out0[0].T  # (N, 4 + nc + nm)
        scores_all = pred[:, 4:4 + self.nc]
        cls = scores_all.argmax(1)
        score = scores_all[np.arange(len(pred)), cls]
        sel = score > conf
        pred, cls, score = pred[sel], cls[sel], score[sel]
        if not len(pred):
            return []
        xywh = pred[:, :4]
        boxes = np.concatenate([xywh[:, :2] - xywh[:, 2:] / 2, xywh[:, :2] + xywh[:, 2:] / 2], 1)
        order = np.argsort(-score, kind="stable")[:30000]
        boxes, cls, score, coef = boxes[order], cls[order], score[order], pred[order, 4 + self.nc:]
        keep = nms(boxes + (cls * MAX_WH)[:, None], score, p.iou_threshold)[:p.max_detections]
        boxes, cls, score, coef = boxes[keep], cls[keep], score[keep], coef[keep]
        protos = out1[0]
        nm, mh, mw = protos.shape
        logits = (coef @ protos.reshape(nm, -1)).reshape(-1, mh, mw)
        S = self.size
        dets = []
        h, w = face_shape[:2]
        left, top = pad
        nh, nw = int(round(h * r)), int(round(w * r))
        scale = S // mh
        for k in range(len(keep)):
            x1, y1, x2, y2 = boxes[k]
            # Upsample only the box's window of the prototypes (with a 2-cell margin, so the bilinear
            # weights inside the box equal those of upsampling the whole map, as Ultralytics does).
            gx0 = int(np.clip(np.floor(x1 / scale) - 2, 0, mw))
            gy0 = int(np.clip(np.floor(y1 / scale) - 2, 0, mh))
            gx1 = int(np.clip(np.ceil(x2 / scale) + 2, 0, mw))
            gy1 = int(np.clip(np.ceil(y2 / scale) + 2, 0, mh))
            m = np.zeros((S, S), bool)
            # pixels with x1 <= col < x2 and y1 <= row < y2 (Ultralytics' crop_mask)
            cx0, cx1 = int(np.clip(np.ceil(x1), 0, S)), int(np.clip(np.ceil(x2), 0, S))
            cy0, cy1 = int(np.clip(np.ceil(y1), 0, S)), int(np.clip(np.ceil(y2), 0, S))
            if gx1 > gx0 and gy1 > gy0 and cx1 > cx0 and cy1 > cy0:
                win = logits[k][gy0:gy1, gx0:gx1]
                up = cv2.resize(win, ((gx1 - gx0) * scale, (gy1 - gy0) * scale), interpolation=cv2.INTER_LINEAR)
                ox, oy = gx0 * scale, gy0 * scale
                m[cy0:cy1, cx0:cx1] = up[cy0 - oy:cy1 - oy, cx0 - ox:cx1 - ox] > 0
            if not m.any():
                continue
            m = m[top:top + nh, left:left + nw]
            if (nh, nw) != (h, w):
                m = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
            b = (boxes[k] - [left, top, left, top]) / r
            b = np.clip(b, 0, [w, h, w, h])
            dets.append((int(cls[k]), float(score[k]), b, m))
        return dets

    def detect(self, face_bgr: np.ndarray, conf: float | None = None) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
        """Decoded detections (model class, score, box xyxy, mask) in face pixels, scoring above `conf`
        (default score_threshold)."""
        blob, r, pad = self.preprocess(face_bgr)
        out0, out1 = self.run_raw(blob)
        return self.decode(out0, out1, face_bgr.shape, r, pad, conf)


@functools.lru_cache(maxsize=64)
def nadir_cone_mask(res_px: int, fov_deg: float, pitch_deg: float, yaw_deg: float, cone_deg: float) -> np.ndarray:
    """True where a face pixel looks within `cone_deg` of straight down (pano +y)."""
    if cone_deg <= 0:
        return np.zeros((res_px, res_px), bool)
    d = pano.face_rays(res_px, fov_deg) @ pano.face_rotation(pitch_deg, yaw_deg).T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d[..., 1] > math.cos(math.radians(cone_deg))


def judged(model: SegmentModel, face_bgr: np.ndarray) -> tuple[list[tuple[str, float, np.ndarray, np.ndarray]], float]:
    """The model's detections of one face as (Fire-ART class or "person", score, box, mask), re-judged by the
    model's verifier when it has one, and the score an asset needs (unless a per-class threshold says otherwise):
    score_threshold, or with a verifier its calibrated threshold."""
    p = model.params
    verifier = getattr(model, "verifier", None)
    raw = model.detect(face_bgr) if verifier is None else model.detect(face_bgr, min(p.score_threshold,
                                                                                    p.verifier_candidates))
    named = [(CLASS_NAMES[model.label_of[c] - 1] if model.label_of[c] > 0 else PERSON, s, b, m)
             for c, s, b, m in raw if model.label_of[c] != 0]
    if verifier is None:
        return named, p.score_threshold
    idx = [i for i, d in enumerate(named) if d[0] != PERSON]
    probs = model.verifier.probs(face_bgr, [named[i][2] for i in idx])
    cls, sc = combine([named[i][0] for i in idx], [named[i][1] for i in idx], probs, model.verifier,
                      model.verify_weight, model.verify_relabel)
    for j, i in enumerate(idx):
        named[i] = (cls[j], float(sc[j]), named[i][2], named[i][3])
    return named, model.verify_threshold


def drop_unions(dets: list[Detection], inside: float = 0.7, overlap: float = 0.2) -> list[Detection]:
    """The detections less those that are a union of others of their class: a detection D goes when two other
    detections of its class lie each at least `inside` (a share of their own mask) within D's mask, are each
    smaller than D, and overlap each other by at most `overlap` of the smaller. NMS keeps such a D (its IoU
    with either part is about a half), and its mask bridges the two objects. Masks are cropped to their boxes,
    so they are compared within the boxes' intersection only."""
    if len(dets) < 3:
        return dets
    area = [int(d.mask.sum()) for d in dets]

    def common(a: Detection, b: Detection) -> int:
        x0, y0 = (int(max(a.box[k], b.box[k])) for k in (0, 1))
        x1, y1 = (int(math.ceil(min(a.box[k], b.box[k]))) + 1 for k in (2, 3))
        if x1 <= x0 or y1 <= y0:
            return 0
        return int(np.count_nonzero(a.mask[y0:y1, x0:x1] & b.mask[y0:y1, x0:x1]))

    drop = set()
    for i, d in enumerate(dets):
        parts = [j for j, e in enumerate(dets) if j != i and e.class_name == d.class_name and 0 < area[j] < area[i]
                 and common(e, d) >= inside * area[j]]
        if any(common(dets[a], dets[b]) <= overlap * min(area[a], area[b])
               for k, a in enumerate(parts) for b in parts[k + 1:]):
            drop.add(i)
    return [d for i, d in enumerate(dets) if i not in drop]


def segment_face(model: SegmentModel, face_bgr: np.ndarray, pitch_deg: float = 0.0, yaw_deg: float = 0.0,
                 fov_deg: float = 90.0, person_model: SegmentModel | None = None) -> FaceResult:
    p = model.params
    named, threshold = judged(model, face_bgr)
    h, w = face_bgr.shape[:2]
    assets, persons = [], []
    for name, s, b, m in named:
        if name == PERSON:
            if s > p.person_threshold:
                persons.append(m)
        elif s > float(p.class_thresholds.get(name, threshold)):
            assets.append(Detection(name, s, b, m))
    if person_model is not None:
        for c, s, b, m in person_model.detect(face_bgr):
            if person_model.label_of[c] < 0 and s > p.person_threshold:
                persons.append(m)
    if p.union_part_inside > 0:
        assets = drop_unions(assets, p.union_part_inside, p.union_part_overlap)
    blocked = np.zeros((h, w), bool)
    if p.person_suppression:
        for m in persons:
            blocked |= m
    if p.nadir_cone_deg > 0 and h == w:
        blocked |= nadir_cone_mask(h, fov_deg, pitch_deg, yaw_deg, p.nadir_cone_deg)
    label = np.zeros((h, w), np.uint8)
    inst = np.zeros((h, w), np.uint16)
    kept: list[Detection] = []
    suppressed = 0
    for d in sorted(assets, key=lambda d: d.score):  # highest score painted last wins
        m = d.mask & ~blocked
        suppressed += int((d.mask & blocked).sum())
        if not m.any():
            continue
        kept.append(Detection(d.class_name, d.score, d.box, m))
        label[m] = CLASS_NAMES.index(d.class_name) + 1
        inst[m] = len(kept)
    all_raw = [Detection(n, s, b, m) for n, s, b, m in named]
    return FaceResult(label, inst, kept, all_raw, suppressed)
