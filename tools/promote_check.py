"""Is a candidate segmentation model no worse than the bundled one where the product is judged?

    .venv/bin/python tools/promote_check.py CANDIDATE.onnx [--bundled models/firebim-yolov8n-seg.onnx]

The training campaign's validation mAP is measured on faces; a survey is judged on located assets. A
checkpoint that gains mAP can still lose end to end (session 7: +0.16 mAP50 on the campaign's faces, +0.05
on the classic look's, yet case-one F1 56 % -> 45 % by the per-class average and real exit signs found
25 -> 21 of 56). So promotion also needs, against the bundled model in the same run:

- the synthetic scenes end to end in process (the model's masks, the default localiser, control frames;
  default the smoke scene and case-one, 50 assets): F1 pooled over classes and scenes no lower;
- the licensed real photographs (../shared/data, when present; the held-out splits), at survey scale and as
  photographed: F1 pooled over both no lower. Both, not survey scale alone: on 17 photos a scale alone
  turns on two or three detections (session 8: a candidate with the same survey-scale recall and four more
  false positives there, but 12 signs found as photographed against 8, was refused by survey scale alone);
- real panoramas without labels (the shared openMVG flat: a furnished flat whose only asset is one smoke
  detector), two gates. (1) The detections on their faces, nearly all false, may not be significantly more than
  the bundled model's: refused when P(X >= c | X ~ Binomial(c + b, 1/2)) < `--pano-alpha` (0.05), c and b the
  two models' counts on the same 198 faces (the exact one-sided test of two Poisson counts). Session 11 found
  the campaign's checkpoints calling a floral bedspread a piping system and a hose reel: 544 detections with
  the session-8 model, 646 with chunk 34, 890 with the bundled chunk 31, while every other check held; at 890
  the test refuses 962 or more (+8 %). Until session 27 the bar was the bundled count plus 5 %, which at the
  bundled model's 17 allowed 18: one detection, under the count's own noise (sd ~4), so four candidates in a
  row (chunks 55, 63, 71, 83, with 24-30) were refused by it while every other check held or improved; the test
  allows up to 29 against 17 (chunk 71's 30 would still be refused). (2) The false assets a survey of the flat would list (eval_real's located
  inventory, every asset but one smoke detector; the bundled model lists one false exit sign) may not be more
  than the bundled model's: what a user of the survey would see.

"No lower" allows one asset (`--tolerance`, default 1): the candidate's F1 may fall short of the bundled
model's by at most what one found asset turned missed would cost it. On the smoke scene alone (12 assets)
every check turned on one detection (session 8: chunks 23 and 24 refused at 0.960/0.957 vs 1.000 while
finding more real signs); case-one adds 38 assets so one asset is 2 % of F1, not 4 %. The face-level gates
the trainer applies first (validation mAP above the recorded best, the classic look's bar) are strict, so a
tolerance here cannot walk the model down: a candidate must still be better on faces.

Prints one line per check and exits 0 when every check passes, 1 when one fails, 2 on bad input. The
bundled model's figures are cached by its sha256 in build/promote/. tools/train/train.py runs this
(`--promote-check`) before it replaces the bundled model.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import pathlib
import subprocess
import sys

from firebim import resources

ROOT = pathlib.Path(__file__).resolve().parent.parent
PY = sys.executable
DEFAULT = "triangulation + point vote (default)"


def _sha(p: pathlib.Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def pano_bar(bundled: int, alpha: float) -> int:
    """The fewest face detections on the real panoramas that refuse a candidate against the bundled model's
    `bundled` on the same faces: the least c with P(X >= c | X ~ Binomial(c + bundled, 1/2)) < alpha, i.e. the
    candidate's (nearly all false) detections significantly more than the bundled model's."""
    from scipy.stats import binom

    c = max(int(bundled), 0)
    while binom.sf(c - 1, c + bundled, 0.5) >= alpha:
        c += 1
    return c


def false_located(located: dict, true_class: str = "smoke_detector") -> int:
    """The assets a survey of the flat would list that are not its one asset (a smoke detector)."""
    return sum(located.values()) - min(located.get(true_class, 0), 1)


def f1(c: dict) -> float:
    return 2 * c["tp"] / max(2 * c["tp"] + c["fp"] + c["fn"], 1)


def floor(c: dict, tolerance: int) -> float:
    """The F1 these counts would have with `tolerance` found assets missed instead: the lowest F1 a candidate
    may have against them."""
    k = min(tolerance, c["tp"])
    return f1({"tp": c["tp"] - k, "fp": c["fp"], "fn": c["fn"] + k})


def _code_digest() -> str:
    # reconstruct too (its settings' defaults live in its code): the scenes' poses and points the assets are placed
    # from (session 31: sequential overlap 10 -> 6 left the key as it was, so the bundled model's figures cached on
    # overlap 10's SfM were compared with a candidate's on overlap 6's)
    stages = ("segment", "merge", "split", "reconstruct", "project", "cluster")
    files = sorted(p for d in stages for p in (ROOT / "services" / d).glob("*.py"))
    files += [ROOT / "tools" / "eval_real.py", ROOT / "tools" / "eval_localisers.py"]
    return hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest()[:8]


def figures(model: pathlib.Path, work: pathlib.Path, scenes: list[str], verifier: pathlib.Path | None = None) -> dict:
    """{'scenes': {scene: pooled counts}, 'synthetic_counts', 'real_counts' (None without the photos)} of one
    model, its detections re-judged by `verifier` (None: the detector alone); each evaluation's output is cached
    by the model's sha256 (and the verifier's) and scene in `work`."""
    key = _sha(model)[:16]   # a 13 MB file: hashed once
    # and the code that turns detections into the figures: a bundled model's figures cached before a change to
    # segment, merge, SfM, projection, clustering or the two tools would be compared with a candidate's made after it
    key += "-c" + _code_digest()
    extra = ["--verifier", "none"]
    if verifier is not None:
        key += "-v" + _sha(verifier)[:12]
        extra = ["--verifier", str(verifier)]
    cache = work / f"{key}-{'+'.join(scenes)}-v5.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    per_scene = {}
    for scene in scenes:
        # smoke's file keeps its old name: the bundled model's figures cached before case-one joined stay valid
        loc = work / (f"loc-{key}.json" if scene == "smoke" else f"loc-{key}-{scene}.json")
        if not loc.is_file():
            subprocess.run([PY, str(ROOT / "tools" / "eval_localisers.py"), scene, "--masks", "model", "--model",
                            str(model), "--json", str(loc)] + extra, check=True, stdout=subprocess.DEVNULL)
        per_scene[scene] = {k: json.loads(loc.read_text())[scene][DEFAULT]["pooled"][k] for k in ("tp", "fp", "fn")}
    synthetic = {k: sum(c[k] for c in per_scene.values()) for k in ("tp", "fp", "fn")}
    real = work / f"real2-{key}.json"   # with the panoramas' detections (session 11)
    if not real.is_file():
        subprocess.run([PY, str(ROOT / "tools" / "eval_real.py"), "--model", str(model), "--json", str(real)] + extra,
                       check=True, stdout=subprocess.DEVNULL)
    doc = json.loads(real.read_text()) if real.is_file() else {}
    counts = None
    by_scale = {s: {k: sum(c[k] for c in doc[s].values()) for k in ("tp", "fp", "fn")}
                for s in ("survey_scale", "as_photographed") if doc.get(s)}
    if by_scale:
        counts = {k: sum(c[k] for c in by_scale.values()) for k in ("tp", "fp", "fn")}
    out = {"scenes": per_scene, "synthetic_counts": synthetic, "real_counts": counts, "real_scales": by_scale,
           "real_credit": doc.get("credit"),
           "real_panoramas": (doc.get("panoramas") or {}).get("detections"),
           "real_panoramas_by_class": (doc.get("panoramas") or {}).get("by_class"),
           # what a survey of the flat would list (eval_real's located inventory, session 21): shown, not a gate
           "real_panoramas_located": ((doc.get("panoramas") or {}).get("located") or {}).get("by_class"),
           # the flat's one real asset, marked by hand (eval_real.FLAT_MARKS, session 22): shown, not a gate
           "real_panoramas_known": {k: v for k, v in ((doc.get("panoramas") or {}).get("known") or {}).items()
                                    if k != "per_frame"} or None}
    cache.write_text(json.dumps(out, indent=1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidate")
    ap.add_argument("--bundled", default=str(resources.default_model()))
    ap.add_argument("--scenes", default="smoke,case-one",
                    help="synthetic scenes end to end, comma-separated (default smoke,case-one; their SfM is cached "
                         "by tools/measure_sfm.py's cache, ~/.cache/firebim/sfm)")
    ap.add_argument("--tolerance", type=int, default=1,
                    help="assets the candidate may lose against the bundled model in each check (default 1)")
    ap.add_argument("--pano-alpha", type=float, default=0.05,
                    help="a candidate is refused when its face detections on the real panoramas without labels are "
                         "more than the bundled model's at this significance (one-sided exact test; default 0.05)")
    ap.add_argument("--json", help="write both models' figures here")
    bundled_verifier = resources.default_verifier()
    dv = str(bundled_verifier) if bundled_verifier.is_file() else "none"
    ap.add_argument("--candidate-verifier", default=dv,
                    help="the second-stage verifier (ONNX, firebim.segment.verify) that re-judges the candidate's "
                         f"detections, or none (default {dv}: the bundled one, which re-judges whatever model is "
                         "bundled; the candidate may be the bundled model itself)")
    ap.add_argument("--bundled-verifier", default=dv, help=f"the same for the bundled model (default {dv})")
    a = ap.parse_args(argv)
    cand, bund = pathlib.Path(a.candidate), pathlib.Path(a.bundled)
    for p in (cand, bund):
        if not p.is_file():
            print(f"promote_check: {p}: no such model", file=sys.stderr)
            return 2
    work = ROOT / "build" / "promote"
    work.mkdir(parents=True, exist_ok=True)
    scenes = [x.strip() for x in a.scenes.split(",") if x.strip()]
    cver, bver = (None if v in ("", "none") else pathlib.Path(v) for v in (a.candidate_verifier, a.bundled_verifier))
    for v in (cver, bver):
        if v is not None and not v.is_file():
            print(f"promote_check: {v}: no such verifier", file=sys.stderr)
            return 2
    c, b = figures(cand, work, scenes, cver), figures(bund, work, scenes, bver)
    ok = True

    def check(what: str, cc: dict, bc: dict) -> bool:
        passed = f1(cc) >= floor(bc, a.tolerance)
        print(f"{what}, F1: candidate {f1(cc):.3f} (TP {cc['tp']} FP {cc['fp']} FN {cc['fn']}) vs bundled "
              f"{f1(bc):.3f} (TP {bc['tp']} FP {bc['fp']} FN {bc['fn']}; floor {floor(bc, a.tolerance):.3f})"
              + ("" if passed else ": WORSE"))
        return passed

    for scene in scenes:
        cs, bs = c["scenes"][scene], b["scenes"][scene]
        print(f"  {scene}: candidate {f1(cs):.3f} (TP {cs['tp']} FP {cs['fp']} FN {cs['fn']}) vs bundled "
              f"{f1(bs):.3f} (TP {bs['tp']} FP {bs['fp']} FN {bs['fn']})")
    ok &= check(f"{' + '.join(scenes)} end to end, pooled over classes", c["synthetic_counts"], b["synthetic_counts"])
    if b["real_counts"] is None or c["real_counts"] is None:
        print("real photographs: not present here (../shared/data), not checked")
    else:
        ok &= check("real photographs, survey scale and as photographed", c["real_counts"], b["real_counts"])
    if c.get("real_panoramas") is None or b.get("real_panoramas") is None:
        print("real panoramas without labels: not present here (../shared/data), not checked")
    else:
        bar = pano_bar(b["real_panoramas"], a.pano_alpha)
        passed = c["real_panoramas"] < bar
        print(f"real panoramas without labels (nearly every detection false): candidate {c['real_panoramas']} "
              f"detections vs bundled {b['real_panoramas']} (at most {bar - 1}: more would be significantly more at "
              f"{a.pano_alpha:g})" + ("" if passed else ": WORSE"))
        ok &= passed
        cl, bl = c.get("real_panoramas_located"), b.get("real_panoramas_located")
        if cl is not None and bl is not None:
            def listed(d):
                return f"{sum(d.values())} ({', '.join(f'{k} {v}' for k, v in d.items()) or 'none'})"
            passed = false_located(cl) <= false_located(bl)
            print(f"  located as a survey locates them: candidate {listed(cl)} vs bundled {listed(bl)}; false assets "
                  f"{false_located(cl)} vs {false_located(bl)}" + ("" if passed else ": WORSE"))
            ok &= passed
        ck, bk = c.get("real_panoramas_known"), b.get("real_panoramas_known")
        if ck and bk:
            def scored(k):
                return (f"found in {k['found']} of {k['frames']} frames ({k.get('on_faces', '?')} on a face), its "
                        f"{k['class']} score median "
                        f"{k['detector_median']:.2f} (max {k['detector_max']:.2f})")
            print(f"  the flat's smoke detector (shown, not a gate): candidate {scored(ck)} vs bundled {scored(bk)}")
    if a.json:
        # the model card's promotion section is rendered from this (tools/train/train.py)
        pathlib.Path(a.json).write_text(json.dumps(
            {"candidate": c, "bundled": b, "pass": ok, "tolerance": a.tolerance, "scenes": scenes,
             "candidate_sha256": _sha(cand), "bundled_sha256": _sha(bund)}, indent=1))
    print("promote: yes" if ok else "promote: no")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
