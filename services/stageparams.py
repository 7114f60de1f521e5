"""The `stage:` section of a service's configuration, typed: each stage's parameters are its own dataclass
(IngestParams, ReconstructParams, ...), so an unknown or ill-typed key is an error naming the key and its line
at start-up and under `--validate-config`, not at the first task (or never: `stage.split` keys were dropped
silently). This module sits above the stages (it imports them); the runtime's config knows nothing of them."""
from __future__ import annotations

import dataclasses
import pathlib

from firebim.runtime.config import ConfigError, _key_lines, build


@dataclasses.dataclass
class SplitSection:
    # The modified cube-map (DESIGN: 6 yaw steps x 3 pitches = 18 faces of 640², 90° field of view).
    nb_splits: int = 6
    pitches_deg: list[float] = dataclasses.field(default_factory=lambda: [0.0, 30.0, -30.0])
    face_res_px: int = 640
    fov_deg: float = 90.0


@dataclasses.dataclass
class BimWriterSection:
    # Classes placed where their detection rays meet the model's surfaces (bim_writer.stage.SURFACE_CLASSES).
    surface_classes: list[str] = dataclasses.field(default_factory=list)


def sections() -> dict:
    """Section name -> its dataclass. The stages' modules are imported here, when asked (open3d, onnxruntime and
    pycolmap load with them), not when this module is."""
    from firebim.bim_writer.align import AutoAlignParams
    from firebim.cluster.service import LocaliseParams
    from firebim.ingest.stage import IngestParams
    from firebim.project.stage import ProjectParams
    from firebim.reconstruct.stage import ReconstructParams
    from firebim.segment.stage import SegmentParams

    @dataclasses.dataclass
    class SegmentSection(SegmentParams):
        # The segmentation model (ONNX) and an optional person model for Fig. 10's suppression.
        model: str = ""
        person_model: str = ""

    return {"ingest": IngestParams, "split": SplitSection, "segment": SegmentSection, "reconstruct": ReconstructParams,
            "align": AutoAlignParams, "project": ProjectParams, "cluster": LocaliseParams, "bim_writer": BimWriterSection}


# Keys directly under `stage:` (the coordinator's ingest filters and the split stage's JPEG quality).
TOP_LEVEL = {"min_sharpness": float, "min_difference": float, "face_jpeg_quality": int}


def validate(stage: dict, config_path: str | None = None) -> None:
    """ConfigError naming the first unknown or ill-typed key of a `stage:` mapping (with its line in the file)."""
    source = str(config_path) if config_path else "overrides (--set/environment)"
    lines = _key_lines(pathlib.Path(config_path).read_text()) if config_path else {}
    known = sections()
    for key, value in stage.items():
        path = ("stage", key)
        line = f" (line {lines[path]})" if path in lines else ""
        if key in known:
            build(known[key], value, source, lines, path)
        elif key in TOP_LEVEL:
            tp = TOP_LEVEL[key]
            if isinstance(value, bool) or not isinstance(value, (int, float) if tp is float else tp):
                raise ConfigError(f"{source}{line}: stage.{key}: expected {tp.__name__}, got {value!r}")
        else:
            raise ConfigError(f"{source}{line}: unknown key 'stage.{key}'; known keys here: "
                              f"{', '.join(sorted([*known, *TOP_LEVEL]))}")
