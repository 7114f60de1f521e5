"""Write scenes/case-one.yaml and scenes/case-two.yaml: the paper's two case studies (§4.1) in the
benchmark world, with Table 5's and Table 6's classes and per-class counts.

    python tools/make_reference_scenes.py

case-one: a close-loop corridor of 136.76 m² (24 m x 11.48 m outside, 2.2 m wide), camera 1.6 m,
38 assets of 6 types (extinguishers in pairs 0.5 m apart, as in the paper's Fig. 17a).
case-two: a loop corridor of 394.06 m² (52 m x 31.81 m outside, 2.5 m wide), camera 1.75 m,
134 assets of 10 types (Table 6's GT column; the text's "124" does not match it), with many ceiling
sprinklers and smoke detectors.

Both use the classic look: flat colours and multi-octave noise textures on every wall, rich in SIFT features
(what got SfM working at all). Real corridors are mostly plain paint, so each also comes as `*-plain`: the
same building, walk and assets in the "real" look (lights with fall-off, a consumer camera) with plain painted
walls (wall_texture 0), where SfM has only doors, signs, fixtures and the assets themselves to hold on to;
and as `*-plain-floor`: plain walls over a textured floor (vinyl, tiles: floor_texture 1).
"""
from __future__ import annotations

import pathlib

import numpy as np
import yaml

ROOT = pathlib.Path(__file__).resolve().parent.parent


def ring_points(L, D, w, n, rng, offset=0.0, inset=0.8):
    """n positions spread around the corridor ring: (x, y, side), side = which wall/ceiling line."""
    half = w / 2
    sides = [("S", L - 2 * inset), ("E", D - 2 * inset), ("N", L - 2 * inset), ("W", D - 2 * inset)]
    total = sum(s[1] for s in sides)
    out = []
    for k in range(n):
        s = ((k + 0.5 + offset + rng.uniform(-0.25, 0.25)) / n * total) % total
        for name, length in sides:
            if s <= length:
                break
            s -= length
        if name == "S":
            out.append((inset + s, half, name))
        elif name == "E":
            out.append((L - half, inset + s, name))
        elif name == "N":
            out.append((L - inset - s, D - half, name))
        else:
            out.append((half, D - inset - s, name))
    return out


def wall_pos(x, y, side, w, outer: bool, L=None, D=None):
    """A point just off the outer (or inner) wall of a corridor side, with the facing into the corridor.
    In a corner square of the loop there is no inner wall (only the far side of the loop behind it):
    there the outer wall is used."""
    half = w / 2
    if not outer and L is not None:
        along = x if side in ("S", "N") else y
        outer = not (w <= along <= (L if side in ("S", "N") else D) - w)
    d = half - 0.05
    if side == "S":
        return [x, y - d, None, 90.0] if outer else [x, y + d, None, -90.0]
    if side == "N":
        return [x, y + d, None, -90.0] if outer else [x, y - d, None, 90.0]
    if side == "E":
        return [x + d, y, None, 180.0] if outer else [x - d, y, None, 0.0]
    return [x - d, y, None, 0.0] if outer else [x + d, y, None, 180.0]


def wall_asset(cls, x, y, side, w, z, outer, rng, L=None, D=None):
    px, py, _, facing = wall_pos(x, y, side, w, outer, L, D)
    return {"class": cls, "position_m": [round(px, 3), round(py, 3), round(z, 3)], "facing_deg": facing}


def scene(name, L, D, w, H, cam_h, counts, seed, spacing, resolution, rooms, ceiling_rows=None):
    rng = np.random.default_rng(seed)
    half = w / 2
    assets = []
    for k, (cls, n) in enumerate(counts.items()):
        if cls in ("smoke_detector", "sprinkler", "emergency_light", "piping_system"):
            for x, y, side in ring_points(L, D, w, n, rng, offset=0.13 * k):
                if cls == "piping_system":
                    facing = 0.0 if side in ("S", "N") else 90.0
                else:
                    facing = 0.0
                jitter = rng.uniform(-0.3, 0.3) if cls == "sprinkler" else 0.0
                if side in ("S", "N"):
                    y = y + jitter
                else:
                    x = x + jitter
                assets.append({"class": cls, "position_m": [round(x, 3), round(y, 3), H - 0.1],
                               "facing_deg": facing})
            continue
        if cls == "fire_extinguisher":  # in pairs 0.5 m apart along the wall (paper Fig. 17a)
            for i, (x, y, side) in enumerate(ring_points(L, D, w, (n + 1) // 2, rng, offset=0.37)):
                for j in range(min(2, n - 2 * i)):
                    dx, dy = (0.5 * j, 0) if side in ("S", "N") else (0, 0.5 * j)
                    assets.append(wall_asset(cls, x + dx, y + dy, side, w, 0.7, True, rng, L, D))
            continue
        z = {"fire_exit_sign": 2.3, "fire_door_sign": 1.6, "fire_call_point": 1.4, "emergency_door_release": 1.2,
             "fire_alarm": 2.2, "fire_hose_reel": 1.2}[cls]
        for i, (x, y, side) in enumerate(ring_points(L, D, w, n, rng, offset=0.21 * k)):
            assets.append(wall_asset(cls, x, y, side, w, z + rng.uniform(-0.05, 0.05), bool(i % 2), rng, L, D))
    ring = [[half, half], [L - half, half], [L - half, D - half], [half, D - half], [half, half + 0.6]]
    doc = {
        "name": name,
        "building": {"generate": {"kind": "corridor-loop", "length_m": L, "depth_m": D, "width_m": w,
                                  "height_m": H, "rooms": rooms}},
        "survey": {"path_m": ring, "camera_height_m": cam_h, "spacing_m": spacing, "resolution": list(resolution),
                   "surveyor": True},
        "assets": assets,
        "distractors": [],
        "seed": seed,
    }
    for x, y, side in ring_points(L, D, w, 10, rng, offset=0.5):
        kind = ["room_sign", "poster", "light_switch", "ceiling_light", "toilet_sign"][len(doc["distractors"]) % 5]
        if kind == "ceiling_light":
            doc["distractors"].append({"kind": kind, "position_m": [round(x, 3), round(y, 3), H - 0.1]})
        else:
            px, py, _, facing = wall_pos(x, y, side, w, bool(len(doc["distractors"]) % 2), L, D)
            doc["distractors"].append({"kind": kind, "position_m": [round(px, 3), round(py, 3), 1.5],
                                       "facing_deg": facing})
    return doc


def main() -> None:
    one = scene("case-one", 24.0, 11.48, 2.2, 2.8, 1.6,
                {"fire_extinguisher": 6, "emergency_door_release": 4, "fire_exit_sign": 7, "fire_door_sign": 9,
                 "smoke_detector": 8, "fire_call_point": 4}, seed=11, spacing=0.5, resolution=(2048, 1024), rooms=6)
    two = scene("case-two", 52.0, 31.812, 2.5, 3.0, 1.75,
                {"fire_extinguisher": 6, "fire_exit_sign": 19, "fire_alarm": 7, "emergency_light": 13,
                 "smoke_detector": 27, "fire_hose_reel": 7, "piping_system": 1, "sprinkler": 41,
                 "fire_call_point": 6, "emergency_door_release": 7}, seed=22, spacing=0.8, resolution=(2048, 1024),
                rooms=10)
    for doc in (one, two):
        from collections import Counter
        counts = Counter(a["class"] for a in doc["assets"])
        header = (f"# {doc['name']}: generated by tools/make_reference_scenes.py; per-class counts "
                  f"{dict(counts)} ({sum(counts.values())} assets)\n")
        (ROOT / "scenes" / f"{doc['name']}.yaml").write_text(header + yaml.safe_dump(doc, sort_keys=False))
        print(doc["name"], sum(counts.values()), dict(counts))
        for suffix, render, what in (
                ("plain", {"look": "real", "wall_texture": 0.0}, "with plain painted walls in the real look"),
                ("plain-floor", {"look": "real", "wall_texture": 0.0, "floor_texture": 1.0},
                 "with plain painted walls over a textured floor, in the real look")):
            variant = dict(doc, name=f"{doc['name']}-{suffix}", render=render)
            (ROOT / "scenes" / f"{variant['name']}.yaml").write_text(
                f"# {variant['name']}: {doc['name']} {what} (tools/make_reference_scenes.py)\n"
                + yaml.safe_dump(variant, sort_keys=False))


if __name__ == "__main__":
    main()
