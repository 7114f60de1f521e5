"""A second-stage verifier: a small classifier that re-judges each detection from a patch of the face.

The detector (a YOLOv8n-seg at 640²) decides class and score from features it shares over the whole face;
the confusable groups of the 15 classes (smoke detector / emergency light / sprinkler; call point / door
release / lift switch; the signs) and the look-alikes of a real interior (ceiling lights, posters, a
television) differ in details a few dozen pixels across. The verifier sees only the detection: a square
patch around its box (`context` times the box's longer side, at least `min_side` pixels, resized to
`size`²), and gives a probability for each class and for "background" (not an asset at all).

How its verdict is used (`combine`): the detection keeps its box and mask; its class becomes the verifier's
most likely asset class when `relabel` is on; its score becomes `det_score ** (1 - weight) * p ** weight`,
where p is the verifier's probability of the class it ends up with. So a detection the verifier calls
background loses score, and the stage's score thresholds drop it. The weight, the threshold and the relabel
choice are calibrated on fresh scenes neither model trained on (tools/train/verifier.py), never on the reference
scenes.

The model is an ONNX export with one input [N, 3, size, size] (RGB, 0-1) and one output [N, K] of logits, its
class names in the metadata (`names`, a list in output order; `background` among them) and its patch
geometry (`patch`: size, context, min_side). No AGPL code: tools/train/verifier.py trains it with PyTorch.
"""
from __future__ import annotations

import ast
import dataclasses
import hashlib
import json
import pathlib

import cv2
import numpy as np
import onnxruntime as ort

from firebim.runtime.classes import CLASS_NAMES, PERSON, normalise

BACKGROUND = "background"


@dataclasses.dataclass(frozen=True)
class PatchGeometry:
    size: int = 64
    context: float = 1.5
    min_side: int = 24


def patch(img: np.ndarray, box, geo: PatchGeometry = PatchGeometry()) -> np.ndarray:
    """The square patch (size x size x 3, uint8, the image's channel order) centred on box (x0, y0, x1, y1):
    its side is `context` x the box's longer side (at least `min_side`); outside the image, edge pixels are
    repeated."""
    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    side = max(max(x1 - x0, y1 - y0) * geo.context, float(geo.min_side))
    s = geo.size / side
    # maps the square's corner (cx - side/2, cy - side/2) to (0, 0) and scales it to size
    m = np.array([[s, 0, -s * (cx - side / 2)], [0, s, -s * (cy - side / 2)]], np.float64)
    src = img
    if s < 0.5:  # a large downscale: smooth first so the patch is not aliased (warpAffine samples points)
        k = int(round(1 / s)) | 1
        # only the square's window, with the kernel's reach as margin (at the image's edges the window's edge is
        # the image's, so the blur reflects there as it would on the whole face), not the whole face per detection
        h, w = img.shape[:2]
        gx0, gy0 = min(max(int(cx - side / 2) - k, 0), w - 1), min(max(int(cy - side / 2) - k, 0), h - 1)
        gx1, gy1 = max(min(int(cx + side / 2) + k + 2, w), gx0 + 1), max(min(int(cy + side / 2) + k + 2, h), gy0 + 1)
        src = cv2.GaussianBlur(np.ascontiguousarray(img[gy0:gy1, gx0:gx1]), (k, k), 0)
        m[:, 2] += [s * gx0, s * gy0]
    return cv2.warpAffine(src, m, (geo.size, geo.size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


class VerifierError(ValueError):
    """A verifier model that cannot be used; the message says why."""


class Verifier:
    """The ONNX classifier, validated at load; `probs(img_bgr, boxes)` gives (n, K) probabilities."""

    def __init__(self, path: str, threads: int = 1):
        self.path = str(path)
        try:
            data = pathlib.Path(path).read_bytes()
        except OSError as exc:
            raise VerifierError(f"{path}: cannot read the verifier: {exc.strerror}") from None
        self.sha256 = hashlib.sha256(data).hexdigest()
        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(data, so, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime's own exception types
            raise VerifierError(f"{path}: not a loadable ONNX model ({exc})") from None
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        if len(ins) != 1 or len(ins[0].shape) != 4 or len(outs) != 1 or len(outs[0].shape) != 2:
            raise VerifierError(f"{path}: expected one input [N, 3, S, S] and one output [N, K] (a patch "
                                f"classifier), got {[i.shape for i in ins]} -> {[o.shape for o in outs]}")
        meta = self.session.get_modelmeta().custom_metadata_map
        try:
            names = ast.literal_eval(meta["names"])
            geo = json.loads(meta["patch"])
            self.geometry = PatchGeometry(int(geo["size"]), float(geo["context"]), int(geo["min_side"]))
        except (KeyError, ValueError, SyntaxError, TypeError) as exc:
            raise VerifierError(f"{path}: metadata needs 'names' (a list) and 'patch' (size, context, min_side): "
                                f"{exc!r}") from None
        self.names = [normalise(str(n)) for n in names]
        k = outs[0].shape[1]
        if isinstance(k, int) and k != len(self.names):
            raise VerifierError(f"{path}: {k} outputs but {len(self.names)} names")
        if BACKGROUND not in self.names:
            raise VerifierError(f"{path}: no '{BACKGROUND}' class among {self.names}")
        known = [n for n in self.names if n in CLASS_NAMES]
        if not known:
            raise VerifierError(f"{path}: none of its classes ({', '.join(self.names)}) is a Fire-ART id")
        self.input_name = ins[0].name
        # the detector it was calibrated with (its sha256; "" unknown)
        self.detector_sha256 = meta.get("detector_sha256", "")
        # output column of each Fire-ART class (-1: the verifier does not know it)
        self.column = np.array([self.names.index(c) if c in self.names else -1 for c in CLASS_NAMES])
        # the weight and relabel choice calibrated with it (tools/train/verifier.py), the stage's defaults
        try:
            self.defaults = json.loads(meta.get("combine", "{}"))
        except ValueError:
            raise VerifierError(f"{path}: metadata 'combine' is not JSON: {meta['combine'][:80]!r}") from None

    def probs(self, img: np.ndarray, boxes) -> np.ndarray:
        """Softmax probabilities (n, K) for the boxes (x0, y0, x1, y1) of a BGR image."""
        if not len(boxes):
            return np.zeros((0, len(self.names)), np.float32)
        batch = np.stack([patch(img, b, self.geometry) for b in boxes])
        blob = np.ascontiguousarray(batch[..., ::-1].transpose(0, 3, 1, 2), np.float32) / 255.0
        logits = self.session.run(None, {self.input_name: blob})[0].astype(np.float64)
        logits -= logits.max(1, keepdims=True)
        e = np.exp(logits)
        return (e / e.sum(1, keepdims=True)).astype(np.float32)


def combine(classes: list[str], scores, probs: np.ndarray, verifier: Verifier, weight: float,
            relabel: bool) -> tuple[list[str], np.ndarray]:
    """New (class, score) of detections from the detector's (class, score) and the verifier's probabilities.
    Persons and classes the verifier does not know pass unchanged."""
    scores = np.asarray(scores, np.float64)
    out_cls, out_s = list(classes), scores.copy()
    if not len(classes) or weight <= 0:
        return out_cls, out_s
    known = verifier.column >= 0
    for i, c in enumerate(classes):
        if c == PERSON or c not in CLASS_NAMES or verifier.column[CLASS_NAMES.index(c)] < 0:
            continue
        p = probs[i]
        if relabel:
            cols = np.where(known, p[np.clip(verifier.column, 0, None)], -1.0)
            j = int(np.argmax(cols))
            c, pc = CLASS_NAMES[j], float(cols[j])
        else:
            pc = float(p[verifier.column[CLASS_NAMES.index(c)]])
        out_cls[i] = c
        out_s[i] = scores[i] ** (1 - weight) * max(pc, 1e-9) ** weight
    return out_cls, out_s
