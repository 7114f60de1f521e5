"""Tessellate an IFC model's building elements in world coordinates (metres) with ifcopenshell.geom."""
from __future__ import annotations

import dataclasses
import logging

import ifcopenshell
import ifcopenshell.geom
import ifcopenshell.util.element
import ifcopenshell.util.placement
import ifcopenshell.util.unit
import numpy as np

from firebim.runtime.ifcfile import IfcFileError, check_complete

log = logging.getLogger(__name__)

# What a camera in the corridor sees. IfcDoor is left out on purpose: doors on the
# walk path are open, as a surveyor leaves them (paper §3.3.1).
RENDERED = ("IfcWall", "IfcWallStandardCase", "IfcSlab", "IfcCovering", "IfcColumn", "IfcBeam", "IfcStair",
            "IfcStairFlight", "IfcRailing", "IfcRoof", "IfcPlate", "IfcMember", "IfcCurtainWall",
            "IfcBuildingElementProxy", "IfcFurnishingElement", "IfcWindow")


class ModelError(ValueError):
    """An IFC model that cannot be used; the message names the file."""


@dataclasses.dataclass
class ElementMesh:
    guid: str
    ifc_class: str
    name: str
    verts: np.ndarray   # (n, 3) float64, metres, world
    tris: np.ndarray    # (m, 3) int32

    @property
    def kind(self) -> str:
        c = self.ifc_class
        if c.startswith("IfcWall") or c in ("IfcCurtainWall", "IfcPlate", "IfcColumn"):
            return "wall"
        if c == "IfcCovering":
            return "ceiling"
        if c in ("IfcSlab", "IfcRoof"):
            return "slab"
        if c == "IfcWindow":
            return "window"
        return "other"


def open_model(path: str) -> ifcopenshell.file:
    try:
        check_complete(path)
    except IfcFileError as exc:
        raise ModelError(str(exc)) from None
    try:
        return ifcopenshell.open(path)
    except (OSError, RuntimeError, ifcopenshell.Error) as exc:
        raise ModelError(f"IFC model {path}: cannot be read ({exc})") from None


def storeys(f: ifcopenshell.file) -> list:
    """Storeys by elevation (metres)."""
    out = []
    scale = ifcopenshell.util.unit.calculate_unit_scale(f)
    for s in f.by_type("IfcBuildingStorey"):
        m = ifcopenshell.util.placement.get_local_placement(s.ObjectPlacement) if s.ObjectPlacement else np.eye(4)
        z = float(m[2, 3]) * scale if s.ObjectPlacement else float(s.Elevation or 0.0) * scale
        out.append((z, s))
    return sorted(out, key=lambda t: t[0])


def choose_storey(f: ifcopenshell.file, name: str | None, path: str = "model"):
    """The storey to survey: by name, else the one holding the most spaces (the lowest of
    equals; foundation levels hold none); with its z range (metres)."""
    levels = storeys(f)
    if not levels:
        raise ModelError(f"IFC model {path} has no IfcBuildingStorey: cannot tell which floor to survey")
    if name is None:
        spaces = [sum(1 for rel in (s.IsDecomposedBy or ()) for o in rel.RelatedObjects if o.is_a("IfcSpace"))
                  for _, s in levels]
        idx = int(np.argmax(spaces))
    else:
        names = [s.Name for _, s in levels]
        if name not in names:
            raise ModelError(f"IFC model {path}: no storey named {name!r} (storeys: {', '.join(map(str, names))})")
        idx = names.index(name)
    z0 = levels[idx][0]
    z1 = levels[idx + 1][0] if idx + 1 < len(levels) else z0 + 4.0
    return levels[idx][1], z0, z1


def tessellate(f: ifcopenshell.file, classes=RENDERED, z_range: tuple | None = None,
               threads: int = 1) -> list[ElementMesh]:
    """Triangle meshes of the elements of `classes` in world coordinates (model units).

    One geometry thread by default: ifcopenshell's multi-threaded iterator has a record of native
    crashes and freezes (IfcOpenShell issues #867, #894, #5490), it runs here inside services'
    worker threads next to Zenoh's, and on the benchmark and sample models it is no faster
    (case-two 0.09 s with 1 thread vs 0.10-0.13 s with 2; duplex, FZK-Haus 7 s either way)."""
    import ifcopenshell.util.unit  # noqa: F401  (used by storeys)
    settings = ifcopenshell.geom.settings()
    settings.set("use-world-coords", True)
    settings.set("weld-vertices", False)
    elements = [e for c in classes for e in f.by_type(c, include_subtypes=False)] if classes else None
    if not elements:
        return []
    it = ifcopenshell.geom.iterator(settings, f, max(1, threads), include=elements)
    out: list[ElementMesh] = []
    if not it.initialize():
        return out
    while True:
        shape = it.get()
        verts = np.asarray(shape.geometry.verts, np.float64).reshape(-1, 3)
        tris = np.asarray(shape.geometry.faces, np.int32).reshape(-1, 3)
        el = f.by_id(shape.id)
        if len(tris) and (z_range is None or (verts[:, 2].max() > z_range[0] - 0.3 and verts[:, 2].min() < z_range[1] + 0.3)):
            out.append(ElementMesh(el.GlobalId, el.is_a(), el.Name or "", verts, tris))
        if not it.next():
            break
    out.sort(key=lambda m: m.guid)
    return out
