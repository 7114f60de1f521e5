"""Time the BIM writer's deliverables on real IFC models (the shared FZK-Haus and duplex when ../shared is there).

    .venv/bin/python tools/bench_bim_writer.py [--ifc M.ifc ...] [--assets 20] [--runs 3]

For each model: `write_outputs` (enriched IFC, inventory, report) with N extinguishers on its lowest storey, median
of the runs; and, in the same run, what its plans and outside flag tessellate (the shell: walls, slabs, ceilings)
against every rendered class (what they tessellated before session 21), on the model it writes.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]
SHARED_IFC = REPO.parent / "shared" / "data" / "ifc"
sys.path.insert(0, str(REPO / "tools"))
from bench import timeit as median_time  # noqa: E402  (make bench's median of repeats)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--ifc", action="append", help="an IFC model (repeat); default: the shared real models")
    ap.add_argument("--assets", type=int, default=20)
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args(argv)
    from firebim.bim_writer.stage import write_outputs
    from firebim.runtime.ifcmodel import RENDERED, SHELL, open_model, storeys, tessellate
    models = [pathlib.Path(p) for p in a.ifc] if a.ifc else sorted(SHARED_IFC.glob("*.ifc"))
    if not models:
        print(f"bench-bim-writer: no models (give --ifc, or put the shared data at {SHARED_IFC})", file=sys.stderr)
        return 0
    for path in models:
        z = storeys(open_model(str(path)))[0][0]
        assets = [{"id": f"a{i}", "class": "fire_extinguisher", "position_m": [1.0 + 0.3 * i, 2.0, z + 0.7],
                   "confidence": 0.9} for i in range(a.assets)]
        with tempfile.TemporaryDirectory() as tmp:
            out = pathlib.Path(tmp)
            t_write = median_time(lambda: write_outputs(str(path), out, assets, "bench", {"method": "control frames"}),
                                  a.runs)
            enriched = open_model(str(out / "enriched.ifc"))
            t_shell = median_time(lambda: tessellate(enriched, classes=SHELL), a.runs)
            t_all = median_time(lambda: tessellate(enriched, classes=RENDERED), a.runs)
        print(f"{path.name}: write_outputs {t_write:.2f} s ({a.assets} assets, median of {a.runs}); its tessellation "
              f"of the shell {t_shell:.2f} s against every rendered class {t_all:.2f} s ({t_shell / t_all:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
