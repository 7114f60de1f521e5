"""Where firebim's bundled files are: the segmentation model, the benchmark scenes, the training tool.

In a checkout they are its own folders (models/, scenes/, tools/train/); an installed wheel carries
the model and the scenes in <prefix>/share/firebim/ (pyproject's data-files). $FIREBIM_DATA, a folder
laid out the same way, overrides both (a container with the model mounted, a fleet's own model).
The optional training tool (tools/train, Ultralytics) exists only in a checkout.
"""
from __future__ import annotations

import os
import pathlib
import sys

MODEL_NAME = "firebim-yolov8n-seg"
VERIFIER_NAME = "firebim-verifier"


def checkout() -> pathlib.Path | None:
    """The source checkout this package runs from (an editable install), or None for a wheel."""
    root = pathlib.Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() and (root / "models").is_dir() else None


def data_root() -> pathlib.Path:
    env = os.environ.get("FIREBIM_DATA")
    if env:
        return pathlib.Path(env)
    return checkout() or pathlib.Path(sys.prefix) / "share" / "firebim"


def default_verifier() -> pathlib.Path:
    """The bundled second-stage verifier (firebim.segment.verify), calibrated with the bundled model."""
    return data_root() / "models" / f"{VERIFIER_NAME}.onnx"


def default_model() -> pathlib.Path:
    return data_root() / "models" / f"{MODEL_NAME}.onnx"


def scenes_dir() -> pathlib.Path:
    return data_root() / "scenes"


def scene_path(scene: str) -> pathlib.Path:
    """A scene file: a path, or the name of a bundled scene (smoke, case-one, case-two)."""
    p = pathlib.Path(scene)
    if p.is_file() or p.suffix in (".yaml", ".yml"):
        return p
    bundled = scenes_dir() / f"{scene}.yaml"
    if bundled.is_file():
        return bundled
    raise FileNotFoundError(f"scene {scene!r}: no such file, and not a bundled scene "
                            f"({', '.join(bundled_scenes()) or 'none found in ' + str(scenes_dir())})")


def bundled_scenes() -> list[str]:
    return sorted(p.stem for p in scenes_dir().glob("*.yaml"))


def train_tool() -> tuple[pathlib.Path, pathlib.Path]:
    """(training script, training environment's python); both live in a checkout only."""
    root = checkout()
    if root is None:
        raise FileNotFoundError("firebim train needs a source checkout of firebim (tools/train and its own "
                                "environment, .venv-train); this is an installed wheel")
    return root / "tools" / "train" / "train.py", root / ".venv-train" / "bin" / "python"


def checkpoint() -> pathlib.Path:
    """The bundled model's training checkpoint (weights-only .pt), committed beside the ONNX in a checkout."""
    return (checkout() or data_root()) / "models" / f"{MODEL_NAME}.pt"
