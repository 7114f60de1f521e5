"""Automatic alignment on benchmark scenes (issue 6): does it accept, and how far are the cameras and
assets from the truth when it does? Uses the SfM of tools/measure_sfm.py.

    python tools/measure_alignment.py case-one case-two [--trials N]
    python tools/measure_alignment.py scenes/shared/fzk-haus.yaml     # a scene file: a walk in a real model
    python tools/measure_alignment.py scenes/shared/duplex-level-1.yaml --spaces 'A1*'

Each scene is aligned as a survey is (bim_writer.stage.align: every storey tried unless --storey, the
walk kept inside --spaces), and the first row says whether that accepted, on which storey, and the camera
RMS against the rendered truth; the candidates listed are the raw fit to the scene's own storey.

With --scale-errors 0.94,0.97,1.03,1.06, each scene is also aligned with its reconstruction scaled by each
factor (about the walk's centre, the floor kept at z = 0): what a camera height given 10 cm off does (the
reconstruction's metric scale comes from it). Each prints accepted or refused and the camera RMS.

With --trials N, each scene is also aligned N more times from a disturbed start: the
reconstruction turned by a random yaw, moved, and thinned to a random 70 % of its points
(the SfM's own frame is arbitrary, so none of this changes the right answer). The summary
counts acceptances, refusals and wrong acceptances (camera RMS > 1 m).
"""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))


def main() -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--trials", type=int, default=0, help="extra runs per scene from a disturbed start")
    ap.add_argument("--scale-errors", default="", help="comma-separated factors to scale the reconstruction by")
    ap.add_argument("--storey", help="the storey walked, as a survey's --storey (default: chosen by the fit)")
    ap.add_argument("--spaces", default="", help="the spaces walked, as a survey's --spaces (glob patterns, comma-separated)")
    args = ap.parse_args()
    from firebim.bim_writer.align import AlignmentError
    from firebim.bim_writer.stage import align
    from firebim.runtime.ifcmodel import parse_spaces
    import yaml
    from firebim.bim_writer.align import auto_align
    from firebim.runtime.similarity import Similarity, umeyama
    from sfmcache import scene_sfm
    from firebim.runtime.ifcmodel import choose_storey, open_model, tessellate
    rows = []
    for scene in args.scenes:
        d, res, cam_h = scene_sfm(scene)
        f = open_model(str(d / "model.ifc"))
        storey = (yaml.safe_load((d / "scene.yaml").read_text()).get("building") or {}).get("storey")
        st, z0, z1 = choose_storey(f, storey)
        elements = tessellate(f, z_range=(z0, z1))   # once per scene: every trial aligns to the same model
        C = np.array([fr.world_from_camera[:3, 3] for fr in res.frames if fr.registered])
        names = [fr.name for fr in res.frames if fr.registered]
        gt = {fr["name"]: np.array(fr["world_from_camera"])[:3, 3] for fr in json.loads((d / "poses.json").read_text())["frames"]}
        G = np.array([gt[n] for n in names])
        poses = {fr.name: fr.world_from_camera for fr in res.frames if fr.registered}

        def camera_rms(sim, cams=C) -> float:
            """RMS distance of the cameras `cams` (default: the reconstruction's) placed by `sim` from the truth."""
            return float(np.sqrt(np.mean(np.sum((sim.apply(cams) - G) ** 2, 1))))

        def realign(D, keep, label: str):
            """The reconstruction moved by D (and thinned to `keep`) aligned again: (result, camera RMS or None)."""
            t = auto_align(D.apply(res.xyz[keep]), D.apply(C), elements, z0)
            rms = camera_rms(t.similarity, D.apply(C)) if t.similarity is not None else None
            print(f"  {label}: " + (f"accepted, camera RMS {rms:.3f} m" if t.accepted else f"refused: {t.reason}"),
                  flush=True)
            return t, rms
        try:
            sim, rep = align(str(d / "model.ifc"), poses, res.xyz, storey=args.storey, spaces=parse_spaces(args.spaces))
            survey = {"accepted": True, "storey": rep["storey"], "right_storey": rep["storey"] == st.Name,
                      "storeys": rep["storeys"], "reason": rep["reason"], "walk_in": rep.get("walk_in"),
                      "camera_rms_m": camera_rms(sim)}
        except AlignmentError as exc:
            survey = {"accepted": False, "reason": str(exc)}
        print(f"{scene}: " + (f"accepted on {survey['storey']}, camera RMS {survey['camera_rms_m']:.3f} m"
                              if survey["accepted"] else f"refused: {survey['reason']}"), flush=True)
        auto = auto_align(res.xyz, C, elements, z0)
        row = {"scene": scene, "survey": survey, "accepted": auto.accepted, "reason": auto.reason,
               "fitness": auto.fitness, "ambiguity": auto.ambiguity}
        best = umeyama(C, G)
        row["best_possible_camera_rms_m"] = camera_rms(best)
        if auto.similarity is not None:
            row["camera_rms_m"] = camera_rms(auto.similarity)
        else:
            # what the top candidate would have given: is the refusal right?
            top = auto.candidates[0]
            row["top_candidate"] = top
        row["candidates"] = [{**{k: (round(v, 4) if isinstance(v, float) else v) for k, v in c.items() if k != "matrix"},
                              "camera_rms_m": round(camera_rms(Similarity.from_matrix(np.array(c["matrix"]))), 4)}
                             for c in auto.candidates]
        rng = np.random.default_rng(0)
        trials = []
        for k in range(args.trials):
            a = rng.uniform(0, 2 * np.pi)
            R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            D = Similarity(1.0, R, np.r_[rng.uniform(-20, 20, 2), 0.0])          # disturbed_from_sfm
            keep = rng.random(len(res.xyz)) < 0.7
            t, rms = realign(D, keep, f"trial {k + 1}/{args.trials}: yaw {np.degrees(a):.0f}°")
            trials.append({"yaw_deg": round(float(np.degrees(a)), 1), "accepted": t.accepted, "camera_rms_m": rms,
                           "reason": t.reason})
        scaled = []
        for k in [float(x) for x in args.scale_errors.split(",") if x.strip()]:
            c0 = np.r_[C[:, :2].mean(0), 0.0]
            S = Similarity(k, np.eye(3), c0 - k * c0)                        # scaled about the walk's centre
            t, rms = realign(S, slice(None), f"scaled by {k:g}")
            scaled.append({"factor": k, "accepted": t.accepted, "camera_rms_m": rms, "reason": t.reason})
        if scaled:
            row["scale_errors"] = scaled
        if trials:
            ok = [t for t in trials if t["accepted"]]
            row["trials"] = {"runs": len(trials), "accepted": len(ok),
                             "wrong_accepted": sum(t["camera_rms_m"] > 1.0 for t in ok),
                             "max_camera_rms_m_accepted": max((t["camera_rms_m"] for t in ok), default=None),
                             "runs_detail": trials}
        rows.append(row)
        print(json.dumps(row, default=float), flush=True)
    (ROOT / "build").mkdir(exist_ok=True)
    (ROOT / "build" / "alignment.json").write_text(json.dumps(rows, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
