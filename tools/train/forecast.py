"""What the learning curve predicts: image-iterations (and CPU hours at the campaign's pace) to a validation target.

    .venv/bin/python tools/train/forecast.py [--curve models/training/curve.csv] [--target 0.80]
                                             [--since 100000] [--val v5-clutter,v6-household,v7-ceilings]

Fits mask mAP50 = a + b * log2(image-iterations) to the curve's rows that validate on the same faces (by default
the data versions since v5, all scored on v5's 487 validation faces) and at least `--since` image-iterations in
(the early, steep part of a from-scratch curve says little about its tail), then solves for the target. A straight
line in log-iterations is what the campaign's curve has looked like since chunk 40 (a power law fitted to the same
rows degenerates into it); `b` is the gain per doubling of the training done so far. The pace is the curve's own:
image-iterations per training hour over the rows fitted. An extrapolation far beyond the fitted span is an order
of magnitude, not a date; the residual spread is printed with it.
"""
from __future__ import annotations

import argparse
import csv
import math
import pathlib
import sys

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_VERSIONS = ("v5-clutter", "v6-household", "v7-ceilings")


def fit(iterations, scores) -> tuple[float, float, float]:
    """(a, b, residual standard deviation) of score = a + b * log2(iterations), least squares."""
    x = np.log2(np.asarray(iterations, float))
    y = np.asarray(scores, float)
    if len(x) < 3 or np.ptp(x) <= 0:
        raise ValueError(f"need at least 3 rows at different image-iterations to fit, got {len(x)}")
    b, a = np.polyfit(x, y, 1)
    return float(a), float(b), float(np.std(y - (a + b * x)))


def forecast(rows: list[dict], target: float, since: int = 100_000, versions=DEFAULT_VERSIONS) -> dict:
    use = [r for r in rows if r["data_version"].split(":")[0] in versions and int(r["image_iterations"]) >= since]
    if not use:
        raise ValueError(f"no curve rows of {', '.join(versions)} at {since:,} image-iterations or more")
    n = [int(r["image_iterations"]) for r in use]
    y = [float(r["mask_map50"]) for r in use]
    hours = [float(r["train_hours"]) for r in use]
    a, b, sd = fit(n, y)
    pace = (n[-1] - n[0]) / max(hours[-1] - hours[0], 1e-9)
    out = {"rows": len(use), "from": n[0], "to": n[-1], "a": a, "per_doubling": b, "residual_sd": sd,
           "best": max(y), "target": target, "images_per_hour": pace}
    # a rise over the fitted span no larger than the rows' own scatter (or than 0.001) is no rise to extrapolate
    rise = b * math.log2(n[-1] / n[0])
    out["rise"] = rise
    if rise > max(sd, 1e-3):
        need = 2 ** min((target - a) / b, 1000.0)
        out.update(images=need, more=max(need - n[-1], 0.0), hours=max(need - n[-1], 0.0) / pace,
                   doublings=math.log2(max(need, 1) / n[-1]))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--curve", default=str(REPO / "models" / "training" / "curve.csv"))
    ap.add_argument("--target", type=float, default=0.80, help="validation mask mAP50 to reach (default 0.80: #15)")
    ap.add_argument("--since", type=int, default=100_000, help="fit the rows from this many image-iterations on")
    ap.add_argument("--val", default=",".join(DEFAULT_VERSIONS),
                    help="data versions whose rows share one validation set (comma-separated)")
    a = ap.parse_args(argv)
    path = pathlib.Path(a.curve)
    if not path.is_file():
        print(f"forecast: {path}: no learning curve", file=sys.stderr)
        return 2
    try:
        f = forecast(list(csv.DictReader(path.open())), a.target, a.since, tuple(a.val.split(",")))
    except (ValueError, KeyError) as exc:
        print(f"forecast: {path}: {exc}", file=sys.stderr)
        return 2
    print(f"{f['rows']} rows, {f['from']:,} to {f['to']:,} image-iterations: mask mAP50 = {f['a']:.3f} + "
          f"{f['per_doubling']:.4f} x log2(image-iterations) (residual sd {f['residual_sd']:.3f}); best {f['best']:.3f}")
    if "images" not in f:
        print(f"the curve does not rise beyond its scatter over these rows ({f['rise']:+.3f}): {a.target:.2f} is not "
              "predicted")
        return 0
    print(f"{a.target:.2f} predicted at {f['images']:,.0f} image-iterations: {f['more']:,.0f} more "
          f"({f['doublings']:.1f} doublings of the training so far), {f['hours']:,.0f} h at the curve's pace of "
          f"{f['images_per_hour']:,.0f} image-iterations per training hour")
    return 0


if __name__ == "__main__":
    sys.exit(main())
