"""Where the SfM of a benchmark scene is cached, shared by the measurement tools.

The folder is the one the local stack's reconstruct service uses for the same frames
(`.firebim/cache/work/reconstruct/<frames digest>`), so features and matches computed by one are
reused by the other.
"""
from __future__ import annotations

import hashlib
import json
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
STACK_SFM_CACHE = ROOT / ".firebim" / "cache" / "work" / "reconstruct"   # the local stack's reconstruct work dir


def scene_sfm_dir(frames: list[pathlib.Path], stack_cache: bool = True) -> pathlib.Path:
    from firebim.reconstruct.service import frames_digest
    digest = frames_digest([(p.name, hashlib.sha256(p.read_bytes()).hexdigest()) for p in frames])
    base = STACK_SFM_CACHE if stack_cache else pathlib.Path.home() / ".cache" / "firebim" / "sfm"   # kept across reboots
    return base / digest


def scene_yaml(scene: str) -> pathlib.Path:
    """A bundled scene's name (case-one) or a scene file's path (scenes/shared/fzk-haus.yaml)."""
    p = pathlib.Path(scene)
    return p.resolve() if p.suffix in (".yaml", ".yml") else ROOT / "scenes" / f"{scene}.yaml"


def settings_tag(settings: dict | None) -> str:
    """The name part of the work folder an SfM run with its own settings (`--set`) is cached in."""
    return hashlib.sha256(json.dumps(settings or {}, sort_keys=True).encode()).hexdigest()[:8]


def scene_sfm(scene: str, settings: dict | None = None):
    """(scene folder, reconstruction Result, camera height) of a rendered scene, from the cache; `settings`
    (stage.reconstruct keys): the reconstruction with those, in the folder tools/measure_sfm.py caches it in."""
    import yaml
    from firebim.demo import ensure_scene
    from firebim.reconstruct.stage import ReconstructParams, reconstruct
    from firebim.runtime.config import build
    d = ensure_scene(scene_yaml(scene))
    frames = sorted((d / "frames").glob("*.jpg"))
    base = scene_sfm_dir(frames)
    if not (base / "frames").exists():
        base = scene_sfm_dir(frames, stack_cache=False)
        if not (base / "frames").exists():  # first use: the SfM runs on links to the rendered frames
            (base / "frames").mkdir(parents=True)
            for f in frames:
                (base / "frames" / f.name).symlink_to(f.resolve())
    cam_h = float(yaml.safe_load((d / "scene.yaml").read_text())["survey"].get("camera_height_m", 1.6))
    work = base / ("sfm" if not settings else f"sfm-{settings_tag(settings)}")
    res = reconstruct(base / "frames", work, cam_h, build(ReconstructParams, dict(settings or {}), "--set"),
                      frame_paths=[base / "frames" / p.name for p in frames])
    return d, res, cam_h
