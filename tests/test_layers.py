"""The layers of the firebim package hold (import-linter contracts in pyproject.toml), a planted upward
import breaks them, every module is in a layer, and no two packages import each other."""
from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parent.parent
LINT = pathlib.Path(sys.executable).parent / "lint-imports"


def _lint(cwd: pathlib.Path, pythonpath: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    return subprocess.run([str(LINT), "--no-cache"], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_the_tree_keeps_every_contract():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "5 kept, 0 broken" in r.stdout


def test_a_planted_upward_import_breaks_the_layers(tmp_path):
    # a copy of the package (services/ is firebim's source) with the runtime reaching up to the coordinator
    shutil.copytree(ROOT / "services", tmp_path / "firebim", ignore=shutil.ignore_patterns("__pycache__"))
    (tmp_path / "firebim" / "runtime" / "planted.py").write_text("from firebim.coordinator import pipeline\n")
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    r = _lint(tmp_path, str(tmp_path))
    assert r.returncode == 1, r.stdout[-3000:]
    assert "firebim.runtime is not allowed to import firebim.coordinator" in r.stdout
    assert "firebim.runtime.planted -> firebim.coordinator" in r.stdout


def _top_modules() -> set[str]:
    pkg = ROOT / "services"
    return ({p.name for p in pkg.iterdir() if (p / "__init__.py").is_file()}
            | {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"})


def test_every_module_is_in_a_layer():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c for c in cfg if c["type"] == "layers")["layers"]
    named = {m.strip().removeprefix("firebim.") for layer in layers for m in layer.replace("|", ":").split(":")}
    assert _top_modules() - {"world"} <= named, sorted(_top_modules() - {"world"} - named)


def test_no_two_packages_import_each_other():
    import grimp
    g = grimp.build_graph("firebim", cache_dir=None)
    tops = sorted(f"firebim.{m}" for m in _top_modules())
    deps = {a: {b for b in tops if b != a and g.direct_import_exists(importer=a, imported=b, as_packages=True)}
            for a in tops}
    # strongly connected components of the package graph (Tarjan): each must be a single package
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in deps[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            comps.append(comp)

    for v in tops:
        if v not in index:
            visit(v)
    cycles = [sorted(c) for c in comps if len(c) > 1]
    assert not cycles, cycles
    assert len(tops) > 20
