"""Is a candidate segmentation model no worse than the bundled one where the product is judged?

    .venv/bin/python tools/promote_check.py CANDIDATE.onnx [--bundled models/firebim-yolov8n-seg.onnx]

The training campaign's validation mAP is measured on faces; a survey is judged on located assets. A
checkpoint that gains mAP can still lose end to end (session 7: +0.16 mAP50 on the campaign's faces, +0.05
on the classic look's, yet case-one F1 56 % -> 45 % by the per-class average and real exit signs found
25 -> 21 of 56). So promotion also needs, against the bundled model in the same run:

- the smoke scene end to end in process (the model's masks, the default localiser, control frames):
  F1 pooled over classes no lower (the smoke scene is a test scene, never case-one or case-two);
- the licensed real photographs (../shared/data, when present; the held-out splits), at survey scale and as
  photographed: F1 pooled over both no lower. Both, not survey scale alone: on 17 photos a scale alone
  turns on two or three detections (session 8: a candidate with the same survey-scale recall and four more
  false positives there, but 12 signs found as photographed against 8, was refused by survey scale alone).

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


def figures(model: pathlib.Path, work: pathlib.Path, scene: str) -> dict:
    """{'smoke_f1', 'smoke_counts', 'real_f1' (None without the photos), 'real_counts'} of one model; each
    evaluation's output is cached by the model's sha256 in `work`."""
    key = _sha(model)[:16]   # a 13 MB file: hashed once
    cache = work / f"{key}-{scene}-v2.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    loc = work / f"loc-{key}.json"
    if not loc.is_file():
        subprocess.run([PY, str(ROOT / "tools" / "eval_localisers.py"), scene, "--masks", "model", "--model",
                        str(model), "--json", str(loc)], check=True, stdout=subprocess.DEVNULL)
    pooled = json.loads(loc.read_text())[scene][DEFAULT]["pooled"]
    real = work / f"real-{key}.json"
    if not real.is_file():
        subprocess.run([PY, str(ROOT / "tools" / "eval_real.py"), "--model", str(model), "--json", str(real)],
                       check=True, stdout=subprocess.DEVNULL)
    doc = json.loads(real.read_text()) if real.is_file() else {}
    real_f1, counts = None, None
    scales = [doc[k] for k in ("survey_scale", "as_photographed") if doc.get(k)]
    if scales:
        tp, fp, fn = (sum(c[k] for sc in scales for c in sc.values()) for k in ("tp", "fp", "fn"))
        real_f1, counts = 2 * tp / max(2 * tp + fp + fn, 1), {"tp": tp, "fp": fp, "fn": fn}
    out = {"smoke_f1": pooled["f1"], "smoke_counts": pooled, "real_f1": real_f1, "real_counts": counts}
    cache.write_text(json.dumps(out, indent=1))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("candidate")
    ap.add_argument("--bundled", default=str(resources.default_model()))
    ap.add_argument("--scene", default="smoke")
    ap.add_argument("--json", help="write both models' figures here")
    a = ap.parse_args(argv)
    cand, bund = pathlib.Path(a.candidate), pathlib.Path(a.bundled)
    for p in (cand, bund):
        if not p.is_file():
            print(f"promote_check: {p}: no such model", file=sys.stderr)
            return 2
    work = ROOT / "build" / "promote"
    work.mkdir(parents=True, exist_ok=True)
    c, b = figures(cand, work, a.scene), figures(bund, work, a.scene)
    ok = True
    line = f"{a.scene} end to end, F1 pooled over classes: candidate {c['smoke_f1']:.3f} vs bundled {b['smoke_f1']:.3f}"
    ok &= c["smoke_f1"] >= b["smoke_f1"]
    print(line + ("" if c["smoke_f1"] >= b["smoke_f1"] else ": WORSE"))
    if b["real_f1"] is None or c["real_f1"] is None:
        print("real photographs: not present here (../shared/data), not checked")
    else:
        cc, bc = c["real_counts"], b["real_counts"]
        print(f"real photographs, survey scale and as photographed, F1: candidate {c['real_f1']:.3f} "
              f"(TP {cc['tp']} FP {cc['fp']} FN {cc['fn']}) vs bundled {b['real_f1']:.3f} "
              f"(TP {bc['tp']} FP {bc['fp']} FN {bc['fn']})" + ("" if c["real_f1"] >= b["real_f1"] else ": WORSE"))
        ok &= c["real_f1"] >= b["real_f1"]
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({"candidate": c, "bundled": b, "pass": ok}, indent=1))
    print("promote: yes" if ok else "promote: no")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
