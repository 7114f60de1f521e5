"""Procedural firefighting assets: realistic sizes, shapes, colours, pictograms and text.

Each asset is a few parts (boxes and cylinders) in its local frame: z_local out
of the mounting surface (the wall normal, or down from the ceiling), y_local up
along the surface (for ceiling mounts: along `facing`), x_local = y × z. The
surface is z_local = 0 and the asset occupies z_local >= 0. Parts carry images:
a box's front (+z) face shows `front`; a cylinder's cap shows `cap` and its
curved side `side` (unwrapped: column = angle, row = along the axis).
Every asset varies with the seed: colours, sizes, wording, pictograms.
"""
from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

WALL, CEILING, FLOOR = "wall", "ceiling", "floor"

MOUNT = {
    "fire_extinguisher": WALL, "fire_exit_sign": WALL, "fire_door_sign": WALL, "fire_alarm": WALL,
    "emergency_light": CEILING, "smoke_detector": CEILING, "fire_hose_reel": WALL, "piping_system": CEILING,
    "sprinkler": CEILING, "fire_call_point": WALL, "emergency_door_release": WALL, "fire_blanket": WALL,
    "fire_equipment_sign": WALL, "firefighting_lift_switch": WALL, "hidden_fire_equipment": WALL,
}

RED = (30, 30, 200)      # BGR
GREEN = (60, 150, 20)
BLUE = (160, 70, 20)
WHITE = (245, 245, 245)
BLACK = (25, 25, 25)


@dataclasses.dataclass
class Part:
    shape: str                 # "box" (size = w, h, d), "cylinder" (radius, length, axis "y"/"z"/"x"),
    #                            "frustum" (radius at -axis end, length, radius at +axis end; axis as a cylinder's)
    #                            or "sphere" (an ellipsoid: radii x, y, z)
    size: tuple
    offset: tuple              # local position of the part's centre
    colour: tuple              # BGR of faces without an image
    front: np.ndarray | None = None
    cap: np.ndarray | None = None
    side: np.ndarray | None = None
    axis: str = "z"
    gloss: float = 0.0         # specular strength under the "real" look's lights (0 matte, 1 glossy paint/metal)
    emissive: float = 0.0      # a lit sign's panel: its image is shown at this brightness, unshaded


@dataclasses.dataclass
class AssetModel:
    cls: str
    parts: list[Part]
    extent: tuple              # overall (w, h, d) in local axes

    @property
    def centre_local(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.extent[2] / 2])


def _canvas(w: int, h: int, colour) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = colour
    return img


def _text(img, text: str, y_frac: float, colour, scale: float | None = None, thick: int = 2):
    h, w = img.shape[:2]
    font = cv2.FONT_HERSHEY_SIMPLEX
    scale = scale or 1.0
    (tw, th), _ = cv2.getTextSize(text, font, scale, thick)
    s = min(scale, scale * 0.9 * w / max(tw, 1))
    (tw, th), _ = cv2.getTextSize(text, font, s, thick)
    cv2.putText(img, text, (int((w - tw) / 2), int(y_frac * h + th / 2)), font, s, colour, thick, cv2.LINE_AA)


def _running_man(img, cx, cy, size, colour, mirror=False):
    s = size
    sign = -1 if mirror else 1
    cv2.circle(img, (int(cx + sign * 0.15 * s), int(cy - 0.42 * s)), int(0.11 * s), colour, -1, cv2.LINE_AA)
    pts = {
        "neck": (cx + sign * 0.08 * s, cy - 0.28 * s), "hip": (cx - sign * 0.05 * s, cy + 0.05 * s),
        "hand1": (cx + sign * 0.35 * s, cy - 0.05 * s), "hand2": (cx - sign * 0.30 * s, cy - 0.25 * s),
        "knee1": (cx + sign * 0.18 * s, cy + 0.25 * s), "foot1": (cx + sign * 0.10 * s, cy + 0.50 * s),
        "knee2": (cx - sign * 0.25 * s, cy + 0.22 * s), "foot2": (cx - sign * 0.45 * s, cy + 0.35 * s),
    }
    t = max(int(0.09 * s), 2)
    for a, b in (("neck", "hip"), ("neck", "hand1"), ("neck", "hand2"), ("hip", "knee1"), ("knee1", "foot1"),
                 ("hip", "knee2"), ("knee2", "foot2")):
        cv2.line(img, tuple(map(int, pts[a])), tuple(map(int, pts[b])), colour, t, cv2.LINE_AA)


def _arrow(img, x0, y, x1, colour, thick):
    cv2.arrowedLine(img, (int(x0), int(y)), (int(x1), int(y)), colour, thick, cv2.LINE_AA, tipLength=0.4)


def _noise_tint(img, rng, amount=12):
    n = rng.normal(0, amount, img.shape[:2])[..., None]
    return np.clip(img.astype(np.float32) + n, 0, 255).astype(np.uint8)


def _jitter(colour, rng, amount=18):
    return tuple(int(np.clip(c + rng.integers(-amount, amount + 1), 0, 255)) for c in colour)


def build(cls: str, rng: np.random.Generator) -> AssetModel:
    """A varied procedural model of class `cls`."""
    return _BUILDERS[cls](rng)


def _exit_sign(rng):
    w, h = rng.uniform(0.34, 0.44), rng.uniform(0.15, 0.2)
    img = _canvas(320, int(320 * h / w), _jitter(GREEN, rng))
    H, W = img.shape[:2]
    mirror = bool(rng.integers(2))
    cv2.rectangle(img, (int(0.62 * W), int(0.12 * H)), (int(0.82 * W), int(0.88 * H)), WHITE, 3)
    _running_man(img, 0.42 * W, 0.55 * H, 0.75 * H, WHITE, mirror)
    _arrow(img, 0.2 * W if not mirror else 0.3 * W, 0.5 * H, 0.06 * W if not mirror else 0.18 * W, WHITE, 5) \
        if rng.random() < 0.5 else _text(img, rng.choice(["EXIT", "FIRE EXIT", "SALIDA"]), 0.5, WHITE, 0.6, 2)
    return AssetModel("fire_exit_sign", [Part("box", (w, h, 0.02), (0, 0, 0.01), (220, 220, 220), front=img)],
                      (w, h, 0.02))


def _door_sign(rng):
    w, h = rng.uniform(0.26, 0.32), rng.uniform(0.08, 0.11)
    img = _canvas(300, int(300 * h / w), _jitter(BLUE, rng))
    cv2.rectangle(img, (4, 4), (img.shape[1] - 5, img.shape[0] - 5), WHITE, 2)
    _text(img, "FIRE DOOR", 0.33, WHITE, 0.9, 2)
    _text(img, str(rng.choice(["KEEP SHUT", "KEEP LOCKED", "KEEP CLEAR"])), 0.7, WHITE, 0.9, 2)
    return AssetModel("fire_door_sign", [Part("box", (w, h, 0.004), (0, 0, 0.002), WHITE, front=img)],
                      (w, h, 0.004))


def _equipment_sign(rng):
    s = rng.uniform(0.18, 0.24)
    img = _canvas(200, 200, _jitter(RED, rng))
    kind = rng.integers(3)
    if kind == 0:  # extinguisher silhouette
        cv2.rectangle(img, (80, 60), (120, 170), WHITE, -1)
        cv2.rectangle(img, (90, 40), (110, 60), WHITE, -1)
        cv2.line(img, (110, 45), (145, 70), WHITE, 6)
    elif kind == 1:  # hose reel icon
        cv2.circle(img, (100, 100), 55, WHITE, 8)
        cv2.circle(img, (100, 100), 30, WHITE, 6)
        cv2.line(img, (100, 155), (160, 175), WHITE, 6)
    else:
        _text(img, "FIRE", 0.35, WHITE, 1.2, 3)
        _text(img, str(rng.choice(["ALARM", "POINT", "HOSE"])), 0.7, WHITE, 1.0, 3)
    return AssetModel("fire_equipment_sign", [Part("box", (s, s, 0.004), (0, 0, 0.002), WHITE, front=img)],
                      (s, s, 0.004))


def _call_point(rng):
    s = rng.uniform(0.085, 0.1)
    img = _canvas(120, 120, _jitter(RED, rng, 10))
    cv2.rectangle(img, (28, 28), (92, 92), WHITE, -1)
    cv2.rectangle(img, (28, 28), (92, 92), BLACK, 2)
    cv2.polylines(img, [np.array([[45, 75], [60, 45], [75, 75]])], True, BLACK, 2)
    _text(img, str(rng.choice(["PUSH", "BREAK GLASS", "FIRE"])), 0.12, WHITE, 0.5, 1)
    return AssetModel("fire_call_point", [Part("box", (s, s, 0.05), (0, 0, 0.025), _jitter(RED, rng, 10), front=img)],
                      (s, s, 0.05))


def _door_release(rng):
    s = rng.uniform(0.085, 0.1)
    img = _canvas(120, 120, _jitter(GREEN, rng, 10))
    cv2.rectangle(img, (28, 28), (92, 92), WHITE, -1)
    _text(img, "PUSH", 0.5, GREEN, 0.6, 2)
    _text(img, str(rng.choice(["EMERGENCY", "DOOR RELEASE", "EXIT"])), 0.12, WHITE, 0.45, 1)
    return AssetModel("emergency_door_release",
                      [Part("box", (s, s, 0.05), (0, 0, 0.025), _jitter(GREEN, rng, 10), front=img)], (s, s, 0.05))


def _lift_switch(rng):
    w, h = rng.uniform(0.1, 0.13), rng.uniform(0.12, 0.15)
    img = _canvas(120, int(120 * h / w), _jitter((40, 40, 40), rng, 8))
    H = img.shape[0]
    cv2.rectangle(img, (8, 8), (112, int(0.4 * H)), _jitter(RED, rng), -1)
    _text(img, "FIREFIGHTING", 0.16, WHITE, 0.4, 1)
    _text(img, "LIFT", 0.3, WHITE, 0.5, 1)
    cv2.circle(img, (60, int(0.7 * H)), 18, (190, 190, 190), -1)
    cv2.rectangle(img, (57, int(0.7 * H) - 12), (63, int(0.7 * H) + 12), BLACK, -1)
    return AssetModel("firefighting_lift_switch",
                      [Part("box", (w, h, 0.03), (0, 0, 0.015), (60, 60, 60), front=img)], (w, h, 0.03))


def _hidden_equipment(rng):
    w, h = rng.uniform(0.55, 0.75), rng.uniform(0.7, 0.9)
    base = _jitter((200, 205, 210), rng, 20)
    img = _canvas(300, int(300 * h / w), base)
    H = img.shape[0]
    cv2.rectangle(img, (6, 6), (294, H - 7), (120, 120, 120), 3)
    cv2.rectangle(img, (20, int(0.1 * H)), (280, int(0.3 * H)), _jitter(RED, rng), -1)
    _text(img, str(rng.choice(["FIRE HOSE REEL", "FIRE EQUIPMENT", "EXTINGUISHER INSIDE"])), 0.2, WHITE, 0.9, 2)
    cv2.circle(img, (260, int(0.6 * H)), 8, (80, 80, 80), -1)
    return AssetModel("hidden_fire_equipment", [Part("box", (w, h, 0.03), (0, 0, 0.015), base, front=img)],
                      (w, h, 0.03))


def _blanket(rng):
    w, h = rng.uniform(0.25, 0.3), rng.uniform(0.28, 0.34)
    img = _canvas(200, int(200 * h / w), WHITE)
    H = img.shape[0]
    cv2.rectangle(img, (0, 0), (200, int(0.3 * H)), _jitter(RED, rng), -1)
    _text(img, "FIRE", 0.45, _jitter(RED, rng), 1.0, 2)
    _text(img, "BLANKET", 0.62, _jitter(RED, rng), 1.0, 2)
    cv2.rectangle(img, (40, int(0.85 * H)), (70, H), BLACK, -1)
    cv2.rectangle(img, (130, int(0.85 * H)), (160, H), BLACK, -1)
    return AssetModel("fire_blanket", [Part("box", (w, h, 0.07), (0, 0, 0.035), WHITE, front=img)], (w, h, 0.07))


def _hose_reel(rng):
    s = rng.uniform(0.55, 0.7)
    red = _jitter(RED, rng)
    img = _canvas(240, 240, red)
    cv2.circle(img, (120, 120), 95, (40, 40, 140), -1)
    for r in range(35, 95, 9):
        cv2.circle(img, (120, 120), r, _jitter((20, 20, 170), rng, 10), 4)
    cv2.circle(img, (120, 120), 25, (180, 180, 180), -1)
    return AssetModel("fire_hose_reel", [Part("box", (s, s, 0.22), (0, 0, 0.11), red, front=img)], (s, s, 0.22))


def _alarm(rng):
    r = rng.uniform(0.07, 0.1)
    red = _jitter(RED, rng)
    cap = _canvas(128, 128, red)
    cv2.circle(cap, (64, 64), 60, (20, 20, 150), 5)
    cv2.circle(cap, (64, 64), 22, (90, 90, 235), -1)
    cv2.circle(cap, (58, 58), 7, (200, 200, 255), -1)
    side = _canvas(64, 16, red)
    return AssetModel("fire_alarm", [Part("cylinder", (r, 0.07), (0, 0, 0.035), red, cap=cap, side=side, axis="z")],
                      (2 * r, 2 * r, 0.07))


def _emergency_light(rng):
    w, h = rng.uniform(0.3, 0.4), rng.uniform(0.1, 0.14)
    img = _canvas(300, int(300 * h / w), (235, 240, 240))
    H = img.shape[0]
    cv2.rectangle(img, (20, int(0.25 * H)), (280, int(0.75 * H)), (255, 255, 255), -1)
    cv2.rectangle(img, (20, int(0.25 * H)), (280, int(0.75 * H)), (170, 170, 170), 2)
    cv2.circle(img, (265, int(0.85 * H)), 5, (40, 200, 40), -1)
    return AssetModel("emergency_light", [Part("box", (w, h, 0.06), (0, 0, 0.03), (225, 225, 225), front=img)],
                      (w, h, 0.06))


def _smoke_detector(rng):
    r = rng.uniform(0.05, 0.065)
    cap = _canvas(128, 128, (238, 240, 240))
    for rr in (50, 38, 26):
        cv2.circle(cap, (64, 64), rr, (185, 190, 190), 3)
    cv2.circle(cap, (64, 64), 12, (215, 220, 220), -1)
    cv2.circle(cap, (90, 64), 5, (30, 30, 230), -1)
    side = _canvas(64, 16, (225, 228, 228))
    return AssetModel("smoke_detector",
                      [Part("cylinder", (r, 0.045), (0, 0, 0.0225), (230, 230, 230), cap=cap, side=side, axis="z")],
                      (2 * r, 2 * r, 0.045))


def _sprinkler(rng):
    metal = (60, 160, 200) if rng.random() < 0.5 else (190, 190, 195)
    cap = _canvas(64, 64, metal)
    for a in range(0, 360, 30):
        x = int(32 + 28 * math.cos(math.radians(a)))
        y = int(32 + 28 * math.sin(math.radians(a)))
        cv2.line(cap, (32, 32), (x, y), (40, 40, 40), 2)
    side = _canvas(32, 8, metal)
    rosette = _canvas(64, 64, (235, 235, 235))
    return AssetModel("sprinkler", [
        Part("cylinder", (0.035, 0.01), (0, 0, 0.005), (230, 230, 230), cap=rosette, side=side, axis="z"),
        Part("cylinder", (0.012, 0.05), (0, 0, 0.035), metal, cap=cap, side=side, axis="z"),
        Part("cylinder", (0.028, 0.006), (0, 0, 0.063), metal, cap=cap, side=side, axis="z"),
    ], (0.07, 0.07, 0.066))


def _piping(rng):
    length = rng.uniform(2.0, 4.0)
    r = rng.uniform(0.04, 0.06)
    red = _jitter(RED, rng)
    side = _canvas(64, 256, red)
    for y in range(20, 256, 64):
        cv2.rectangle(side, (0, y), (64, y + 6), WHITE, -1)
    return AssetModel("piping_system", [Part("cylinder", (r, length), (0, 0, 0.15), red, cap=_canvas(16, 16, red),
                                             side=side, axis="x")], (length, 2 * r, 0.15 + r))


def _extinguisher(rng):
    r = rng.uniform(0.07, 0.09)
    h = rng.uniform(0.45, 0.6)
    red = _jitter(RED, rng)
    side = _canvas(128, 256, red)
    band = {"CO2": BLACK, "FOAM": (150, 225, 245), "POWDER": (200, 110, 40), "WATER": red}
    kind = str(rng.choice(list(band)))
    cv2.rectangle(side, (20, 70), (108, 170), (235, 240, 240), -1)
    cv2.rectangle(side, (20, 70), (108, 95), band[kind], -1)
    _text(side, kind, 0.5, BLACK, 0.6, 2)
    top = _canvas(64, 64, BLACK)
    return AssetModel("fire_extinguisher", [
        Part("cylinder", (r, h), (0, h / 2 - (h + 0.08) / 2, r + 0.01), red, cap=top, side=side, axis="y"),
        Part("cylinder", (r * 0.4, 0.08), (0, h + 0.04 - (h + 0.08) / 2, r + 0.01), BLACK, cap=top,
             side=_canvas(16, 16, BLACK), axis="y"),
    ], (2 * r, h + 0.08, 2 * r + 0.01))


_BUILDERS = {
    "fire_extinguisher": _extinguisher, "fire_exit_sign": _exit_sign, "fire_door_sign": _door_sign,
    "fire_alarm": _alarm, "emergency_light": _emergency_light, "smoke_detector": _smoke_detector,
    "fire_hose_reel": _hose_reel, "piping_system": _piping, "sprinkler": _sprinkler,
    "fire_call_point": _call_point, "emergency_door_release": _door_release, "fire_blanket": _blanket,
    "fire_equipment_sign": _equipment_sign, "firefighting_lift_switch": _lift_switch,
    "hidden_fire_equipment": _hidden_equipment,
}


# --- distractors: things a corridor has that are not firefighting assets -----------
DISTRACTOR_MOUNT = {"room_sign": WALL, "toilet_sign": WALL, "light_switch": WALL, "poster": WALL,
                    "electrical_box": WALL, "ceiling_light": CEILING, "vent": CEILING, "motion_sensor": CEILING}


# Room-scale clutter with busy patterns (session 11: on a real furnished flat the model called a floral bedspread a
# piping system and a hose reel, a television an exit sign). Wall-mounted like the rest; their own centre heights.
CLUTTER_MOUNT = {"textile": WALL, "picture": WALL, "screen": WALL, "cabinet": WALL}
CLUTTER_HEIGHTS = {"textile": (0.35, 0.7), "picture": (1.3, 1.8), "screen": (0.9, 1.5), "cabinet": (0.45, 1.0)}
DISTRACTOR_MOUNT.update(CLUTTER_MOUNT)
CLASSIC_DISTRACTORS = ("room_sign", "toilet_sign", "light_switch", "poster", "electrical_box", "ceiling_light", "vent",
                       "motion_sensor")


def _palette(rng: np.random.Generator, n: int) -> list[tuple]:
    base = rng.integers(0, 256, 3)
    return [tuple(int(v) for v in np.clip(base + rng.normal(0, 70, 3), 0, 255)) for _ in range(n)]


def dead_leaves(w: int, h: int, rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """Occluding discs with a power-law size distribution: an image with natural images' statistics (edges and
    blobs at every scale), as in synthetic pre-training work; the stand-in for photographs and prints."""
    img = _canvas(w, h, _palette(rng, 1)[0])
    cols = _palette(rng, 12)
    r_min, r_max = 2.0, max(w, h) / 5
    u = rng.random(n)
    radii = (r_min ** -2 + u * (r_max ** -2 - r_min ** -2)) ** -0.5   # density ~ r^-3
    for r in np.sort(radii)[::-1]:
        c = cols[int(rng.integers(len(cols)))]
        cv2.circle(img, (int(rng.integers(0, w)), int(rng.integers(0, h))), max(int(r), 1), c, -1, cv2.LINE_AA)
    return img


def floral(w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """A printed floral pattern: flowers of petals and leaves strewn over a ground colour (bedspreads, curtains)."""
    img = _canvas(w, h, _jitter((225, 225, 235), rng, 30))
    cols = _palette(rng, 6)
    leaf = _jitter((70, 130, 60), rng, 40)
    size = rng.uniform(0.04, 0.12) * max(w, h)
    for _ in range(int(w * h / (size * size) * 0.9)):
        cx, cy, s = rng.uniform(0, w), rng.uniform(0, h), size * rng.uniform(0.5, 1.2)
        for k in range(2):
            a = rng.uniform(0, 360)
            cv2.ellipse(img, (int(cx + s * 0.6 * np.cos(np.radians(a))), int(cy + s * 0.6 * np.sin(np.radians(a)))),
                        (max(int(s * 0.45), 1), max(int(s * 0.18), 1)), a, 0, 360, leaf, -1, cv2.LINE_AA)
        c = cols[int(rng.integers(len(cols)))]
        petals = int(rng.integers(5, 9))
        for k in range(petals):
            a = 360 * k / petals + rng.uniform(-8, 8)
            px, py = cx + s * 0.3 * np.cos(np.radians(a)), cy + s * 0.3 * np.sin(np.radians(a))
            cv2.ellipse(img, (int(px), int(py)), (max(int(s * 0.3), 1), max(int(s * 0.16), 1)), a, 0, 360,
                        _jitter(c, rng, 25), -1, cv2.LINE_AA)
        cv2.circle(img, (int(cx), int(cy)), max(int(s * 0.12), 1), _jitter((40, 160, 220), rng, 40), -1, cv2.LINE_AA)
    return img


def woven(w: int, h: int, rng: np.random.Generator) -> np.ndarray:
    """Stripes and plaid: two sets of bands of random widths and colours, blended."""
    cols = _palette(rng, 5)
    img = np.zeros((h, w, 3), np.float32)
    for axis in (0, 1):
        n = (w, h)[axis]
        band = np.zeros((n, 3), np.float32)
        x = 0
        while x < n:
            d = int(rng.integers(3, max(n // 6, 4)))
            band[x:x + d] = cols[int(rng.integers(len(cols)))]
            x += d
        img += (band[None, :, :] if axis == 0 else band[:, None, :]) * 0.5
    return img.astype(np.uint8)


def _clutter(kind: str, rng: np.random.Generator) -> AssetModel:
    if kind == "textile":   # a bedspread, sofa or curtain seen against the wall: large, low, busy
        w, h = rng.uniform(1.0, 2.0), rng.uniform(0.4, 0.7)
        px = (int(300 * w), int(300 * h))
        pick = rng.integers(3)
        img = floral(*px, rng) if pick == 0 else woven(*px, rng) if pick == 1 else dead_leaves(*px, rng)
        return AssetModel(kind, [Part("box", (w, h, 0.25), (0, 0, 0.125), tuple(int(c) for c in img[0, 0]),
                                      front=_noise_tint(img, rng, 6))], (w, h, 0.25))
    if kind == "picture":   # a framed print or photograph
        w, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8)
        img = dead_leaves(int(300 * w), int(300 * h), rng) if rng.random() < 0.7 else floral(int(300 * w), int(300 * h), rng)
        frame = _jitter((60, 60, 60), rng, 50)
        cv2.rectangle(img, (0, 0), (img.shape[1] - 1, img.shape[0] - 1), frame, max(int(0.04 * img.shape[1]), 3))
        return AssetModel(kind, [Part("box", (w, h, 0.02), (0, 0, 0.01), frame, front=img)], (w, h, 0.02))
    if kind == "screen":    # a television or monitor: a dark bezel round bright, busy content
        w = rng.uniform(0.6, 1.3)
        h = w * 0.5625
        img = _canvas(int(400 * w), int(400 * h), (20, 20, 20))
        content = dead_leaves(img.shape[1] - 20, img.shape[0] - 20, rng, 250)
        img[10:-10, 10:-10] = cv2.GaussianBlur(content, (5, 5), 0) if rng.random() < 0.7 else (30, 30, 30)
        return AssetModel(kind, [Part("box", (w, h, 0.05), (0, 0, 0.025), (20, 20, 20), front=img)], (w, h, 0.05))
    # cabinet: a wardrobe or kitchen unit front: wood grain, panels, handles
    w, h = rng.uniform(0.6, 1.6), rng.uniform(0.7, 0.9)
    img = _canvas(int(200 * w), int(200 * h), _jitter((60, 110, 160), rng, 40))
    for y in range(0, img.shape[0], 3):
        shade = int(rng.normal(0, 10))
        img[y:y + 2] = np.clip(img[y:y + 2].astype(int) + shade, 0, 255)
    doors = int(rng.integers(1, 4))
    for k in range(doors):
        x0 = int(k * img.shape[1] / doors)
        cv2.rectangle(img, (x0 + 4, 4), (int((k + 1) * img.shape[1] / doors) - 4, img.shape[0] - 4), (40, 60, 80), 2)
        cv2.rectangle(img, (x0 + 12, img.shape[0] // 2 - 12), (x0 + 16, img.shape[0] // 2 + 12), (200, 200, 200), -1)
    return AssetModel(kind, [Part("box", (w, h, 0.4), (0, 0, 0.2), tuple(int(c) for c in img[5, 5]), front=img)],
                      (w, h, 0.4))


# Household things in the assets' signal colours (session 19: of the verified model's 17 false positives on the real
# furnished flat, 6 were one green-and-white floor mop called an exit sign, 4 red bags and a towel called hose reels,
# 3 a floral bedspread's red flowers called extinguishers, one a cooker's control panel (a door sign), one a laptop
# (an exit sign)). Red, green and white are the colours the classes are told apart by, so the training data needs
# things of those colours that are not assets: on the floor against a wall (boxes, bags, buckets, bins, a mop), hung
# on it (towels), a cooker's panel, a laptop.
HOUSEHOLD_MOUNT = {"red_item": FLOOR, "green_item": FLOOR, "towel": WALL, "appliance": WALL, "laptop": WALL}
HOUSEHOLD_HEIGHTS = {"red_item": (0.3, 0.5), "green_item": (0.3, 0.5), "towel": (0.7, 1.4), "appliance": (0.75, 0.95),
                     "laptop": (0.75, 1.0)}
DISTRACTOR_MOUNT.update(HOUSEHOLD_MOUNT)


def _signal(rng: np.random.Generator, hue: str) -> tuple:
    """A household red (BGR: crimson to orange-red, pink now and then) or green (bright lime to dark)."""
    if hue == "red":
        return (int(rng.integers(10, 70)), int(rng.integers(10, 80 if rng.random() < 0.8 else 140)),
                int(rng.integers(150, 240)))
    return (int(rng.integers(20, 90)), int(rng.integers(120, 220)), int(rng.integers(10, 110)))


def _household(kind: str, rng: np.random.Generator) -> AssetModel:
    if kind in ("red_item", "green_item"):
        hue = "red" if kind == "red_item" else "green"
        col = _signal(rng, hue)
        pick = int(rng.integers(4))
        if pick == 0:   # a box or a carton with a printed white label
            w, h, d = rng.uniform(0.2, 0.5), rng.uniform(0.15, 0.45), rng.uniform(0.15, 0.35)
            img = _noise_tint(_canvas(int(300 * w), int(300 * h), col), rng, 8)
            lw, lh = img.shape[1], img.shape[0]
            cv2.rectangle(img, (int(lw * rng.uniform(0.1, 0.3)), int(lh * rng.uniform(0.2, 0.4))),
                          (int(lw * rng.uniform(0.6, 0.9)), int(lh * rng.uniform(0.6, 0.8))), _jitter(WHITE, rng, 20), -1)
            _text(img, str(rng.choice(["BRAND", "FRAGILE", "SALE", "NEW", "OK"])), 0.5, col, 0.8, 2)
            return AssetModel(kind, [Part("box", (w, h, d), (0, 0, d / 2), col, front=img)], (w, h, d))
        if pick == 1:   # a bag: a soft box with a dark handle on top
            w, h, d = rng.uniform(0.25, 0.5), rng.uniform(0.25, 0.45), rng.uniform(0.1, 0.2)
            img = woven(int(200 * w), int(200 * h), rng) if rng.random() < 0.3 else _canvas(int(200 * w), int(200 * h), col)
            img = cv2.addWeighted(img, 0.3, _canvas(img.shape[1], img.shape[0], col), 0.7, 0)
            return AssetModel(kind, [Part("box", (w, h, d), (0, -0.03, d / 2), col, front=_noise_tint(img, rng, 10)),
                                     Part("box", (w * 0.5, 0.06, 0.02), (0, h / 2, d / 2), _jitter(col, rng, 40))],
                              (w, h + 0.06, d))
        if pick == 2:   # a bucket or a bin: a frustum or a cylinder standing on the floor
            r, h = rng.uniform(0.12, 0.22), rng.uniform(0.25, 0.55)
            side = _noise_tint(_canvas(128, 128, col), rng, 8)
            top = _canvas(32, 32, tuple(int(c * 0.4) for c in col))
            shape = Part("frustum", (r * 0.8, h, r), (0, 0, r + 0.01), col, cap=top, side=side, axis="y") \
                if rng.random() < 0.5 else Part("cylinder", (r, h), (0, 0, r + 0.01), col, cap=top, side=side, axis="y")
            return AssetModel(kind, [shape], (2 * r, h, 2 * r + 0.01))
        # a mop or a broom leaning on the wall: a long handle, a head in the colour with a white pad
        L, hw = rng.uniform(1.0, 1.4), rng.uniform(0.25, 0.4)
        head = _canvas(int(300 * hw), 40, col)
        head[int(40 * rng.uniform(0.4, 0.7)):] = _jitter(WHITE, rng, 20)
        handle = _jitter(col if rng.random() < 0.5 else (200, 200, 200), rng, 20)
        return AssetModel(kind, [
            Part("box", (hw, 0.06, 0.12), (0, -L / 2 + 0.03, 0.07), col, front=head, side=head),
            Part("cylinder", (0.012, L - 0.06), (0, 0.03, 0.07), handle, cap=_canvas(8, 8, handle),
                 side=_canvas(16, 64, handle), axis="y")], (hw, L, 0.14))
    if kind == "towel":   # a tea towel or a hand towel on a hook: a hanging cloth, plain, striped or checked
        w, h = rng.uniform(0.3, 0.6), rng.uniform(0.4, 0.8)
        hue = str(rng.choice(["red", "green", "white"]))
        col = _signal(rng, hue) if hue != "white" else _jitter(WHITE, rng, 25)
        img = woven(int(200 * w), int(200 * h), rng) if rng.random() < 0.6 else _canvas(int(200 * w), int(200 * h), col)
        img = cv2.addWeighted(img, 0.5, _canvas(img.shape[1], img.shape[0], col), 0.5, 0)
        for x in range(0, img.shape[1], max(img.shape[1] // int(rng.integers(3, 8)), 2)):   # the folds of a cloth
            cv2.line(img, (x, 0), (x + int(rng.integers(-5, 6)), img.shape[0] - 1), tuple(int(c * 0.8) for c in col), 2)
        return AssetModel(kind, [Part("box", (w, h, 0.02), (0, 0, 0.01), col, front=_noise_tint(img, rng, 8))],
                          (w, h, 0.02))
    if kind == "appliance":   # a cooker's or a washing machine's control panel: knobs and a small lit display
        w, h = rng.uniform(0.5, 0.9), rng.uniform(0.15, 0.45)
        body = _jitter((30, 30, 30) if rng.random() < 0.5 else (225, 225, 225), rng, 20)
        img = _canvas(int(400 * w), int(400 * h), body)
        n = int(rng.integers(2, 7))
        for k in range(n):
            cx = int(img.shape[1] * (k + 0.5) / (n + 1))
            cv2.circle(img, (cx, img.shape[0] // 2), max(img.shape[0] // 6, 4), _jitter((150, 150, 150), rng, 60), -1,
                       cv2.LINE_AA)
        dx = int(img.shape[1] * n / (n + 1))
        disp = _jitter((200, 120, 30) if rng.random() < 0.5 else (60, 200, 60), rng, 40)
        cv2.rectangle(img, (dx - 5, img.shape[0] // 3), (min(dx + img.shape[1] // 6, img.shape[1] - 3),
                                                          2 * img.shape[0] // 3), (10, 10, 10), -1)
        _text(img[img.shape[0] // 3:2 * img.shape[0] // 3, dx:], f"{int(rng.integers(0, 24)):02d}:{int(rng.integers(0, 60)):02d}",
              0.5, disp, 0.6, 1)
        return AssetModel(kind, [Part("box", (w, h, 0.05), (0, 0, 0.025), body, front=img)], (w, h, 0.05))
    # laptop: an open lid, a bright screen of windows and icons, on a table against the wall
    w = rng.uniform(0.3, 0.4)
    h = w * 0.65
    img = _canvas(int(500 * w), int(500 * h), (25, 25, 25))
    scr = _canvas(img.shape[1] - 16, img.shape[0] - 16, _palette(rng, 1)[0])
    for _ in range(int(rng.integers(2, 6))):
        x0, y0 = int(rng.integers(0, scr.shape[1] // 2)), int(rng.integers(0, scr.shape[0] // 2))
        cv2.rectangle(scr, (x0, y0), (x0 + int(rng.integers(20, scr.shape[1] // 2 + 21)),
                                      y0 + int(rng.integers(15, scr.shape[0] // 2 + 16))), _jitter(WHITE, rng, 30), -1)
    for _ in range(int(rng.integers(3, 10))):
        c = _palette(rng, 1)[0]
        x0, y0 = int(rng.integers(0, scr.shape[1] - 12)), int(rng.integers(0, scr.shape[0] - 12))
        cv2.rectangle(scr, (x0, y0), (x0 + 10, y0 + 10), c, -1)
    img[8:-8, 8:-8] = scr
    return AssetModel(kind, [Part("box", (w, h, 0.01), (0, 0, 0.005), (25, 25, 25), front=img),
                             Part("box", (w, 0.02, 0.22), (0, -h / 2, 0.11), _jitter((150, 150, 150), rng, 40))],
                      (w, h, 0.22))


def build_distractor(kind: str, rng: np.random.Generator) -> AssetModel:
    if kind in CLUTTER_MOUNT:
        return _clutter(kind, rng)
    if kind in HOUSEHOLD_MOUNT:
        return _household(kind, rng)
    if kind == "room_sign":
        img = _canvas(240, 90, _jitter((200, 200, 200), rng, 40))
        _text(img, f"ROOM {rng.integers(1, 400)}", 0.5, _jitter((60, 60, 60), rng, 30), 1.0, 2)
        return AssetModel(kind, [Part("box", (0.24, 0.09, 0.005), (0, 0, 0.0025), WHITE, front=img)], (0.24, 0.09, 0.005))
    if kind == "toilet_sign":
        img = _canvas(150, 150, _jitter((150, 90, 40), rng, 20))
        cv2.circle(img, (50, 40), 12, WHITE, -1)
        cv2.circle(img, (100, 40), 12, WHITE, -1)
        cv2.rectangle(img, (38, 58), (62, 120), WHITE, -1)
        cv2.fillPoly(img, [np.array([[100, 58], [80, 120], [120, 120]])], WHITE)
        return AssetModel(kind, [Part("box", (0.15, 0.15, 0.005), (0, 0, 0.0025), WHITE, front=img)], (0.15, 0.15, 0.005))
    if kind == "light_switch":
        img = _canvas(80, 80, (235, 235, 235))
        cv2.rectangle(img, (30, 20), (50, 60), (200, 200, 200), -1)
        return AssetModel(kind, [Part("box", (0.08, 0.08, 0.012), (0, 0, 0.006), (230, 230, 230), front=img)],
                          (0.08, 0.08, 0.012))
    if kind == "poster":
        w, h = rng.uniform(0.4, 0.7), rng.uniform(0.5, 0.9)
        img = _canvas(200, int(200 * h / w), tuple(int(c) for c in rng.integers(0, 255, 3)))
        for _ in range(6):
            c = tuple(int(v) for v in rng.integers(0, 255, 3))
            x0, y0 = rng.integers(0, 150), rng.integers(0, img.shape[0] - 40)
            cv2.rectangle(img, (int(x0), int(y0)), (int(x0 + rng.integers(20, 80)), int(y0 + rng.integers(10, 60))), c, -1)
        _text(img, str(rng.choice(["WELCOME", "SEMINAR", "NOTICE", "LAB 3"])), 0.15, BLACK, 0.8, 2)
        return AssetModel(kind, [Part("box", (w, h, 0.003), (0, 0, 0.0015), WHITE, front=img)], (w, h, 0.003))
    if kind == "electrical_box":
        w, h = rng.uniform(0.3, 0.45), rng.uniform(0.4, 0.6)
        col = _jitter((150, 150, 150), rng, 30)
        img = _canvas(200, int(200 * h / w), col)
        cv2.rectangle(img, (60, 20), (140, 50), (0, 200, 240), -1)
        _text(img, "ELECTRICAL", 0.12, BLACK, 0.5, 1)
        return AssetModel(kind, [Part("box", (w, h, 0.12), (0, 0, 0.06), col, front=img)], (w, h, 0.12))
    if kind == "ceiling_light":
        s = rng.uniform(0.55, 0.62)
        img = _canvas(120, 120, (250, 250, 250))
        for x in range(10, 120, 20):
            cv2.line(img, (x, 0), (x, 120), (215, 215, 215), 2)
        return AssetModel(kind, [Part("box", (s, s, 0.03), (0, 0, 0.015), (240, 240, 240), front=img)], (s, s, 0.03))
    if kind == "vent":
        img = _canvas(120, 120, (180, 180, 180))
        for y in range(8, 120, 12):
            cv2.line(img, (5, y), (115, y), (90, 90, 90), 3)
        return AssetModel(kind, [Part("box", (0.3, 0.3, 0.02), (0, 0, 0.01), (170, 170, 170), front=img)], (0.3, 0.3, 0.02))
    if kind == "motion_sensor":
        cap = _canvas(64, 64, (240, 240, 240))
        cv2.circle(cap, (32, 32), 18, (200, 200, 200), -1)
        return AssetModel(kind, [Part("cylinder", (0.045, 0.03), (0, 0, 0.015), (235, 235, 235), cap=cap,
                                      side=_canvas(32, 8, (230, 230, 230)), axis="z")], (0.09, 0.09, 0.03))
    raise KeyError(f"unknown distractor {kind!r}; expected one of {', '.join(DISTRACTOR_MOUNT)}")
