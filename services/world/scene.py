"""The scene file of `firebim synth` (a fixed interface; unknown keys are errors)."""
from __future__ import annotations

import dataclasses
import pathlib

import yaml

from firebim import resources
from firebim.runtime.classes import CLASS_NAMES, UnknownClassError, normalise
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

from .assets import DISTRACTOR_MOUNT
from .assets_real import ASSET_VERSIONS


# "classic": flat colours under a soft headlight (the reference scenes' look, kept byte-identical);
# "real": point lights with fall-off and highlights, smooth curved parts, lit signs, paint from plain to textured
LOOKS = ("classic", "real")


class SceneError(ValueError):
    """A scene file that cannot be used; the message names the file and key."""


@dataclasses.dataclass
class Generate:
    kind: str = "corridor-loop"
    length_m: float = 30.0
    width_m: float = 2.2
    height_m: float = 2.8
    rooms: int = 6
    depth_m: float = 11.48  # outer depth of the loop (the default makes case one's 136.76 m² with 24 m)
    wall_thickness_m: float = 0.2
    units: str = "m"        # "m" or "mm": the length unit the IFC model is written in


@dataclasses.dataclass
class Building:
    ifc: str | None = None
    generate: Generate | None = None
    storey: str | None = None


@dataclasses.dataclass
class Survey:
    path_m: list
    camera_height_m: float = DEFAULT_CAMERA_HEIGHT_M
    spacing_m: float = 0.4
    resolution: tuple = (2048, 1024)
    surveyor: bool = True
    # Random sway of the camera on its stick: yaw/pitch/roll degrees and height metres (1 sigma).
    sway_deg: float = 1.0
    sway_height_m: float = 0.01
    jpeg_quality: int = 92
    # The camera height the survey is told, when it is not the one rendered (a surveyor's guess; default: the
    # rendered one): what a wrong height costs end to end (firebim eval; the alignment corrects the scale)
    stated_camera_height_m: float | None = None


@dataclasses.dataclass
class AssetSpec:
    cls: str
    position_m: list
    facing_deg: float | None = None
    id: str | None = None
    mount: str | None = None  # wall / ceiling / floor; default per class
    variant: int | None = None


@dataclasses.dataclass
class DistractorSpec:
    """Something that is not a firefighting asset (a room sign, a ceiling light): background."""
    kind: str
    position_m: list
    facing_deg: float | None = None
    mount: str | None = None
    id: str | None = None


@dataclasses.dataclass
class Render:
    """How the world looks. "classic": flat colours, soft headlight, noise walls (the reference scenes, byte-
    identical to earlier versions). "real": the assets of `assets_real.py`, ceiling lights with fall-off and
    highlights, lit signs, paint from plain (wall_texture 0) to the noise walls (1), and a consumer camera
    (exposure, white balance, glow, vignetting, motion blur, noise, JPEG quality; `camera: false` turns it off)."""
    look: str = "classic"
    wall_texture: float = 1.0
    # the floor's own texture (vinyl, tiles, carpet are rarely plain even where the walls are); default: as the walls
    floor_texture: float | None = None
    camera: bool | None = None     # default: on for "real", off for "classic"
    # the ceilings' own paint (the undersides of slabs and coverings): real ceilings are plain white paint, where
    # these surfaces took the floor's texture and colour (a dark mottled ceiling); default: as before
    ceiling_texture: float | None = None
    # "real": light that the floor and walls throw back up, as extra fill on surfaces facing down (the ceilings and
    # what hangs on them); 0: the ceiling lights alone, which barely reach a ceiling they hang on
    ceiling_bounce: float = 0.0
    # "real": the version of its asset models (assets_real.ASSET_VERSIONS): 1 as before; 2 adds low-profile
    # smooth smoke detectors
    asset_version: int = 1
    light_spacing_m: float = 3.0   # "real": a ceiling light every this many metres along the walk


@dataclasses.dataclass
class Scene:
    building: Building
    survey: Survey
    assets: list
    seed: int = 0
    name: str = "scene"
    base_dir: str = "."
    raw: dict = dataclasses.field(default_factory=dict)
    distractors: list = dataclasses.field(default_factory=list)
    render: Render = dataclasses.field(default_factory=Render)


def _strict(cls, data, where: str, rename: dict | None = None):
    if not isinstance(data, dict):
        raise SceneError(f"{where}: expected a mapping")
    rename = rename or {}
    fields = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for k, v in data.items():
        name = rename.get(k, k)
        if name not in fields:
            allowed = sorted((fields - set(rename.values())) | set(rename))
            raise SceneError(f"{where}: unknown key {k!r} (allowed: {', '.join(allowed)})")
        kwargs[name] = v
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise SceneError(f"{where}: {exc}") from None


def load_scene(path: str | pathlib.Path) -> Scene:
    p = pathlib.Path(path)
    try:
        raw = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise SceneError(f"scene file {p}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise SceneError(f"scene file {p}: not valid YAML: {exc}") from None
    return parse_scene(raw, str(p), str(p.parent), p.stem)


def parse_scene(raw: dict, where: str = "scene", base_dir: str = ".", name: str = "scene") -> Scene:
    if not isinstance(raw, dict):
        raise SceneError(f"{where}: expected a mapping at the top level")
    top = {k: v for k, v in raw.items()}
    for k in top:
        if k not in ("building", "survey", "assets", "seed", "name", "distractors", "render"):
            raise SceneError(f"{where}: unknown key {k!r} "
                             f"(allowed: assets, building, distractors, name, render, seed, survey)")
    render = _strict(Render, top.get("render") or {}, f"{where}: render")
    if render.look not in LOOKS:
        raise SceneError(f"{where}: render.look {render.look!r} unknown (one of {', '.join(LOOKS)})")
    if not (isinstance(render.wall_texture, (int, float)) and 0.0 <= render.wall_texture <= 1.0):
        raise SceneError(f"{where}: render.wall_texture must be a number from 0 (plain paint) to 1 (noise walls)")
    if not (isinstance(render.light_spacing_m, (int, float)) and render.light_spacing_m > 0.5):
        raise SceneError(f"{where}: render.light_spacing_m must be a number above 0.5")
    render.wall_texture = float(render.wall_texture)
    if render.floor_texture is not None:
        if not (isinstance(render.floor_texture, (int, float)) and 0.0 <= render.floor_texture <= 1.0):
            raise SceneError(f"{where}: render.floor_texture must be a number from 0 (plain) to 1 (noise), or absent")
        render.floor_texture = float(render.floor_texture)
    if render.ceiling_texture is not None:
        if isinstance(render.ceiling_texture, bool) or not (isinstance(render.ceiling_texture, (int, float))
                                                           and 0.0 <= render.ceiling_texture <= 1.0):
            raise SceneError(f"{where}: render.ceiling_texture must be a number from 0 (plain) to 1 (noise), or absent")
        render.ceiling_texture = float(render.ceiling_texture)
    if isinstance(render.ceiling_bounce, bool) or not (isinstance(render.ceiling_bounce, (int, float))
                                                       and 0.0 <= render.ceiling_bounce <= 1.0):
        raise SceneError(f"{where}: render.ceiling_bounce must be a number from 0 (none) to 1")
    render.ceiling_bounce = float(render.ceiling_bounce)
    if render.asset_version not in ASSET_VERSIONS or isinstance(render.asset_version, bool):
        raise SceneError(f"{where}: render.asset_version must be one of {', '.join(map(str, ASSET_VERSIONS))}")
    b = dict(top.get("building") or {})
    gen = b.get("generate")
    if gen is not None:
        b["generate"] = _strict(Generate, gen, f"{where}: building.generate")
        if b["generate"].kind != "corridor-loop":
            raise SceneError(f"{where}: building.generate.kind {b['generate'].kind!r} unknown (corridor-loop)")
        if b["generate"].units not in ("m", "mm"):
            raise SceneError(f"{where}: building.generate.units must be 'm' or 'mm'")
    building = _strict(Building, b, f"{where}: building")
    if (building.ifc is None) == (building.generate is None):
        raise SceneError(f"{where}: building needs exactly one of 'ifc' or 'generate'")
    if "survey" not in top:
        raise SceneError(f"{where}: missing 'survey'")
    survey = _strict(Survey, top["survey"], f"{where}: survey")
    if len(survey.path_m) < 2 or any(len(pt) != 2 for pt in survey.path_m):
        raise SceneError(f"{where}: survey.path_m needs at least two [x, y] points")
    w, h = survey.resolution
    if w != 2 * h:
        raise SceneError(f"{where}: survey.resolution must be 2:1, got {w}x{h}")
    survey.resolution = (int(w), int(h))
    assets = []
    for i, a in enumerate(top.get("assets") or []):
        spec = _strict(AssetSpec, a, f"{where}: assets[{i}]", rename={"class": "cls"})
        try:
            spec.cls = CLASS_NAMES[CLASS_NAMES.index(normalise(spec.cls))] if normalise(spec.cls) in CLASS_NAMES \
                else (_ for _ in ()).throw(UnknownClassError(spec.cls))
        except UnknownClassError:
            raise SceneError(f"{where}: assets[{i}]: unknown class {a.get('class')!r}; "
                             f"expected one of {', '.join(CLASS_NAMES)}") from None
        if len(spec.position_m) != 3:
            raise SceneError(f"{where}: assets[{i}].position_m needs [x, y, z]")
        spec.id = spec.id or f"a{i:03d}"
        assets.append(spec)
    distractors = []
    for i, d in enumerate(top.get("distractors") or []):
        spec = _strict(DistractorSpec, d, f"{where}: distractors[{i}]")
        if spec.kind not in DISTRACTOR_MOUNT:
            raise SceneError(f"{where}: distractors[{i}]: unknown kind {spec.kind!r} "
                             f"(one of {', '.join(DISTRACTOR_MOUNT)})")
        spec.id = spec.id or f"d{i:03d}"
        distractors.append(spec)
    return Scene(building, survey, assets, int(top.get("seed", 0)), str(top.get("name", name)), base_dir, raw,
                 distractors, render)


def resurvey(scene: Scene, remove=(), move=None, reclassify=None, add=(), path_m=None, seed=None) -> Scene:
    """The same building surveyed again after changes: asset ids removed, moved by [dx, dy, dz] metres,
    re-classified (same place, new class), AssetSpecs added; optionally another walk or seed.
    Raises SceneError for an id the scene does not have."""
    move, reclassify = dict(move or {}), dict(reclassify or {})
    ids = {a.id for a in scene.assets}
    for i in list(remove) + list(move) + list(reclassify):
        if i not in ids:
            raise SceneError(f"resurvey of {scene.name}: no asset {i!r}")
    for cls in reclassify.values():
        if cls not in CLASS_NAMES:
            raise SceneError(f"resurvey of {scene.name}: unknown class {cls!r}")
    assets = []
    for a in scene.assets:
        if a.id in remove:
            continue
        b = dataclasses.replace(a)
        if a.id in move:
            b.position_m = [float(p + d) for p, d in zip(a.position_m, move[a.id])]
        if a.id in reclassify:
            b.cls = reclassify[a.id]
        assets.append(b)
    assets += list(add)
    survey = dataclasses.replace(scene.survey, path_m=path_m or scene.survey.path_m)
    return dataclasses.replace(scene, assets=assets, survey=survey, seed=scene.seed if seed is None else seed)


def quick_smoke(end_x_m: float = 8.0, spacing_m: float = 0.7) -> Scene:
    """The smoke scene as the quick tests and benchmarks walk it: 1024x512 frames every `spacing_m` along the
    corridor's axis from x = 1 m to `end_x_m` (0.7 m to 8 m: 11 frames; seconds to render, ~30 s of SfM)."""
    sc = load_scene(resources.scene_path("smoke"))
    sc.survey.resolution = (1024, 512)
    sc.survey.path_m = [[1.0, 1.1], [end_x_m, 1.1]]
    sc.survey.spacing_m = spacing_m
    return sc
