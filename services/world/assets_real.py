"""The "real" look of the 15 asset classes: the parts real assets are made of, with gloss and lit panels.

Same local frame and conventions as `assets.py` (z out of the mounting surface, y up along it; the
surface is z = 0). Each builder varies with the seed the way real products vary: the common
standards of signs (ISO 7010 running man, "EXIT" in green and in red, lit and unlit), an
extinguisher's body, shoulder, valve, lever, gauge, hose and horn on a wall bracket, pendent and
concealed sprinklers with a deflector and frame, smoke detectors with vents and an LED, call points
and door releases with their windows, hose reels as a drum or in a cabinet. The parts are boxes,
cylinders, frustums and ellipsoids (`Part.shape`); `_assemble` centres them and computes the extent.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from .assets import (BLACK, BLUE, GREEN, RED, WHITE, AssetModel, Part, _arrow, _canvas, _jitter, _running_man,
                     _text, build_distractor)

SILVER = (190, 192, 196)
BRASS = (60, 150, 200)
YELLOW = (30, 210, 240)


def _u(rng, a, b) -> float:
    return float(rng.uniform(a, b))


def _part_bounds(p: Part) -> tuple[np.ndarray, np.ndarray]:
    if p.shape == "box":
        half = np.asarray(p.size, np.float64) / 2
    elif p.shape == "sphere":
        half = np.asarray(p.size, np.float64)
    else:
        r = max(p.size[0], p.size[2]) if p.shape == "frustum" else p.size[0]
        length = p.size[1]
        half = {"z": np.array([r, r, length / 2]), "y": np.array([r, length / 2, r]),
                "x": np.array([length / 2, r, r])}[p.axis]
    c = np.asarray(p.offset, np.float64)
    return c - half, c + half


def _assemble(cls: str, parts: list[Part]) -> AssetModel:
    """Centre the parts in x and y (the asset's reference point), keep z >= 0 (the surface), set the extent."""
    lo = np.min([_part_bounds(p)[0] for p in parts], axis=0)
    hi = np.max([_part_bounds(p)[1] for p in parts], axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -min(lo[2], 0.0)])
    for p in parts:
        p.offset = tuple(float(v) for v in np.asarray(p.offset) + shift)
    ext = hi - lo
    return AssetModel(cls, parts, (float(ext[0]), float(ext[1]), float(hi[2] + shift[2])))


def _bold(img, text, y_frac, colour, thick=None):
    h, w = img.shape[:2]
    font = cv2.FONT_HERSHEY_DUPLEX
    thick = thick or max(2, h // 12)
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, thick)
    s = min(0.86 * w / max(tw, 1), 0.6 * h / max(th, 1))
    (tw, th), _ = cv2.getTextSize(text, font, s, thick)
    cv2.putText(img, text, (int((w - tw) / 2), int(y_frac * h + th / 2)), font, s, colour, thick, cv2.LINE_AA)


def _grime(img, rng, amount=6.0):
    """Print and material variation: low-frequency tint plus fine grain."""
    h, w = img.shape[:2]
    low = cv2.resize(rng.normal(0, amount, (4, 4)).astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    grain = rng.normal(0, amount / 3, (h, w)).astype(np.float32)
    return np.clip(img.astype(np.float32) + (low + grain)[..., None], 0, 255).astype(np.uint8)


# --- signs -----------------------------------------------------------------------------------------
def _exit_panel(rng, W, H):
    style = str(rng.choice(["iso", "iso_text", "exit_green", "exit_green", "exit_red", "exit_green_on_white"]))
    green = _jitter(GREEN, rng, 25)
    if style in ("iso", "iso_text"):
        img = _canvas(W, H, green)
        mirror = bool(rng.integers(2))
        man_x = 0.62 if mirror else 0.38
        door_x0 = 0.08 if mirror else 0.74
        cv2.rectangle(img, (int(door_x0 * W), int(0.14 * H)), (int((door_x0 + 0.18) * W), int(0.86 * H)), WHITE, -1)
        cv2.rectangle(img, (int((door_x0 + 0.03) * W), int(0.2 * H)), (int((door_x0 + 0.15) * W), int(0.86 * H)),
                      green, -1)
        _running_man(img, man_x * W, 0.55 * H, 0.72 * H, WHITE, mirror)
        if style == "iso_text":
            cv2.rectangle(img, (0, int(0.8 * H)), (W, H), WHITE, -1)
            _bold(img, str(rng.choice(["EXIT", "FIRE EXIT", "KELUAR", "SORTIE"])), 0.9, green, 2)
        else:
            ax = 0.16 if not mirror else 0.84
            _arrow(img, (ax + 0.1) * W if not mirror else (ax - 0.1) * W, 0.5 * H, ax * W - (0.06 * W if not mirror
                   else -0.06 * W), WHITE, max(3, H // 14))
    elif style == "exit_green":
        img = _canvas(W, H, green)
        _bold(img, "EXIT", 0.5, WHITE)
        if rng.random() < 0.4:
            _arrow(img, 0.95 * W, 0.85 * H, 0.8 * W, WHITE, 3)
    elif style == "exit_red":
        img = _canvas(W, H, WHITE if rng.random() < 0.7 else BLACK)
        _bold(img, "EXIT", 0.5, _jitter(RED, rng, 20))
    else:
        img = _canvas(W, H, WHITE)
        _bold(img, "EXIT", 0.5, green)
    if rng.random() < 0.5:
        cv2.rectangle(img, (2, 2), (W - 3, H - 3), WHITE if style != "exit_green_on_white" else green, 3)
    return img


def exit_sign(rng):
    w = _u(rng, 0.3, 0.45)
    h = w * _u(rng, 0.35, 0.5)
    img = _grime(_exit_panel(rng, 320, int(320 * h / w)), rng, 4)
    lit = rng.random() < 0.65
    depth = _u(rng, 0.02, 0.07)
    housing = WHITE if rng.random() < 0.5 else (SILVER if rng.random() < 0.6 else BLACK)
    parts = [Part("box", (w + 0.02, h + 0.02, depth), (0, 0, depth / 2), _jitter(housing, rng, 10), gloss=0.3),
             Part("box", (w, h, 0.004), (0, 0, depth + 0.002), WHITE, front=img,
                  emissive=_u(rng, 1.05, 1.45) if lit else 0.0, gloss=0.35)]
    return _assemble("fire_exit_sign", parts)


def door_sign(rng):
    round_ = rng.random() < 0.3
    if round_:
        s = _u(rng, 0.1, 0.2)
        img = _canvas(200, 200, WHITE)
        cv2.circle(img, (100, 100), 96, _jitter(BLUE, rng, 20), -1)
        _text(img, "FIRE DOOR", 0.38, WHITE, 0.75, 2)
        _text(img, str(rng.choice(["KEEP SHUT", "KEEP LOCKED"])), 0.62, WHITE, 0.75, 2)
        w, h = s, s
    else:
        w = _u(rng, 0.15, 0.32)
        h = w * _u(rng, 0.3, 0.5)
        bg = _jitter(BLUE, rng, 20) if rng.random() < 0.7 else WHITE
        fg = WHITE if bg != WHITE else _jitter(RED if rng.random() < 0.5 else BLUE, rng, 15)
        img = _canvas(300, int(300 * h / w), bg)
        _bold(img, "FIRE DOOR", 0.32, fg, 2)
        _bold(img, str(rng.choice(["KEEP SHUT", "KEEP LOCKED", "KEEP CLEAR", "SHUT"])), 0.72, fg, 2)
    return _assemble("fire_door_sign", [Part("box", (w, h, 0.003), (0, 0, 0.0015), WHITE, front=_grime(img, rng, 4),
                                             gloss=0.3)])


def equipment_sign(rng):
    s = _u(rng, 0.15, 0.3)
    red = _jitter(RED, rng, 20)
    img = _canvas(200, 200, red)
    kind = int(rng.integers(4))
    if kind == 0:  # F001 extinguisher
        cv2.rectangle(img, (82, 62), (118, 172), WHITE, -1)
        cv2.ellipse(img, (100, 62), (18, 10), 0, 180, 360, WHITE, -1)
        cv2.rectangle(img, (93, 38), (107, 54), WHITE, -1)
        cv2.line(img, (107, 44), (146, 66), WHITE, 6)
        cv2.line(img, (80, 70), (60, 130), WHITE, 5)
    elif kind == 1:  # F002 hose reel
        cv2.circle(img, (95, 95), 55, WHITE, 9)
        cv2.circle(img, (95, 95), 32, WHITE, 7)
        cv2.line(img, (95, 150), (165, 172), WHITE, 7)
    elif kind == 2:  # F005 alarm call point
        cv2.rectangle(img, (50, 50), (150, 150), WHITE, 8)
        cv2.circle(img, (100, 100), 22, WHITE, -1)
        cv2.line(img, (150, 60), (180, 35), WHITE, 5)
    else:
        _bold(img, "FIRE", 0.33, WHITE, 3)
        _bold(img, str(rng.choice(["ALARM", "HOSE", "POINT", "EXT."])), 0.7, WHITE, 3)
    if rng.random() < 0.4:
        cv2.rectangle(img, (3, 3), (196, 196), WHITE, 4)
    w, h = (s, s) if rng.random() < 0.6 else (s, s * 1.5)
    if h > w:
        tall = _canvas(200, 300, red)
        tall[:200] = img
        _bold(tall[200:], str(rng.choice(["FIRE EXTINGUISHER", "FIRE HOSE REEL", "FIRE ALARM"])), 0.5, WHITE, 2)
        img = tall
    return _assemble("fire_equipment_sign", [Part("box", (w, h, 0.003), (0, 0, 0.0015), WHITE,
                                                  front=_grime(img, rng, 4), gloss=0.3)])


# --- manual devices ----------------------------------------------------------------------------------
def _manual_box(cls, rng, body, window_text, icon):
    s = _u(rng, 0.085, 0.1)
    depth = _u(rng, 0.04, 0.065)
    img = _canvas(160, 160, body)
    m = int(rng.integers(26, 36))
    cv2.rectangle(img, (m, m), (160 - m, 160 - m), _jitter(WHITE, rng, 10), -1)
    cv2.rectangle(img, (m, m), (160 - m, 160 - m), (110, 110, 110), 2)
    icon(img, m)
    _text(img, window_text, 0.1, WHITE, 0.45, 1)
    return _assemble(cls, [
        Part("box", (s + 0.006, s + 0.006, 0.012), (0, 0, 0.006), _jitter(body, rng, 10), gloss=0.4),
        Part("box", (s, s, depth), (0, 0, 0.012 + depth / 2), body, front=_grime(img, rng, 5), gloss=0.6)])


def call_point(rng):
    def icon(img, m):
        c = 80
        cv2.polylines(img, [np.array([[c - 20, c + 18], [c - 20, c - 6], [c, c - 22], [c + 20, c - 6],
                                      [c + 20, c + 18]])], True, BLACK, 3)
        cv2.fillPoly(img, [np.array([[c - 6, c + 16], [c, c - 2], [c + 6, c + 16]])], BLACK)
    return _manual_box("fire_call_point", rng, _jitter(RED, rng, 12),
                       str(rng.choice(["PUSH HERE", "BREAK GLASS", "FIRE", "PRESS HERE"])), icon)


def door_release(rng):
    body = _jitter(GREEN, rng, 12) if rng.random() < 0.85 else _jitter(YELLOW, rng, 12)

    def icon(img, m):
        cv2.rectangle(img, (62, 52), (98, 108), GREEN, 3)
        cv2.circle(img, (92, 80), 4, GREEN, -1)
        _text(img, "PUSH", 0.75, GREEN, 0.45, 1)
    return _manual_box("emergency_door_release", rng, body,
                       str(rng.choice(["EMERGENCY DOOR RELEASE", "EXIT", "DOOR RELEASE"])), icon)


def lift_switch(rng):
    w, h = _u(rng, 0.09, 0.14), _u(rng, 0.1, 0.16)
    plate = _jitter(SILVER, rng, 10) if rng.random() < 0.6 else _jitter((40, 40, 40), rng, 8)
    img = _canvas(140, int(140 * h / w), plate)
    H = img.shape[0]
    cv2.rectangle(img, (8, 8), (132, int(0.38 * H)), _jitter(RED, rng), -1)
    _text(img, str(rng.choice(["FIREFIGHTING", "FIRE SERVICE", "FIREMAN"])), 0.15, WHITE, 0.42, 1)
    _text(img, "LIFT", 0.3, WHITE, 0.5, 1)
    cv2.circle(img, (70, int(0.7 * H)), 20, (120, 120, 120), 2)
    return _assemble("firefighting_lift_switch", [
        Part("box", (w, h, 0.008), (0, 0, 0.004), plate, front=_grime(img, rng, 3), gloss=0.7),
        Part("cylinder", (0.012, 0.012), (0, -0.2 * h, 0.014), SILVER, cap=_canvas(16, 16, (60, 60, 60)),
             side=_canvas(16, 8, SILVER), axis="z", gloss=0.9),
        Part("box", (0.012, 0.004, 0.006), (0, -0.2 * h, 0.022), BLACK)])


def alarm(rng):
    red = _jitter(RED, rng)
    r = _u(rng, 0.06, 0.1)
    if rng.random() < 0.6:  # bell: a dome on a base, a striker below
        dome = _canvas(64, 64, red)
        return _assemble("fire_alarm", [
            Part("cylinder", (0.35 * r, 0.03), (0, 0, 0.015), red, cap=_canvas(16, 16, red), side=_canvas(16, 8, red),
                 axis="z", gloss=0.5),
            Part("sphere", (r, r, 0.55 * r), (0, 0, 0.03), red, side=_grime(dome, rng, 5), gloss=0.85),
            Part("box", (0.018, 0.03, 0.018), (0, -r - 0.008, 0.03), (60, 60, 60), gloss=0.5)])
    # sounder / beacon: a base and a lens
    base = _canvas(128, 128, red)
    for rr in range(20, 60, 10):
        cv2.circle(base, (64, 64), rr, (20, 20, 150), 2)
    lens = _jitter((50, 50, 230) if rng.random() < 0.6 else (210, 210, 215), rng, 15)
    return _assemble("fire_alarm", [
        Part("cylinder", (r, 0.05), (0, 0, 0.025), red, cap=_grime(base, rng, 5), side=_canvas(32, 8, red), axis="z",
             gloss=0.5),
        Part("sphere", (0.45 * r, 0.45 * r, 0.35 * r), (0, 0, 0.05), lens, side=_canvas(16, 16, lens), gloss=0.9,
             emissive=_u(rng, 1.1, 1.4) if rng.random() < 0.2 else 0.0)])


# --- cylinders: extinguishers, hose reels ----------------------------------------------------------------
def extinguisher(rng):
    r = _u(rng, 0.065, 0.09)
    h = _u(rng, 0.38, 0.58)
    kind = str(rng.choice(["CO2", "FOAM", "POWDER", "WATER", "WET CHEMICAL"]))
    band = {"CO2": BLACK, "FOAM": (150, 225, 245), "POWDER": (200, 110, 40), "WATER": _jitter(RED, rng),
            "WET CHEMICAL": (40, 200, 240)}[kind]
    body = _jitter(RED, rng, 22) if rng.random() < 0.88 else SILVER
    side = _canvas(256, 256, body)
    lab_w = int(rng.integers(70, 110))
    c0 = 64  # the label faces out of the wall (column 1/4 of the unwrapped side)
    top, bot = int(rng.integers(50, 90)), int(rng.integers(170, 215))
    cv2.rectangle(side, (c0 - lab_w // 2, top), (c0 + lab_w // 2, bot), _jitter((225, 235, 240), rng, 12), -1)
    cv2.rectangle(side, (c0 - lab_w // 2, top), (c0 + lab_w // 2, top + 24), band, -1)
    _text(side[top:bot, c0 - lab_w // 2:c0 + lab_w // 2], kind, 0.35, BLACK, 0.5, 1)
    for k in range(4):
        y = top + 60 + 16 * k
        if y < bot - 8:
            cv2.line(side, (c0 - lab_w // 2 + 8, y), (c0 + lab_w // 2 - 8, y), (90, 90, 90), 1)
    side = _grime(side, rng, 5)
    zc = r + 0.02
    metal = BLACK if rng.random() < 0.6 else SILVER
    gauge = _canvas(32, 32, WHITE)
    cv2.ellipse(gauge, (16, 16), (12, 12), 0, 200, 340, (40, 180, 40), 3)
    y_top = h / 2
    parts = [
        Part("box", (0.05, 0.16, 0.012), (0, 0.1 * h, 0.006), (45, 45, 45), gloss=0.4),            # wall bracket
        Part("cylinder", (r, h), (0, 0, zc), body, cap=_canvas(32, 32, body), side=side, axis="y", gloss=0.75),
        Part("sphere", (r, 0.42 * r, r), (0, y_top, zc), body, side=_canvas(32, 32, body), gloss=0.75),  # shoulder
        Part("cylinder", (0.28 * r, 0.05), (0, y_top + 0.42 * r + 0.02, zc), metal, cap=_canvas(16, 16, metal),
             side=_canvas(16, 8, metal), axis="y", gloss=0.8),                                          # neck/valve
        Part("box", (0.06, 0.035, 0.04), (0, y_top + 0.42 * r + 0.06, zc), metal, gloss=0.8),           # valve head
        Part("box", (0.14, 0.012, 0.03), (0.03, y_top + 0.42 * r + 0.085, zc), _jitter(BLACK, rng, 10), gloss=0.6),
        Part("box", (0.11, 0.01, 0.026), (0.02, y_top + 0.42 * r + 0.065, zc - 0.005), (50, 50, 50), gloss=0.5),
        Part("box", (0.006, 0.006, 0.02), (-0.01, y_top + 0.42 * r + 0.075, zc + 0.022), YELLOW),    # pin
        Part("cylinder", (0.009, 0.7 * h), (-(r + 0.012), y_top - 0.42 * h, zc), BLACK, cap=_canvas(8, 8, BLACK),
             side=_canvas(16, 16, BLACK), axis="y", gloss=0.3),                                          # hose
    ]
    if kind != "CO2":
        parts.append(Part("cylinder", (0.016, 0.01), (0, y_top + 0.42 * r + 0.06, zc + 0.025), SILVER, cap=gauge,
                          side=_canvas(16, 8, SILVER), axis="z", gloss=0.9))
        parts.append(Part("cylinder", (0.012, 0.05), (-(r + 0.012), y_top - 0.8 * h, zc), BLACK,
                          cap=_canvas(8, 8, BLACK), side=_canvas(8, 8, BLACK), axis="y"))
    else:
        parts.append(Part("frustum", (0.04, 0.14, 0.013), (-(r + 0.03), y_top - 0.85 * h, zc), BLACK,
                          cap=_canvas(8, 8, (30, 30, 30)), side=_canvas(16, 16, BLACK), axis="y", gloss=0.4))
    return _assemble("fire_extinguisher", parts)


def hose_reel(rng):
    red = _jitter(RED, rng)
    if rng.random() < 0.35:  # in a cabinet with a glazed door
        w, h = _u(rng, 0.6, 0.8), _u(rng, 0.6, 0.85)
        img = _canvas(300, int(300 * h / w), red)
        H = img.shape[0]
        cv2.rectangle(img, (20, 20), (280, H - 60), (60, 40, 60), -1)
        cv2.circle(img, (150, (H - 40) // 2), min(110, (H - 80) // 2), (30, 30, 150), -1)
        for rr in range(40, min(110, (H - 80) // 2), 10):
            cv2.circle(img, (150, (H - 40) // 2), rr, (20, 20, 120), 3)
        cv2.line(img, (30, 30), (120, 90), (200, 200, 210), 2)   # reflection on the glass
        _text(img, "FIRE HOSE REEL", (H - 30) / H, WHITE, 0.9, 2)
        return _assemble("fire_hose_reel", [Part("box", (w, h, _u(rng, 0.18, 0.28)), (0, 0, 0.12), red,
                                                 front=_grime(img, rng, 5), gloss=0.5)])
    R = _u(rng, 0.24, 0.33)
    depth = _u(rng, 0.1, 0.17)
    hose = _jitter(RED if rng.random() < 0.6 else (40, 40, 40), rng, 15)
    cap = _canvas(256, 256, red)
    cv2.circle(cap, (128, 128), 124, hose, -1)
    for rr in range(40, 124, 11):
        cv2.circle(cap, (128, 128), rr, tuple(max(0, c - 50) for c in hose), 3)
    cv2.circle(cap, (128, 128), 34, SILVER, -1)
    cv2.circle(cap, (128, 128), 12, (80, 80, 80), -1)
    side = _canvas(128, 32, hose)
    for x in range(0, 128, 8):
        cv2.line(side, (x, 0), (x, 31), tuple(max(0, c - 60) for c in hose), 2)
    return _assemble("fire_hose_reel", [
        Part("box", (0.12, 0.3, 0.02), (0, 0, 0.01), red, gloss=0.5),                                # bracket
        Part("cylinder", (0.03, 0.06), (0, 0, 0.05), SILVER, cap=_canvas(16, 16, SILVER), side=_canvas(16, 8, SILVER),
             axis="z", gloss=0.8),                                                                     # spindle
        Part("cylinder", (R, depth), (0, 0, 0.08 + depth / 2), red, cap=_grime(cap, rng, 5), side=side, axis="z",
             gloss=0.45),
        Part("box", (0.03, 0.03, 0.16), (R * 0.9, -R * 0.7, 0.08), SILVER, gloss=0.8),                  # guide
        Part("frustum", (0.02, 0.14, 0.01), (R * 0.9, -R * 0.7 - 0.09, 0.16), BLACK, cap=_canvas(8, 8, BLACK),
             side=_canvas(8, 8, BLACK), axis="y", gloss=0.4)])                                        # nozzle


def blanket(rng):
    w, h = _u(rng, 0.24, 0.32), _u(rng, 0.26, 0.36)
    shell = WHITE if rng.random() < 0.6 else _jitter(RED, rng)
    ink = _jitter(RED, rng) if shell == WHITE else WHITE
    img = _canvas(200, int(200 * h / w), shell)
    H = img.shape[0]
    if shell == WHITE:
        cv2.rectangle(img, (0, 0), (200, int(0.25 * H)), ink, -1)
    _bold(img, "FIRE", 0.45, ink, 3)
    _bold(img, "BLANKET", 0.62, ink, 3)
    cv2.rectangle(img, (60, int(0.72 * H)), (140, int(0.8 * H)), ink, 2)
    return _assemble("fire_blanket", [
        Part("box", (w, h, _u(rng, 0.05, 0.08)), (0, 0, 0.035), shell, front=_grime(img, rng, 5), gloss=0.3),
        Part("box", (0.03, 0.1, 0.01), (-0.25 * w, -h / 2 - 0.03, 0.07), BLACK),
        Part("box", (0.03, 0.1, 0.01), (0.25 * w, -h / 2 - 0.03, 0.07), BLACK)])


def hidden_equipment(rng):
    w, h = _u(rng, 0.5, 0.8), _u(rng, 0.6, 1.0)
    base = _jitter((200, 205, 210), rng, 25) if rng.random() < 0.7 else _jitter(RED, rng)
    img = _canvas(300, int(300 * h / w), base)
    H = img.shape[0]
    cv2.rectangle(img, (4, 4), (295, H - 5), (110, 110, 110), 2)
    y0 = int(rng.uniform(0.08, 0.5) * H)
    label = _jitter(RED, rng) if base[2] < 150 else WHITE
    cv2.rectangle(img, (30, y0), (270, y0 + int(0.16 * H)), label, -1)
    _text(img, str(rng.choice(["FIRE HOSE REEL", "FIRE EQUIPMENT", "EXTINGUISHER INSIDE", "FIRE HYDRANT"])),
          (y0 + 0.08 * H) / H, WHITE if label != WHITE else RED, 0.9, 2)
    return _assemble("hidden_fire_equipment", [
        Part("box", (w, h, 0.03), (0, 0, 0.015), base, front=_grime(img, rng, 5), gloss=0.3),
        Part("box", (0.02, 0.12, 0.02), (0.42 * w, 0, 0.04), SILVER, gloss=0.9)])       # handle


# --- ceiling devices -------------------------------------------------------------------------------------
def emergency_light(rng):
    if rng.random() < 0.3:  # twin spot: a box with two lamp heads
        w = _u(rng, 0.28, 0.36)
        body = _jitter(WHITE, rng, 12)
        lamp_cap = _canvas(32, 32, (250, 250, 250))
        e = _u(rng, 1.1, 1.4) if rng.random() < 0.3 else 0.0
        return _assemble("emergency_light", [
            Part("box", (w, 0.12, 0.08), (0, 0, 0.04), body, gloss=0.4),
            Part("frustum", (0.03, 0.07, 0.045), (-0.3 * w, -0.02, 0.115), body, cap=lamp_cap, side=_canvas(16, 8, body),
                 axis="z", gloss=0.5, emissive=e),
            Part("frustum", (0.03, 0.07, 0.045), (0.3 * w, -0.02, 0.115), body, cap=lamp_cap, side=_canvas(16, 8, body),
                 axis="z", gloss=0.5, emissive=e),
            Part("sphere", (0.004, 0.004, 0.003), (0.0, -0.04, 0.08), (40, 200, 40), side=_canvas(4, 4, (40, 200, 40)),
                 emissive=1.2)])
    w = _u(rng, 0.28, 0.42)
    h = w * _u(rng, 0.3, 0.45)
    depth = _u(rng, 0.04, 0.07)
    body = _jitter((232, 236, 238), rng, 10)
    diff = _canvas(240, int(240 * h / w), (250, 250, 250))
    H = diff.shape[0]
    cv2.rectangle(diff, (0, 0), (239, H - 1), (205, 205, 205), 4)
    if rng.random() < 0.4:
        _running_man(diff, 120, H * 0.55, H * 0.6, _jitter(GREEN, rng, 20))
    lit = rng.random() < 0.4
    return _assemble("emergency_light", [
        Part("box", (w, h, depth), (0, 0, depth / 2), body, gloss=0.3),
        Part("box", (0.85 * w, 0.7 * h, 0.01), (0, 0, depth + 0.005), WHITE, front=diff, gloss=0.4,
             emissive=_u(rng, 1.1, 1.4) if lit else 0.0),
        Part("sphere", (0.004, 0.004, 0.003), (0.4 * w, -0.4 * h, depth), (40, 200, 40), side=_canvas(4, 4, (40, 200, 40)),
             emissive=1.2)])


def smoke_detector(rng, version: int = 1):
    if version >= 2 and rng.random() < 0.5:
        return _low_profile_detector(rng)
    r = _u(rng, 0.045, 0.065)
    body = _jitter((232, 236, 236), rng, 14)
    vents = _canvas(128, 32, body)
    for x in range(0, 128, 6):
        cv2.line(vents, (x, 8), (x, 24), tuple(max(0, c - 110) for c in body), 2)
    cap = _canvas(128, 128, body)
    for rr in (50, 34):
        cv2.circle(cap, (64, 64), rr, tuple(max(0, c - 35) for c in body), 2)
    led = (30, 30, 230) if rng.random() < 0.7 else (40, 200, 40)
    return _assemble("smoke_detector", [
        Part("cylinder", (r + 0.01, 0.01), (0, 0, 0.005), body, cap=_canvas(32, 32, body), side=_canvas(16, 8, body),
             axis="z", gloss=0.3),                                                                           # base
        Part("frustum", (r, _u(rng, 0.025, 0.04), 0.82 * r), (0, 0, 0.03), body, cap=_grime(cap, rng, 4),
             side=vents, axis="z", gloss=0.3),
        Part("sphere", (0.7 * r, 0.7 * r, 0.012), (0, 0, 0.048), body, side=_canvas(16, 16, body), gloss=0.4),
        Part("sphere", (0.004, 0.004, 0.003), (0.6 * r, 0, 0.043), led, side=_canvas(4, 4, led),
             emissive=1.3 if rng.random() < 0.5 else 0.0, gloss=0.8)])


def _low_profile_detector(rng):
    """The smooth low dome most homes and many offices have (the shared flat's one): a white disc 10-14 cm across
    and 2.4-3.4 cm deep, with a faint rim and, on some, faint vent slits, and a small LED; the vented style above is
    what the real look drew before asset version 2."""
    r = _u(rng, 0.05, 0.07)
    body = _jitter((236, 238, 238), rng, 10)
    faint = tuple(max(0, c - int(rng.integers(8, 22))) for c in body)
    cap = _canvas(128, 128, body)
    cv2.circle(cap, (64, 64), int(rng.integers(44, 58)), faint, 2)
    if rng.random() < 0.5:   # a faint ring of vent slits
        for k in range(24):
            a = 2 * np.pi * k / 24
            p0 = (int(64 + 30 * np.cos(a)), int(64 + 30 * np.sin(a)))
            p1 = (int(64 + 38 * np.cos(a)), int(64 + 38 * np.sin(a)))
            cv2.line(cap, p0, p1, faint, 1)
    depth = _u(rng, 0.012, 0.022)
    led = (30, 30, 230) if rng.random() < 0.7 else (40, 200, 40)
    return _assemble("smoke_detector", [
        Part("cylinder", (r, 0.012), (0, 0, 0.006), body, cap=_grime(cap, rng, 3), side=_canvas(16, 8, faint),
             axis="z", gloss=_u(rng, 0.2, 0.4)),                                                          # base
        Part("sphere", (0.85 * r, 0.85 * r, depth), (0, 0, 0.012), body, side=_grime(_canvas(64, 64, body), rng, 3),
             gloss=_u(rng, 0.2, 0.4)),                                                                     # dome
        Part("sphere", (0.003, 0.003, 0.002), (0.55 * r, 0, 0.012 + 0.5 * depth), led, side=_canvas(4, 4, led),
             emissive=1.3 if rng.random() < 0.4 else 0.0, gloss=0.8)])


def sprinkler(rng):
    finish = BRASS if rng.random() < 0.5 else (SILVER if rng.random() < 0.6 else WHITE)
    plate = _jitter(WHITE if rng.random() < 0.6 else finish, rng, 8)
    disc = _canvas(32, 32, plate)
    if rng.random() < 0.25:  # concealed: a flat cover plate
        r = _u(rng, 0.035, 0.045)
        return _assemble("sprinkler", [Part("cylinder", (r, 0.008), (0, 0, 0.004), plate, cap=_grime(
            _canvas(64, 64, plate), rng, 3), side=_canvas(16, 8, plate), axis="z", gloss=0.5)])
    defl = _canvas(64, 64, finish)
    for a in range(0, 360, 24):
        cv2.line(defl, (32, 32), (int(32 + 30 * math.cos(math.radians(a))), int(32 + 30 * math.sin(math.radians(a)))),
                 (40, 40, 40), 2)
    bulb = (30, 30, 220) if rng.random() < 0.7 else (30, 140, 240)
    L = _u(rng, 0.045, 0.06)
    rd = _u(rng, 0.016, 0.024)
    return _assemble("sprinkler", [
        Part("cylinder", (_u(rng, 0.028, 0.04), 0.006), (0, 0, 0.003), plate, cap=disc, side=_canvas(16, 8, plate),
             axis="z", gloss=0.6),                                                                   # escutcheon
        Part("cylinder", (0.009, 0.02), (0, 0, 0.016), finish, cap=_canvas(8, 8, finish), side=_canvas(8, 8, finish),
             axis="z", gloss=0.9),                                                                   # body
        Part("box", (0.004, 0.005, L - 0.02), (-0.011, 0, 0.016 + L / 2), finish, gloss=0.9),        # frame arms
        Part("box", (0.004, 0.005, L - 0.02), (0.011, 0, 0.016 + L / 2), finish, gloss=0.9),
        Part("sphere", (0.0035, 0.0035, 0.009), (0, 0, 0.006 + L / 2 + 0.008), bulb, side=_canvas(4, 4, bulb),
             gloss=0.9),                                                                              # glass bulb
        Part("cylinder", (rd, 0.0025), (0, 0, L), finish, cap=defl, side=_canvas(8, 4, finish), axis="z",
             gloss=0.9)])                                                                              # deflector


def piping(rng):
    length = _u(rng, 2.0, 4.0)
    r = _u(rng, 0.035, 0.06)
    red = _jitter(RED, rng)
    side = _canvas(64, 256, red)
    if rng.random() < 0.5:
        for y in range(20, 256, 64):
            cv2.rectangle(side, (0, y), (64, y + 6), WHITE, -1)
    drop = _u(rng, 0.1, 0.3)
    parts = [Part("cylinder", (r, length), (0, 0, drop), red, cap=_canvas(16, 16, red), side=_grime(side, rng, 5),
                  axis="x", gloss=0.5)]
    for x in np.arange(-length / 2 + 0.3, length / 2 - 0.2, _u(rng, 0.9, 1.5)):
        parts.append(Part("cylinder", (r * 1.25, 0.05), (float(x), 0, drop), red, cap=_canvas(8, 8, red),
                          side=_canvas(8, 8, red), axis="x", gloss=0.5))                              # coupling
        parts.append(Part("box", (0.01, 0.01, drop - r), (float(x) + 0.1, 0, (drop - r) / 2), (90, 90, 90)))  # hanger
    return _assemble("piping_system", parts)


BUILDERS = {
    "fire_extinguisher": extinguisher, "fire_exit_sign": exit_sign, "fire_door_sign": door_sign,
    "fire_alarm": alarm, "emergency_light": emergency_light, "smoke_detector": smoke_detector,
    "fire_hose_reel": hose_reel, "piping_system": piping, "sprinkler": sprinkler,
    "fire_call_point": call_point, "emergency_door_release": door_release, "fire_blanket": blanket,
    "fire_equipment_sign": equipment_sign, "firefighting_lift_switch": lift_switch,
    "hidden_fire_equipment": hidden_equipment,
}


# The real look's asset models by version (render.asset_version): 1, as drawn since session 12; 2 adds the low-profile
# smooth smoke detector (half of them; data v7). A builder not named here is the same in every version.
ASSET_VERSIONS = (1, 2)
VERSIONED = {"smoke_detector"}


def build_real(cls: str, rng: np.random.Generator, version: int = 1) -> AssetModel:
    """A varied model of class `cls` in the "real" look (its `version`: ASSET_VERSIONS)."""
    return BUILDERS[cls](rng, version) if cls in VERSIONED else BUILDERS[cls](rng)


def build_distractor_real(kind: str, rng: np.random.Generator) -> AssetModel:
    """The classic distractors, lit and glossy where real ones are (ceiling lights shine)."""
    m = build_distractor(kind, rng)
    for p in m.parts:
        p.gloss = 0.3
        if kind == "ceiling_light" and rng.random() < 0.85:
            p.emissive = _u(rng, 1.05, 1.35)
        if kind == "laptop" and p.front is not None and rng.random() < 0.7:   # its screen on
            p.gloss, p.emissive = 0.6, _u(rng, 0.9, 1.2)
        if kind == "screen":    # a television that is on glows like a lit sign
            p.gloss = 0.6
            p.emissive = _u(rng, 0.9, 1.2) if rng.random() < 0.6 else 0.0
    return m
