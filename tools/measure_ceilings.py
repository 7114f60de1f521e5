"""How the rendered ceilings compare with real ones (#16's realism): brightness against the walls, fine grain and
low-frequency mottling, on real panoramas and on random scenes of the real look with and without plain ceilings.

    .venv/bin/python tools/measure_ceilings.py [--real ../shared/data/pano/openmvg-360-flat] [--seeds 1001,1007,1013]

Each equirectangular frame (resized to 1024 x 512) is cut into the band above about 68° of elevation (the
ceiling, seen from below) and the band 0-18° above the horizon (mostly walls). Per frame: the median grey level of
each band and their ratio, the median absolute difference from an 8-px Gaussian blur (fine grain: paint is smooth,
the noise texture is not), and the coefficient of variation of the blurred ceiling (mottling); medians over the
frames are printed. The rendered frames are drawn as a training scene draws them (random_scene, the consumer camera
on), three frames along each walk, at 1024 x 512.
"""
from __future__ import annotations

import argparse
import pathlib
import sys

import cv2
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_REAL = REPO.parent / "shared" / "data" / "pano" / "openmvg-360-flat"


def band_stats(img: np.ndarray) -> tuple[float, float, float, float, float]:
    """(ceiling level, wall level, ceiling fine grain, wall fine grain, ceiling mottling) of one panorama."""
    g = cv2.cvtColor(cv2.resize(img, (1024, 512), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2GRAY).astype(np.float32)
    low = cv2.GaussianBlur(g, (0, 0), 8)
    grain = np.abs(g - low)
    c, w = slice(0, 60), slice(205, 256)
    return (float(np.median(g[c])), float(np.median(g[w])), float(np.median(grain[c])), float(np.median(grain[w])),
            float(np.std(low[c]) / max(np.mean(low[c]), 1e-6)))


def summary(frames: list[np.ndarray]) -> dict:
    s = np.array([band_stats(f) for f in frames])
    m = np.median(s, axis=0)
    return {"frames": len(frames), "ceiling": m[0], "wall": m[1], "ratio": float(np.median(s[:, 0] / s[:, 1])),
            "grain_ceiling": m[2], "grain_wall": m[3], "mottling": m[4]}


def rendered(seeds: list[int], plain_ceilings: bool) -> list[np.ndarray]:
    from firebim.world import camera as camera_lib
    from firebim.world.randomscene import random_scene
    from firebim.world.scene import parse_scene
    from firebim.world.synth import build_world, make_world, walk_poses
    out = []
    for seed in seeds:
        scene = parse_scene(random_scene(seed, look="real", n_clutter=10, plain_ceilings=plain_ceilings), f"random-{seed}")
        _f, _m, _st, z0, elements, placed, others = build_world(scene, None, True, False)
        sv = scene.survey
        world = make_world(scene, elements, z0, placed, others)
        poses = walk_poses(sv.path_m, sv.spacing_m, z0, sv.camera_height_m, sv.sway_deg, sv.sway_height_m,
                           np.random.default_rng(scene.seed))
        cam_rng = np.random.default_rng([scene.seed, 78])
        for i in (0, len(poses) // 3, 2 * len(poses) // 3):
            img, _inst, _rng = world.render(poses[i], 1024, 512, None)
            out.append(camera_lib.apply(img, camera_lib.draw(cam_rng), cam_rng))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--real", default=str(DEFAULT_REAL), help="a folder of real equirectangular frames")
    ap.add_argument("--seeds", default="1001,1007,1013", help="random scenes to render (comma-separated seeds)")
    a = ap.parse_args(argv)
    rows = []
    real = pathlib.Path(a.real)
    files = sorted(p for p in real.glob("*") if p.suffix.lower() in (".jpg", ".jpeg", ".png")) if real.is_dir() else []
    if files:
        rows.append((f"real ({real.name})", summary([cv2.imread(str(p)) for p in files])))
    else:
        print(f"measure-ceilings: no real frames at {real}; rendered scenes only", file=sys.stderr)
    seeds = [int(s) for s in a.seeds.split(",") if s.strip()]
    rows.append(("rendered, ceilings as before", summary(rendered(seeds, False))))
    rows.append(("rendered, plain ceilings", summary(rendered(seeds, True))))
    for name, r in rows:
        print(f"{name:30s} {r['frames']:3d} frames  ceiling {r['ceiling']:5.0f}  wall {r['wall']:5.0f}  "
              f"ceiling/wall {r['ratio']:.2f}  fine grain ceiling {r['grain_ceiling']:.2f} wall {r['grain_wall']:.2f}  "
              f"mottling {r['mottling']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
