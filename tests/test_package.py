"""The wheel: built from the checkout, installed into a fresh virtualenv outside it, it holds only the
`firebim` package (with its generated protobuf code, the bundled model and scenes) and works there.

The fresh virtualenv gets the wheel alone; its third-party dependencies are the project's .venv
site-packages put on its path (a .pth line: that folder's own .pth files, the checkout's editable
install among them, are not processed), so the test needs no download and cannot see the checkout.
"""
from __future__ import annotations

import hashlib
import json
import os
import pathlib
import subprocess
import sys
import sysconfig
import venv
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.heavy   # a wheel build and a survey in a fresh virtualenv: the second tier


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                        "-w", str(tmp / "dist"), str(ROOT)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    wheel = next((tmp / "dist").glob("firebim-*.whl"))
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    py = env_dir / "bin" / "python"
    purelib = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    (pathlib.Path(purelib) / "firebim-test-deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps",
                        "--no-index", str(wheel)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    work = tmp / "work"   # outside the checkout: nothing found by walking up from the current folder
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "FIREBIM_DATA")}
    env["FIREBIM_CACHE"] = str(tmp / "cache")
    return wheel, env_dir, work, env


def test_the_wheel_holds_only_the_firebim_package(installed):
    wheel, *_ = installed
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"firebim", "firebim-0.1.0.dist-info", "firebim-0.1.0.data"}, tops
    assert "firebim/v1/stages_pb2.py" in names          # generated at build time, never committed
    assert "firebim/segment/stage.py" in names and "firebim/runtime/bus.py" in names
    data = {n.split("/share/firebim/")[1] for n in names if "/share/firebim/" in n}
    assert {"models/firebim-yolov8n-seg.onnx", "models/firebim-verifier.onnx", "scenes/smoke.yaml",
            "scenes/case-one.yaml"} <= data
    # the bundled model travels as it is in the checkout
    onnx = zipfile.ZipFile(wheel).read("firebim-0.1.0.data/data/share/firebim/models/firebim-yolov8n-seg.onnx")
    assert onnx == (ROOT / "models" / "firebim-yolov8n-seg.onnx").read_bytes()
    assert not any(n.startswith(("services/", "tests/", "tools/")) for n in names)


def test_the_installed_wheel_renders_and_runs_a_bundled_scene_outside_the_checkout(installed):
    _, env_dir, work, env = installed
    bin_ = env_dir / "bin"

    def run(*args, timeout=600):
        return subprocess.run([str(bin_ / "firebim"), *args], cwd=work, env=env, capture_output=True,
                              text=True, timeout=timeout)

    r = run("--help")
    assert r.returncode == 0 and "synth" in r.stdout and "run" in r.stdout
    where = subprocess.run([str(bin_ / "python"), "-c",
                            "import firebim, firebim.resources as r, importlib.util as u; "
                            "print(firebim.__file__); print(r.default_model()); print(u.find_spec('services'))"],
                           cwd=work, env=env, capture_output=True, text=True, check=True).stdout.split("\n")
    assert where[0].startswith(str(env_dir)) and where[1].startswith(str(env_dir)), where
    assert where[2] == "None"                          # no top-level `services` package any more
    r = run("synth", "no-such-scene", "--out", "x")
    assert r.returncode == 2 and "not a bundled scene (case-one, case-two, smoke)" in r.stderr
    # the bundled smoke scene, sparser and smaller than the benchmark's (15 frames at 1024x512)
    r = run("synth", "smoke", "--out", "smoke", "--spacing-m", "1.2", "--resolution", "1024x512")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["frames"] == len(list((work / "smoke" / "frames").glob("*.jpg"))) >= 12
    subprocess.run([str(bin_ / "python"), "-c", "import pathlib; from firebim.demo import control_frames; "
                    "control_frames(pathlib.Path('smoke'))"], cwd=work, env=env, check=True)
    r = run("run", "--in-process", "--frames", "smoke/frames", "--ifc", "smoke/model.ifc",
            "--control-frames", "smoke/control_frames.csv", "--out", "out")
    assert r.returncode == 0, r.stderr[-3000:]
    inv = json.loads((work / "out" / "inventory.json").read_text())
    assert len(inv["assets"]) >= 4                      # the smoke scene has 12
    sha = hashlib.sha256((ROOT / "models" / "firebim-yolov8n-seg.onnx").read_bytes()).hexdigest()
    assert inv["models"][0]["sha256"] == sha            # the wheel's own copy of the bundled model
    vsha = hashlib.sha256((ROOT / "models" / "firebim-verifier.onnx").read_bytes()).hexdigest()
    assert inv["models"][0]["verifier"]["sha256"] == vsha   # and of its verifier, re-judging its detections
    assert (work / "out" / "enriched.ifc").stat().st_size > (work / "smoke" / "model.ifc").stat().st_size
