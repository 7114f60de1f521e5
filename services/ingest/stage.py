"""Ingest: a 360° video or a folder of equirectangular images -> the survey's frames.

Frames that are unreadable, not 2:1, blurred (variance of the Laplacian of a
512-px-wide grey copy below `min_sharpness`) or near-duplicates of the previous
kept frame (mean absolute difference of 64x32 thumbnails below `min_difference`)
are skipped and reported by name with the reason. Video is sampled at
`sample_fps` (paper: 3) by timestamp; a truncated or damaged video yields the
frames decoded before the damage and a warning.
"""
from __future__ import annotations

import collections
import dataclasses
import io
import logging
import math
import subprocess
import tempfile

import cv2
import numpy as np
from PIL import Image

Image.MAX_IMAGE_PIXELS = None  # sized by header_size against MAX_FRAME_PIXELS instead of Pillow's warning

log = logging.getLogger(__name__)


@dataclasses.dataclass
class IngestParams:
    sample_fps: float = 3.0
    # Laplacian variance (512 px wide grey) below which a frame is blurred; 0 disables.
    min_sharpness: float = 0.0
    # Thumbnail mean absolute difference below which a frame repeats the previous one; 0 disables.
    min_difference: float = 0.0
    # JPEG quality of frames decoded from a video.
    jpeg_quality: int = 95


@dataclasses.dataclass
class KeptFrame:
    name: str
    image: np.ndarray | None   # decoded (for video frames; None when the source bytes are kept)
    source_index: int
    width: int
    height: int
    timestamp_s: float = 0.0


# Frames whose header claims more pixels than this are not decoded (a 755-byte JPEG can claim 40000x20000, ~5 GB
# decoded). 16K panoramas (16384x8192) are 134 Mpx.
MAX_FRAME_PIXELS = 150_000_000


def header_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's or PNG's header, without decoding it (Pillow reads only the header);
    None if it is not an image Pillow can identify."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            return im.size
    except Exception:  # Pillow raises several types for what is not an image
        return None


def frame_header(data: bytes) -> tuple[tuple[int, int] | None, str | None]:
    """(size, problem) of an encoded frame from its header alone: the problem (why it must not be decoded) is
    None or no image header, a size over MAX_FRAME_PIXELS, a JPEG cut short (no end-of-image marker: decoded,
    its missing part would be grey); the size is None when there is a problem."""
    size = header_size(data) if data else None
    if size is None:
        return None, "unreadable image (no JPEG or PNG header)"
    w, h = size
    if w * h > MAX_FRAME_PIXELS:
        return None, (f"its header claims {w}x{h} ({w * h / 1e6:.0f} Mpx, over the {MAX_FRAME_PIXELS / 1e6:.0f} Mpx "
                      f"limit); not decoded")
    if data[:2] == b"\xff\xd8" and b"\xff\xd9" not in data[-(1 << 20):]:
        return None, "truncated JPEG (no end-of-image marker): part of the panorama is missing"
    return size, None


def survey_size(sizes) -> tuple[int, int] | None:
    """The survey's frame size: the equirectangular (2:1) size most frames have (a tie goes to the larger)."""
    usable = collections.Counter(s for s in sizes if s is not None and s[0] == 2 * s[1])
    return max(usable, key=lambda s: (usable[s], s[0])) if usable else None


def sharpness(img: np.ndarray) -> float:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    scale = 512 / g.shape[1]
    small = cv2.resize(g, (512, max(int(g.shape[0] * scale), 1)), interpolation=cv2.INTER_AREA)
    return float(cv2.Laplacian(small, cv2.CV_64F).var())


def thumbnail(img: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
    return cv2.resize(g, (64, 32), interpolation=cv2.INTER_AREA).astype(np.float32)


class FrameFilter:
    """Applies the checks in walk order; remembers the last kept frame for duplicates."""

    def __init__(self, params: IngestParams):
        self.p = params
        self.last_thumb = None
        self.size = None

    def check(self, name: str, img: np.ndarray | None) -> str | None:
        """None if the frame is kept, else the reason it is skipped."""
        if img is None:
            return "unreadable image"
        h, w = img.shape[:2]
        if w != 2 * h:
            return f"not 2:1 ({w}x{h})"
        if self.size is not None and (w, h) != self.size:
            return f"size {w}x{h} differs from the survey's {self.size[0]}x{self.size[1]}"
        if self.p.min_sharpness > 0:
            s = sharpness(img)
            if s < self.p.min_sharpness:
                return f"blurred (sharpness {s:.1f} < {self.p.min_sharpness})"
        th = thumbnail(img)
        if self.p.min_difference > 0 and self.last_thumb is not None:
            d = float(np.abs(th - self.last_thumb).mean())
            if d < self.p.min_difference:
                return f"near-duplicate of the previous frame (difference {d:.2f} < {self.p.min_difference})"
        self.last_thumb = th
        self.size = (w, h)
        return None


def ingest_images(items: list[tuple[str, bytes]], params: IngestParams = IngestParams()):
    """Check encoded images in walk order. Returns (kept, skipped[(name, reason)]). Every frame is sized
    from its header first: the survey's size is the one most frames have (not the first frame's), and a
    frame that is too large, of another size or cut short is skipped without being decoded."""
    flt = FrameFilter(params)
    kept, skipped = [], []
    sizes, problems = zip(*(frame_header(data) for _, data in items)) if items else ((), ())
    flt.size = survey_size(sizes)
    for i, (name, data) in enumerate(items):
        why = problems[i]
        if why is None and sizes[i] != flt.size and flt.size is not None and sizes[i][0] == 2 * sizes[i][1]:
            w, h = sizes[i]
            why = f"size {w}x{h} differs from the survey's {flt.size[0]}x{flt.size[1]} (most of its frames)"
        img = None
        if why is None:
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            why = flt.check(name, img)
        if why:
            skipped.append((name, why))
            log.warning("skipping %s: %s", name, why)
            continue
        kept.append(KeptFrame(name, None, i, img.shape[1], img.shape[0]))
    return kept, skipped


def ingest_video(path: str, params: IngestParams = IngestParams(), name: str = "video"):
    """Sample a video at `sample_fps`. Returns (kept frames with images, skipped, warnings)."""
    cap = cv2.VideoCapture(path)
    if not cap.isOpened():
        raise ValueError(f"{name}: not a video any decoder here can read")
    fps = cap.get(cv2.CAP_PROP_FPS) or 0.0
    n_total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    flt = FrameFilter(params)
    kept, skipped, warnings = [], [], []
    if not (math.isfinite(params.sample_fps) and params.sample_fps > 0):
        raise ValueError(f"{name}: sample_fps {params.sample_fps!r} must be a positive number of frames per second")
    step = 1.0 / params.sample_fps
    next_t = 0.0
    idx = 0
    while True:
        ok, img = cap.read()
        if not ok:
            break
        t = idx / fps if fps > 0 else cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0
        idx += 1
        if t + 1e-6 < next_t:
            continue
        next_t += step
        while next_t <= t:
            next_t += step
        fname = f"frame_{len(kept) + len(skipped):05d}.jpg"
        why = flt.check(fname, img)
        if why:
            skipped.append((f"{name}@{t:.2f}s", why))
            continue
        kept.append(KeptFrame(fname, img, idx - 1, img.shape[1], img.shape[0], t))
    cap.release()
    if n_total and idx < n_total - 1:
        warnings.append(f"{name}: decoding stopped at frame {idx} of {n_total} (truncated or damaged video); "
                        f"kept the {len(kept)} frames before the damage")
    if idx == 0:
        raise ValueError(f"{name}: no frame could be decoded")
    return kept, skipped, warnings


def ingest_video_bytes(data: bytes, params: IngestParams = IngestParams(), name: str = "video"):
    with tempfile.NamedTemporaryFile(suffix=".mp4") as f:
        f.write(data)
        f.flush()
        return ingest_video(f.name, params, name)


def ffprobe_ok() -> bool:
    try:
        return subprocess.run(["ffprobe", "-version"], capture_output=True).returncode == 0
    except FileNotFoundError:
        return False
