"""Random corridor scenes with all 15 classes and distractors, for training and stress tests."""
from __future__ import annotations

import numpy as np

from firebim.runtime.classes import CLASS_NAMES

from .assets import CLASSIC_DISTRACTORS, CLUTTER_HEIGHTS, DISTRACTOR_MOUNT, HOUSEHOLD_HEIGHTS

# centre height ranges (m) of wall-mounted classes
HEIGHTS = {
    "fire_extinguisher": (0.35, 1.1), "fire_exit_sign": (2.0, 2.5), "fire_door_sign": (1.4, 1.8),
    "fire_alarm": (1.9, 2.4), "emergency_light": (2.1, 2.5), "fire_hose_reel": (0.9, 1.4),
    "fire_call_point": (1.2, 1.5), "emergency_door_release": (1.0, 1.3), "fire_blanket": (1.2, 1.6),
    "fire_equipment_sign": (1.5, 2.2), "firefighting_lift_switch": (1.3, 1.8), "hidden_fire_equipment": (0.6, 1.2),
}
CEILING_CLASSES = ("smoke_detector", "sprinkler", "piping_system")
# the bounce light of plain ceilings: a range that puts them about as bright as the walls, as in the shared flat
# (ceiling/wall 1.00; tools/measure_ceilings.py)
CEILING_BOUNCE = (0.03, 0.15)


def random_scene(seed: int, n_assets: int = 30, n_distractors: int = 12, resolution=(2048, 1024),
                 spacing_m: float = 1.2, look: str = "classic", class_weights: dict | None = None,
                 n_clutter: int = 0, n_household: int = 0, plain_ceilings: bool = False) -> dict:
    """A random corridor loop; `look: real` also draws the paint (plain to textured) and the light spacing;
    `n_clutter` adds room-scale clutter with busy patterns (textiles, pictures, screens, cabinets) as distractors,
    and `n_household` household things in the assets' signal colours (red and green items on the floor, towels,
    cookers, laptops), each drawn from its own random stream so the scene is otherwise the one without them.
    `plain_ceilings` (real look; data v7): ceilings in plain white paint lit by the room's bounce light, as real
    ceilings are (render.ceiling_texture, ceiling_bounce, from a stream of their own), and what hangs on them as
    real ones look (render.asset_version 2: low-profile smooth smoke detectors)."""
    rng = np.random.default_rng(seed)
    L = float(rng.uniform(14, 26))
    D = float(rng.uniform(8, 14))
    w = float(rng.uniform(1.8, 2.8))
    H = float(rng.uniform(2.5, 3.2))
    half = w / 2
    ring = [[half, half], [L - half, half], [L - half, D - half], [half, D - half], [half, half]]
    start = int(rng.integers(4))
    path = [ring[(start + k) % 4] for k in range(int(rng.integers(2, 5)))]

    def point_on_ring(r=rng, margin=0.5):
        """A point on the walk's centre line (at least `margin` from the ring's ends) and the offset to a wall."""
        side = int(r.integers(4))
        if side in (0, 2):
            x, y = r.uniform(margin, L - margin), (half if side == 0 else D - half)
            off = np.array([0, r.choice([-1, 1]) * (half - 0.05)])
        else:
            x, y = (half if side == 3 else L - half), r.uniform(margin, D - margin)
            off = np.array([r.choice([-1, 1]) * (half - 0.05), 0])
        return np.array([x, y]), off

    assets = []
    if class_weights:
        pw = np.array([float(class_weights.get(c, 1.0)) for c in CLASS_NAMES])
        draws = np.random.default_rng([seed, 6]).choice(len(CLASS_NAMES), n_assets, p=pw / pw.sum())
    else:
        draws = rng.integers(0, len(CLASS_NAMES), n_assets)
    classes = list(CLASS_NAMES) + [CLASS_NAMES[int(i)] for i in draws]
    for cls in classes[:max(n_assets, len(CLASS_NAMES))]:
        c, off = point_on_ring()
        if cls in CEILING_CLASSES or (cls == "emergency_light" and rng.random() < 0.5):
            p = [float(c[0] + rng.uniform(-0.3, 0.3) * (off[0] == 0)), float(c[1]), H - 0.1]
            assets.append({"class": cls, "position_m": p, "facing_deg": float(rng.choice([0, 90]))})
        else:
            z = float(rng.uniform(*HEIGHTS[cls]))
            p = c + off
            assets.append({"class": cls, "position_m": [float(p[0]), float(p[1]), z]})
    distractors = []
    kinds = list(CLASSIC_DISTRACTORS)   # fixed: the clutter kinds added later leave these scenes as they were
    for _ in range(n_distractors):
        kind = kinds[int(rng.integers(len(kinds)))]
        c, off = point_on_ring()
        if DISTRACTOR_MOUNT[kind] == "ceiling":
            distractors.append({"kind": kind, "position_m": [float(c[0]), float(c[1]), H - 0.1]})
        else:
            p = c + off
            distractors.append({"kind": kind, "position_m": [float(p[0]), float(p[1]), float(rng.uniform(1.0, 1.9))]})
    # clutter and household things: each from a random stream of its own, by a wall, clear of the corners
    for stream, n, heights in ((7, n_clutter, CLUTTER_HEIGHTS), (8, n_household, HOUSEHOLD_HEIGHTS)):
        r = np.random.default_rng([seed, stream])
        kinds_ = list(heights)
        for _ in range(n):
            kind = kinds_[int(r.integers(len(kinds_)))]
            c, off = point_on_ring(r, margin=1.0)
            p = c + off
            distractors.append({"kind": kind, "position_m": [float(p[0]), float(p[1]), float(r.uniform(*heights[kind]))]})
    render = {"look": look}
    if look == "real":
        lr = np.random.default_rng([seed, 5])
        render.update(wall_texture=float(lr.choice([0.0, 0.1, 0.25, 0.5, 1.0])),
                      light_spacing_m=float(lr.uniform(2.2, 4.5)))
        if plain_ceilings:
            cr = np.random.default_rng([seed, 9])
            render.update(ceiling_texture=float(cr.choice([0.0, 0.0, 0.05, 0.1])),
                          ceiling_bounce=float(cr.uniform(*CEILING_BOUNCE)), asset_version=2)
    return {
        "name": f"random-{seed}",
        "render": render,
        "building": {"generate": {"kind": "corridor-loop", "length_m": L, "depth_m": D, "width_m": w, "height_m": H,
                                  "rooms": int(rng.integers(2, 7))}},
        "survey": {"path_m": path, "camera_height_m": float(rng.uniform(1.5, 1.8)), "spacing_m": spacing_m,
                   "resolution": list(resolution), "surveyor": True},
        "assets": assets, "distractors": distractors, "seed": int(seed),
    }
