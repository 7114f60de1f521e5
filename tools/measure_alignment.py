"""Automatic alignment on benchmark scenes (issue 6): does it accept, and how far are the cameras and
assets from the truth when it does? Uses the SfM of tools/measure_sfm.py.

    python tools/measure_alignment.py case-one case-two
"""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))


def main() -> int:
    from services.bim_writer.align import auto_align, umeyama
    from sfmcache import scene_sfm
    from services.world.buildingmesh import choose_storey, open_model, tessellate
    rows = []
    for scene in sys.argv[1:]:
        d, res, cam_h = scene_sfm(scene)
        f = open_model(str(d / "model.ifc"))
        st, z0, z1 = choose_storey(f, None)
        C = np.array([fr.world_from_camera[:3, 3] for fr in res.frames if fr.registered])
        names = [fr.name for fr in res.frames if fr.registered]
        gt = {fr["name"]: np.array(fr["world_from_camera"])[:3, 3] for fr in json.loads((d / "poses.json").read_text())["frames"]}
        G = np.array([gt[n] for n in names])
        auto = auto_align(res.xyz, C, tessellate(f, z_range=(z0, z1)), z0)
        row = {"scene": scene, "accepted": auto.accepted, "reason": auto.reason, "fitness": auto.fitness,
               "ambiguity": auto.ambiguity}
        best = umeyama(C, G)
        row["best_possible_camera_rms_m"] = float(np.sqrt(np.mean(np.sum((best.apply(C) - G) ** 2, 1))))
        if auto.similarity is not None:
            row["camera_rms_m"] = float(np.sqrt(np.mean(np.sum((auto.similarity.apply(C) - G) ** 2, 1))))
        else:
            # what the top candidate would have given: is the refusal right?
            top = auto.candidates[0]
            row["top_candidate"] = top
        from services.bim_writer.align import Similarity
        row["candidates"] = [{**{k: (round(v, 4) if isinstance(v, float) else v) for k, v in c.items() if k != "matrix"},
                              "camera_rms_m": round(float(np.sqrt(np.mean(np.sum(
                                  (Similarity.from_matrix(np.array(c["matrix"])).apply(C) - G) ** 2, 1)))), 4)}
                             for c in auto.candidates]
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "alignment.json").write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
