"""What a consumer 360° camera does to a picture: exposure, white balance, tone curve, glow around
lit panels, vignetting, motion blur, sensor noise and JPEG quality. Applied to rendered panoramas of
the "real" look (`render.look: real`), seeded per frame: same scene and seed, same bytes."""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np


@dataclasses.dataclass
class CameraDraw:
    """One frame's camera settings (drawn by `draw`)."""
    gain: float
    white_balance: tuple
    gamma: float
    glow: float
    vignette: float
    blur_px: int
    blur_angle_deg: float
    noise_sigma: float
    jpeg_quality: int


def draw(rng: np.random.Generator) -> CameraDraw:
    return CameraDraw(
        gain=float(np.exp(rng.normal(0.0, 0.25))),
        white_balance=tuple(float(v) for v in np.exp(rng.normal(0.0, 0.06, 3))),
        gamma=float(rng.uniform(0.8, 1.2)),
        glow=float(rng.uniform(0.2, 0.7)),
        vignette=float(rng.uniform(0.0, 0.25)),
        blur_px=int(rng.choice([0, 0, 0, 3, 5, 7, 9])),
        blur_angle_deg=float(rng.normal(0.0, 15.0)),
        noise_sigma=float(rng.uniform(1.0, 7.0)),
        jpeg_quality=int(rng.integers(55, 96)),
    )


def apply(img: np.ndarray, cam: CameraDraw, rng: np.random.Generator) -> np.ndarray:
    """The frame as the camera records it (uint8 BGR in, uint8 BGR out; JPEG is left to the writer)."""
    x = img.astype(np.float32) / 255.0
    x *= cam.gain * np.asarray(cam.white_balance, np.float32)[None, None, :]
    bright = np.clip(x.max(axis=2) - 0.92, 0, None)
    if cam.glow > 0 and bright.any():
        h, w = bright.shape
        sigma = max(2.0, w / 700.0)
        halo = cv2.GaussianBlur(bright, (0, 0), sigma) + cv2.GaussianBlur(bright, (0, 0), 4 * sigma)
        x += cam.glow * 2.0 * halo[..., None] * np.clip(x, 0.2, 1.0)
    x = np.power(np.clip(x, 0, 1), cam.gamma)
    if cam.vignette > 0:  # a dual-fisheye camera darkens towards each lens's rim: left and right of the frame
        h, w = x.shape[:2]
        lon = np.abs(np.linspace(-1, 1, w, dtype=np.float32))
        ring = np.abs(lon - 0.5) * 2  # 0 at each lens's centre (lon ±90°), 1 at the stitch seams
        x *= (1.0 - cam.vignette * ring ** 2)[None, :, None]
    if cam.blur_px > 1:
        k = np.zeros((cam.blur_px, cam.blur_px), np.float32)
        k[cam.blur_px // 2, :] = 1.0
        M = cv2.getRotationMatrix2D((cam.blur_px / 2 - 0.5, cam.blur_px / 2 - 0.5), cam.blur_angle_deg, 1.0)
        k = cv2.warpAffine(k, M, (cam.blur_px, cam.blur_px))
        x = cv2.filter2D(x, -1, k / max(k.sum(), 1e-6), borderType=cv2.BORDER_REFLECT)
    y = x * 255.0
    # shot noise grows with the signal, read noise does not
    noise = rng.standard_normal(y.shape[:2], dtype=np.float32)[..., None] * 0.5 + \
        rng.standard_normal(y.shape, dtype=np.float32) * 0.5
    y += noise * (cam.noise_sigma * (0.5 + 0.5 * np.sqrt(np.clip(y, 0, 255) / 255.0)))
    return np.clip(y + 0.5, 0, 255).astype(np.uint8)
