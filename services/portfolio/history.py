"""A survey's change list against the building's previous survey.

The bim-writer re-enriches the building's current model, so it already matches each detected asset
to the assets of the previous survey by class and distance and says added / moved / unchanged /
removed (services/bim_writer/writer.py). What it cannot see is a re-classification: an asset of
one class gone and one of another class at the same place (a fire alarm replaced by a call point, or
a sign the previous survey got wrong). Those removed + added pairs within `reclassified_m` become one
`reclassified` entry here (one-to-one, nearest first).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

KINDS = ("added", "removed", "moved", "reclassified")


def change_list(writer_changes: list[dict], reclassified_m: float = 0.3) -> dict:
    """{added, removed, moved, reclassified: [entries], unchanged: count}."""
    by = {k: [c for c in writer_changes if c.get("kind") == k] for k in ("added", "removed", "moved", "unchanged")}
    added, removed = by["added"], by["removed"]
    reclassified, used_a, used_r = [], set(), set()
    if added and removed:
        A = np.array([c["new_position_m"] for c in added], float)
        R = np.array([c["old_position_m"] for c in removed], float)
        D = np.linalg.norm(R[:, None] - A[None], axis=2)
        same = np.array([[r["class"] == a["class"] for a in added] for r in removed])
        cost = np.where((D <= reclassified_m) & ~same, D, 1e6)
        for i, j in zip(*linear_sum_assignment(cost)):
            if cost[i, j] >= 1e6:
                continue
            r, a = removed[i], added[j]
            used_r.add(i)
            used_a.add(j)
            reclassified.append({"kind": "reclassified", "asset_id": r["asset_id"], "new_asset_id": a["asset_id"],
                                 "old_class": r["class"], "class": a["class"], "global_id": r.get("global_id"),
                                 "new_global_id": a.get("global_id"), "position_m": a["new_position_m"],
                                 "distance_m": float(D[i, j])})
    return {"added": [a for j, a in enumerate(added) if j not in used_a],
            "removed": [r for i, r in enumerate(removed) if i not in used_r],
            "moved": by["moved"], "reclassified": reclassified, "unchanged": len(by["unchanged"])}


def summary(changes: dict) -> str:
    """`+2 -1 ~1 ≠0` (added, removed, moved, reclassified)."""
    if not changes:
        return "-"
    return (f"+{len(changes.get('added', []))} -{len(changes.get('removed', []))} "
            f"~{len(changes.get('moved', []))} ≠{len(changes.get('reclassified', []))}")
