"""Generate an IFC4X3 model of a corridor loop with ifcopenshell.api.

Layout (model XY, metres): the corridor is the ring between the outer rectangle
[0, L] x [0, D] and the inner block [w, L-w] x [w, D-w]; its free floor area is
exactly 2w(L+D) - 4w². Outer walls stand outside the ring, inner walls inside the
block, so wall faces bound the ring exactly. The inner block is split into
`rooms` rooms by partition walls, each with a door (an opening filled by an
IfcDoor) on the south corridor. Spaces: four corridor segments and the rooms.
A floor slab and a ceiling (IfcCovering CEILING) close it.

GlobalIds and the header timestamp come from the seed, so the same scene gives
the same file byte for byte.
"""
from __future__ import annotations

import random
import uuid

import ifcopenshell
import ifcopenshell.api.aggregate
import ifcopenshell.api.context
import ifcopenshell.api.feature
import ifcopenshell.api.geometry
import ifcopenshell.api.root
import ifcopenshell.api.spatial
import ifcopenshell.api.unit
import ifcopenshell.guid
import numpy as np
from ifcopenshell.util.shape_builder import ShapeBuilder

from firebim.bim_writer.ifc_io import canonical_order, owner_settings

from .scene import Generate

DOOR_W, DOOR_H = 0.9, 2.1


class Model:
    def __init__(self, schema: str = "IFC4X3_ADD2", units: str = "m"):
        self.f = ifcopenshell.file(schema=schema)
        self.project = ifcopenshell.api.root.create_entity(self.f, ifc_class="IfcProject", name="firebim corridor loop")
        if units == "mm":
            length = ifcopenshell.api.unit.add_si_unit(self.f, unit_type="LENGTHUNIT", prefix="MILLI")
        else:
            length = ifcopenshell.api.unit.add_si_unit(self.f, unit_type="LENGTHUNIT")
        area = ifcopenshell.api.unit.add_si_unit(self.f, unit_type="AREAUNIT")
        volume = ifcopenshell.api.unit.add_si_unit(self.f, unit_type="VOLUMEUNIT")
        ifcopenshell.api.unit.assign_unit(self.f, units=[length, area, volume])
        self.scale = 1000.0 if units == "mm" else 1.0  # project units per metre
        model = ifcopenshell.api.context.add_context(self.f, context_type="Model")
        self.body = ifcopenshell.api.context.add_context(self.f, context_type="Model", context_identifier="Body",
                                                         target_view="MODEL_VIEW", parent=model)
        self.site = ifcopenshell.api.root.create_entity(self.f, ifc_class="IfcSite", name="Site")
        self.building = ifcopenshell.api.root.create_entity(self.f, ifc_class="IfcBuilding", name="Building")
        self.storey = ifcopenshell.api.root.create_entity(self.f, ifc_class="IfcBuildingStorey", name="Level 1")
        ifcopenshell.api.aggregate.assign_object(self.f, products=[self.site], relating_object=self.project)
        ifcopenshell.api.aggregate.assign_object(self.f, products=[self.building], relating_object=self.site)
        ifcopenshell.api.aggregate.assign_object(self.f, products=[self.storey], relating_object=self.building)
        self.storey.Elevation = 0.0
        self.builder = ShapeBuilder(self.f)

    def place(self, element, x: float, y: float, z: float = 0.0, yaw_rad: float = 0.0) -> None:
        m = np.eye(4)
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        m[:2, :2] = [[c, -s], [s, c]]
        m[:3, 3] = [x, y, z]
        ifcopenshell.api.geometry.edit_object_placement(self.f, product=element, matrix=m, is_si=True)

    def box(self, element, dx: float, dy: float, dz: float, ox: float = 0.0, oy: float = 0.0, oz: float = 0.0):
        """A box body in the element's local frame (metres), from (ox, oy, oz)."""
        k = self.scale
        curve = self.builder.rectangle(size=(dx * k, dy * k), position=(ox * k, oy * k))
        solid = self.builder.extrude(curve, magnitude=dz * k, position=(0.0, 0.0, oz * k))
        rep = self.builder.get_representation(self.body, [solid])
        ifcopenshell.api.geometry.assign_representation(self.f, product=element, representation=rep)
        return rep

    def element(self, ifc_class: str, name: str, x0, y0, x1, y1, z0, z1, predefined: str | None = None,
                container=None):
        e = ifcopenshell.api.root.create_entity(self.f, ifc_class=ifc_class, name=name, predefined_type=predefined)
        if container is not False:
            ifcopenshell.api.spatial.assign_container(self.f, products=[e], relating_structure=container or self.storey)
        self.place(e, x0, y0, z0)
        self.box(e, x1 - x0, y1 - y0, z1 - z0)
        return e

    def finish(self, seed: int) -> ifcopenshell.file:
        rng = random.Random(seed)
        for e in sorted(self.f.by_type("IfcRoot"), key=lambda e: e.id()):
            e.GlobalId = ifcopenshell.guid.compress(uuid.UUID(int=rng.getrandbits(128), version=4).hex)
        for oh in self.f.by_type("IfcOwnerHistory"):
            oh.CreationDate = 1767225600
        canonical_order(self.f)
        self.f.header.file_name.time_stamp = "2026-01-01T00:00:00"
        return self.f


def corridor_loop(gen: Generate, seed: int = 0, schema: str = "IFC4X3_ADD2") -> ifcopenshell.file:
    """The generated corridor-loop model (see module docstring)."""
    L, D, w = gen.length_m, gen.depth_m, gen.width_m
    if L <= 2 * w + 1 or D <= 2 * w + 1:
        raise ValueError(f"corridor loop {L}x{D} m is too small for a {w} m corridor")
    with owner_settings():  # no owner history stamped with the current time: reproducible bytes
        return _corridor_loop(gen, seed, schema)


def _corridor_loop(gen: Generate, seed: int, schema: str) -> ifcopenshell.file:
    L, D, w, H, t = gen.length_m, gen.depth_m, gen.width_m, gen.height_m, gen.wall_thickness_m
    m = Model(schema, gen.units)
    walls = {
        "Outer S": (-t, -t, L + t, 0), "Outer N": (-t, D, L + t, D + t),
        "Outer W": (-t, 0, 0, D), "Outer E": (L, 0, L + t, D),
        "Inner S": (w, w, L - w, w + t), "Inner N": (w, D - w - t, L - w, D - w),
        "Inner W": (w, w + t, w + t, D - w - t), "Inner E": (L - w - t, w + t, L - w, D - w - t),
    }
    wall_el = {n: m.element("IfcWall", n, *xy, 0.0, H, "SOLIDWALL") for n, xy in walls.items()}
    # rooms in the inner block, partitions between them, a door from the south corridor into each
    x_in0, x_in1 = w + t, L - w - t
    n = max(gen.rooms, 1)
    edges = np.linspace(x_in0, x_in1, n + 1)
    for i, x in enumerate(edges[1:-1]):
        m.element("IfcWall", f"Partition {i + 1}", x - t / 2, w + t, x + t / 2, D - w - t, 0.0, H, "PARTITIONING")
    for i in range(n):
        cx = (edges[i] + edges[i + 1]) / 2
        opening = ifcopenshell.api.root.create_entity(m.f, ifc_class="IfcOpeningElement", name=f"Door opening {i + 1}")
        m.place(opening, cx - DOOR_W / 2, w - 0.05, 0.0)
        m.box(opening, DOOR_W, t + 0.1, DOOR_H)
        ifcopenshell.api.feature.add_feature(m.f, feature=opening, element=wall_el["Inner S"])
        door = ifcopenshell.api.root.create_entity(m.f, ifc_class="IfcDoor", name=f"Door {i + 1}",
                                                   predefined_type="DOOR")
        ifcopenshell.api.spatial.assign_container(m.f, products=[door], relating_structure=m.storey)
        m.place(door, cx - DOOR_W / 2, w, 0.0)
        m.box(door, DOOR_W, 0.05, DOOR_H, oy=t / 2 - 0.025)
        door.OverallWidth, door.OverallHeight = DOOR_W * m.scale, DOOR_H * m.scale
        ifcopenshell.api.feature.add_filling(m.f, opening=opening, element=door)
        sp = ifcopenshell.api.root.create_entity(m.f, ifc_class="IfcSpace", name=f"Room {i + 1}",
                                                 predefined_type="INTERNAL")
        ifcopenshell.api.aggregate.assign_object(m.f, products=[sp], relating_object=m.storey)
        x0 = edges[i] + (t / 2 if i else 0)
        x1 = edges[i + 1] - (t / 2 if i < n - 1 else 0)
        m.place(sp, x0, w + t, 0.0)
        m.box(sp, x1 - x0, D - 2 * w - 2 * t, H)
    for name, (x0, y0, x1, y1) in {"Corridor S": (0, 0, L, w), "Corridor N": (0, D - w, L, D),
                                   "Corridor W": (0, w, w, D - w), "Corridor E": (L - w, w, L, D - w)}.items():
        sp = ifcopenshell.api.root.create_entity(m.f, ifc_class="IfcSpace", name=name, predefined_type="INTERNAL")
        sp.LongName = "Corridor"
        ifcopenshell.api.aggregate.assign_object(m.f, products=[sp], relating_object=m.storey)
        m.place(sp, x0, y0, 0.0)
        m.box(sp, x1 - x0, y1 - y0, H)
    m.element("IfcSlab", "Floor", -t, -t, L + t, D + t, -0.2, 0.0, "FLOOR")
    m.element("IfcCovering", "Ceiling", -t, -t, L + t, D + t, H, H + 0.05, "CEILING")
    return m.finish(seed)


def corridor_area_m2(gen: Generate) -> float:
    return 2 * gen.width_m * (gen.length_m + gen.depth_m) - 4 * gen.width_m ** 2
