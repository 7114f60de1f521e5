"""Tessellate an IFC model's building elements in world coordinates (metres) with ifcopenshell.geom."""
from __future__ import annotations

import dataclasses
import fnmatch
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
        return kind_of(self.ifc_class)


def kind_of(c: str) -> str:
    """What an IFC class is to the alignment, the report and the flags: wall, ceiling, slab, window or other."""
    if c.startswith("IfcWall") or c in ("IfcCurtainWall", "IfcPlate", "IfcColumn"):
        return "wall"
    if c == "IfcCovering":
        return "ceiling"
    if c in ("IfcSlab", "IfcRoof"):
        return "slab"
    if c == "IfcWindow":
        return "window"
    return "other"


# The rendered classes that bound a building (walls, slabs, ceilings): all the report's plans and the outside flag
# need, so the writer need not tessellate furniture, windows, stairs and its own assets a second time.
SHELL = tuple(c for c in RENDERED if kind_of(c) in ("wall", "slab", "ceiling"))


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


def space_count(storey) -> int:
    """How many IfcSpaces a storey holds (decomposes into)."""
    return sum(1 for rel in (storey.IsDecomposedBy or ()) for o in rel.RelatedObjects if o.is_a("IfcSpace"))


def choose_storey(f: ifcopenshell.file, name: str | None, path: str = "model"):
    """The storey to survey: by name, else the one holding the most spaces (the lowest of
    equals; foundation levels hold none); with its z range (metres)."""
    levels = storeys(f)
    if not levels:
        raise ModelError(f"IFC model {path} has no IfcBuildingStorey: cannot tell which floor to survey")
    if name is None:
        spaces = [space_count(s) for _, s in levels]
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


def storey_elements(elements: list[ElementMesh], z0: float, z1: float) -> list[ElementMesh]:
    """The elements of one storey's height range (as tessellate's z_range keeps them)."""
    return [e for e in elements if e.verts[:, 2].max() > z0 - 0.3 and e.verts[:, 2].min() < z1 + 0.3]


def storey_levels(f: ifcopenshell.file) -> list[tuple]:
    """(storey, z0, z1) of every storey, by elevation: the range a survey on it sees."""
    levels = storeys(f)
    return [(s, z, levels[i + 1][0] if i + 1 < len(levels) else z + 4.0) for i, (z, s) in enumerate(levels)]


@dataclasses.dataclass
class SpaceMap:
    """The storey's IfcSpaces rasterised on a plan grid: `labels[row, col]` is an index into `names`
    (-1: no space), row = y. Used to say where a walk stands and to keep it inside named spaces."""
    labels: np.ndarray
    origin: np.ndarray   # xy of cell (0, 0)'s corner, metres
    res_m: float
    names: list          # "A101 Foyer" (Name and LongName)

    def _cells(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(column, row) of each point's cell, and whether it lies on the grid."""
        ij = np.floor((np.asarray(xy, np.float64)[:, :2] - self.origin) / self.res_m).astype(np.int64)
        ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < self.labels.shape[1]) & (ij[:, 1] < self.labels.shape[0])
        return ij, ok

    def at(self, xy: np.ndarray) -> np.ndarray:
        """Space index per point (-1 outside every space or the grid)."""
        ij, ok = self._cells(xy)
        out = np.full(len(ij), -1, np.int64)
        out[ok] = self.labels[ij[ok, 1], ij[ok, 0]]
        return out

    def region(self, indices):
        """A function xy -> bool per point: in one of these spaces (`near_m`: or within that distance)."""
        import cv2   # local: only space maps draw (0.3 s to load); preflight and the portfolio only read storeys
        allowed = np.isin(self.labels, np.asarray(indices)).astype(np.uint8)
        grown = {}

        def inside(xy, near_m: float = 0.0):
            r = int(np.ceil(near_m / self.res_m))
            if r not in grown:
                grown[r] = allowed if r == 0 else cv2.dilate(allowed, cv2.getStructuringElement(
                    cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
            ij, ok = self._cells(xy)
            out = np.zeros(len(ij), bool)
            out[ok] = grown[r][ij[ok, 1], ij[ok, 0]] > 0
            return out
        return inside

    def select(self, patterns) -> np.ndarray:
        """Indices of the spaces that match one of the glob patterns (space_matches)."""
        return np.array([i for i, n in enumerate(self.names) if space_matches(n, patterns)], np.int64)


def space_label(space) -> str:
    """An IfcSpace as a survey names it: its Name and LongName ("A101 Foyer")."""
    return " ".join(str(x) for x in (space.Name, getattr(space, "LongName", None)) if x)


def space_matches(label: str, patterns) -> bool:
    """Whether a space label ("A101 Foyer") matches one of the glob patterns, case-insensitive: the whole
    label, its Name or its LongName ("A1*", "foyer", "A101 Foyer" all match)."""
    low = label.lower()
    parts = [low] + low.split(" ", 1)
    return any(fnmatch.fnmatch(x, p.strip().lower()) for p in patterns if p.strip() for x in parts)


def parse_spaces(text: str | None) -> list[str]:
    """--spaces 'A1*,Kitchen' -> ['A1*', 'Kitchen']."""
    return [p.strip() for p in (text or "").split(",") if p.strip()]


def space_map(f: ifcopenshell.file, z0: float, z1: float, res_m: float = 0.1,
              meshes: list[ElementMesh] | None = None) -> SpaceMap | None:
    """The IfcSpaces of the storey from z0 to z1 (those whose floor lies in it), or None when it has none.
    `meshes`: the model's IfcSpace meshes, tessellated once for several storeys."""
    import cv2   # local: only space maps draw (0.3 s to load); preflight and the portfolio only read storeys
    if meshes is None:
        meshes = tessellate(f, classes=("IfcSpace",))
    spaces = [m for m in meshes if z0 - 0.3 <= m.verts[:, 2].min() < z1 - 0.3]
    if not spaces:
        return None
    names = [space_label(f.by_guid(m.guid)) for m in spaces]
    lo = np.min([m.verts[:, :2].min(0) for m in spaces], axis=0) - 1.0
    hi = np.max([m.verts[:, :2].max(0) for m in spaces], axis=0) + 1.0
    shape = (int(np.ceil((hi[1] - lo[1]) / res_m)) + 1, int(np.ceil((hi[0] - lo[0]) / res_m)) + 1)
    labels = np.full(shape, -1, np.int32)
    # smaller spaces last: where footprints overlap (a stair's shaft in a hall), the smaller one names the cell
    for k in sorted(range(len(spaces)), key=lambda i: -np.ptp(spaces[i].verts[:, 0]) * np.ptp(spaces[i].verts[:, 1])):
        m = spaces[k]
        poly = np.round((m.verts[:, :2] - lo) / res_m * 8).astype(np.int32)   # 3 bits of sub-cell precision
        layer = np.zeros(shape, np.uint8)
        for tri in poly[m.tris]:   # one by one: fillPoly's even-odd rule would cancel a floor by its ceiling
            cv2.fillConvexPoly(layer, tri, 1, shift=3)
        labels[layer > 0] = k
    return SpaceMap(labels, lo, res_m, names)
