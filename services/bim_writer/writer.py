"""Write located assets into an IFC model with ifcopenshell.api (IFC4X3, IFC4, IFC2X3).

Per asset: an occurrence of the mapped class with its element type (MAPPING),
contained in the storey whose level it is on and referenced by the space that
holds it, placed at its position (model units), with a simple body, grouped in
a fire-protection system, and `Pset_FirebimDetection` (FireArtClass,
Confidence, SurveyId, Observations, DetectedAt, Method, AssetId, Status).

Hazards handled (DESIGN §3.8): the storey is assigned before the placement
(edit_object_placement makes it relative to the container; is_si=True for
metres); the type carries the predefined/user type because assign_type clears
the occurrence's own; IFC2X3 gets an owner history first; no empty property
set is written; enumerated values are lists; ShapeBuilder works in project
units. Re-enrichment matches earlier firebim assets by class and distance and
updates, adds or marks them missing. The input file is never written.
"""
from __future__ import annotations

import dataclasses
import datetime as dt
import logging
import pathlib

import ifcopenshell
import ifcopenshell.api.context
import ifcopenshell.api.geometry
import ifcopenshell.api.group
import ifcopenshell.api.owner
import ifcopenshell.api.pset
import ifcopenshell.api.root
import ifcopenshell.api.spatial
import ifcopenshell.api.system
import ifcopenshell.api.type
import ifcopenshell.util.element
import ifcopenshell.util.placement
import ifcopenshell.util.unit
import numpy as np
from ifcopenshell.util.shape_builder import ShapeBuilder
from scipy.optimize import linear_sum_assignment

from firebim.runtime.classes import CLASS_NAMES
from firebim.runtime.ifcfile import IfcFileError, check_complete
from firebim.runtime.ifcmapping import MAPPING, TOGGLE_SWITCH_TYPE, resolve
from firebim.runtime.ifcmodel import storeys, tessellate

from .ifc_io import canonical_order, owner_settings

log = logging.getLogger(__name__)
PSET = "Pset_FirebimDetection"
SYSTEM_NAME = "Fire protection (firebim)"


class EnrichError(ValueError):
    """The model cannot be enriched; the message names the file and the reason."""


@dataclasses.dataclass
class Change:
    kind: str            # added, moved, unchanged, removed
    asset_id: str
    cls: str
    global_id: str
    distance_m: float | None = None
    old_position_m: list | None = None
    new_position_m: list | None = None

    def as_dict(self) -> dict:
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None} | {"class": self.cls}


def element_position_m(el) -> np.ndarray:
    f = el.file if hasattr(el, "file") else None
    scale = ifcopenshell.util.unit.calculate_unit_scale(f) if f is not None else 1.0
    m = ifcopenshell.util.placement.get_local_placement(el.ObjectPlacement)
    return m[:3, 3] * scale


def existing_assets(f) -> list[dict]:
    """Elements that an earlier firebim run wrote (they carry Pset_FirebimDetection)."""
    out = []
    scale = ifcopenshell.util.unit.calculate_unit_scale(f)
    for el in f.by_type("IfcProduct"):
        ps = ifcopenshell.util.element.get_pset(el, PSET)
        if not ps or ps.get("FireArtClass") not in CLASS_NAMES:
            continue
        m = ifcopenshell.util.placement.get_local_placement(el.ObjectPlacement)
        out.append({"element": el, "class": ps["FireArtClass"], "id": ps.get("AssetId", el.GlobalId),
                    "position_m": m[:3, 3] * scale, "status": ps.get("Status", "PRESENT"), "pset": ps})
    return out


def ifc2x3_owner(f):
    """(person and organisation, application) for IFC2X3, which needs an owner history."""
    pao = (f.by_type("IfcPersonAndOrganization") or [None])[0]
    if pao is None:
        person = ifcopenshell.api.owner.add_person(f, identification="firebim", family_name="firebim")
        org = ifcopenshell.api.owner.add_organisation(f, identification="firebim", name="firebim")
        pao = ifcopenshell.api.owner.add_person_and_organisation(f, person=person, organisation=org)
    app = next((a for a in f.by_type("IfcApplication") if a.ApplicationIdentifier == "firebim"), None)
    if app is None:
        app = ifcopenshell.api.owner.add_application(
            f, application_developer=pao.TheOrganization, version="0.1", application_full_name="firebim",
            application_identifier="firebim")
    return pao, app


class _Writer:
    def __init__(self, f: ifcopenshell.file, path: str):
        self.f = f
        self.path = path
        self.schema = f.schema_identifier if hasattr(f, "schema_identifier") else f.schema
        self.is2x3 = self.schema.upper().startswith("IFC2X3")
        self.scale = ifcopenshell.util.unit.calculate_unit_scale(f)  # metres per project unit
        self.types: dict[str, object] = {}
        self.body = self._body_context()
        self.builder = ShapeBuilder(f)
        self.system = self._system()
        self.storeys = storeys(f)
        if not self.storeys:
            raise EnrichError(f"{path}: the model has no IfcBuildingStorey to hold the assets")
        self._spaces = None

    def _body_context(self):
        for c in self.f.by_type("IfcGeometricRepresentationSubContext"):
            if c.ContextIdentifier == "Body":
                return c
        model = next((c for c in self.f.by_type("IfcGeometricRepresentationContext")
                      if not c.is_a("IfcGeometricRepresentationSubContext") and c.ContextType == "Model"), None)
        if model is None:
            model = ifcopenshell.api.context.add_context(self.f, context_type="Model")
        return ifcopenshell.api.context.add_context(self.f, context_type="Model", context_identifier="Body",
                                                    target_view="MODEL_VIEW", parent=model)

    def _system(self):
        for s in self.f.by_type("IfcSystem"):
            if s.Name == SYSTEM_NAME:
                return s
        sys_cls = "IfcSystem" if self.is2x3 else "IfcDistributionSystem"
        s = ifcopenshell.api.system.add_system(self.f, ifc_class=sys_cls)
        s.Name = SYSTEM_NAME
        if not self.is2x3:
            s.PredefinedType = "FIREPROTECTION"
        return s

    def storey_for(self, z_m: float):
        chosen = self.storeys[0][1]
        for elev, st in self.storeys:
            if elev <= z_m + 0.05:
                chosen = st
        return chosen

    def space_for(self, p_m: np.ndarray):
        if self._spaces is None:
            import open3d as o3d
            meshes = tessellate(self.f, classes=("IfcSpace",))
            self._spaces = []
            for m in meshes:
                scene = o3d.t.geometry.RaycastingScene()
                scene.add_triangles(o3d.core.Tensor(m.verts.astype(np.float32)), o3d.core.Tensor(m.tris.astype(np.uint32)))
                self._spaces.append((self.f.by_guid(m.guid), scene))
        best, best_d = None, 0.6
        q = o3d_tensor(p_m)
        for space, scene in self._spaces:
            inside = scene.compute_occupancy(q).numpy()[0] > 0.5
            d = 0.0 if inside else float(scene.compute_distance(q).numpy()[0])
            if d < best_d:
                best, best_d = space, d
        return best

    def element_type(self, cls: str):
        if cls in self.types:
            return self.types[cls]
        occ, type_cls, predefined, user = resolve(cls, self.schema)
        name = f"firebim {cls}"
        typ = next((t for t in self.f.by_type(type_cls) if t.Name == name), None) if type_cls else None
        if type_cls and typ is None:
            typ = ifcopenshell.api.root.create_entity(self.f, ifc_class=type_cls, name=name,
                                                      predefined_type=predefined if predefined else None)
            if user and hasattr(typ, "ElementType"):
                typ.ElementType = user
            if cls in TOGGLE_SWITCH_TYPE and not self.is2x3:
                ps = ifcopenshell.api.pset.add_pset(self.f, product=typ, name="Pset_SwitchingDeviceTypeToggleSwitch")
                ifcopenshell.api.pset.edit_pset(self.f, pset=ps,
                                                properties={"ToggleSwitchType": [TOGGLE_SWITCH_TYPE[cls]]})
        self.types[cls] = typ
        return typ

    def body_rep(self, cls: str):
        m = MAPPING[cls]
        k = 1.0 / self.scale
        if m.body == "cylinder":
            r, h = m.size_m
            curve = self.builder.circle(radius=r * k)
            solid = self.builder.extrude(curve, magnitude=h * k, position=(0.0, 0.0, -h * k / 2))
        else:
            w, h, d = m.size_m
            curve = self.builder.rectangle(size=(w * k, d * k), position=(-w * k / 2, -d * k / 2))
            solid = self.builder.extrude(curve, magnitude=h * k, position=(0.0, 0.0, -h * k / 2))
        return self.builder.get_representation(self.body, [solid])

    def add(self, asset: dict, survey_id: str, detected_at: str):
        cls = asset["class"]
        occ, type_cls, predefined, user = resolve(cls, self.schema)
        el = ifcopenshell.api.root.create_entity(
            self.f, ifc_class=occ, name=f"{cls} {asset['id']}",
            predefined_type=None if self.is2x3 or occ in ("IfcFlowTerminal",) else predefined)
        typ = self.element_type(cls)
        if typ is not None:
            ifcopenshell.api.type.assign_type(self.f, related_objects=[el], relating_type=typ,
                                              should_map_representations=False)
        elif user:
            el.ObjectType = user
        p = np.asarray(asset["position_m"], np.float64)
        storey = self.storey_for(float(p[2]))
        ifcopenshell.api.spatial.assign_container(self.f, products=[el], relating_structure=storey)
        self.place(el, p)
        ifcopenshell.api.geometry.assign_representation(self.f, product=el, representation=self.body_rep(cls))
        space = self.space_for(p)
        if space is not None:
            ifcopenshell.api.spatial.reference_structure(self.f, products=[el], relating_structure=space)
        if el.is_a("IfcDistributionElement"):
            ifcopenshell.api.system.assign_system(self.f, products=[el], system=self.system)
        else:  # signs and proxies are not distribution elements: plain group membership
            ifcopenshell.api.group.assign_group(self.f, products=[el], group=self.system)
        self.write_pset(el, asset, survey_id, detected_at, "PRESENT")
        common = MAPPING[cls].common_pset
        if common and not self.is2x3 and typ is not None:
            ps = ifcopenshell.api.pset.add_pset(self.f, product=el, name=common)
            ifcopenshell.api.pset.edit_pset(self.f, pset=ps,
                                            properties={"Reference": str(asset["id"]), "Status": ["NEW"]})
        return el, storey, space

    def place(self, el, p_m: np.ndarray) -> None:
        M = np.eye(4)
        M[:3, 3] = p_m
        ifcopenshell.api.geometry.edit_object_placement(self.f, product=el, matrix=M, is_si=True)

    def write_pset(self, el, asset: dict, survey_id: str, detected_at: str, status: str) -> None:
        ps = ifcopenshell.util.element.get_pset(el, PSET)
        pset = self.f.by_id(ps["id"]) if ps else ifcopenshell.api.pset.add_pset(self.f, product=el, name=PSET)
        props = {"FireArtClass": asset["class"], "Confidence": float(asset.get("confidence", 0.0)),
                 "SurveyId": survey_id, "Observations": int(asset.get("observations", len(asset.get("frames", [])))),
                 "DetectedAt": detected_at, "Method": str(asset.get("method", "")), "AssetId": str(asset["id"]),
                 "Status": status}
        if asset.get("model"):
            props["Model"] = str(asset["model"])  # the recognition model: file name and sha256
        ifcopenshell.api.pset.edit_pset(self.f, pset=pset, properties=props)


def o3d_tensor(p):
    import open3d as o3d
    return o3d.core.Tensor(np.asarray(p, np.float32).reshape(1, 3))


def enrich(in_path: str, out_path: str, assets: list[dict], survey_id: str, detected_at: str | None = None,
           match_dist_m: float = 1.5, moved_m: float = 0.25) -> dict:
    """Write `assets` (model coordinates, metres) into a copy of `in_path`. Returns changes and inventory."""
    src, dst = pathlib.Path(in_path), pathlib.Path(out_path)
    if dst.resolve() == src.resolve():
        raise EnrichError(f"{in_path}: refusing to overwrite the input model; give another --out")
    try:
        check_complete(src)
        f = ifcopenshell.open(str(src))
    except IfcFileError as exc:
        raise EnrichError(str(exc)) from None
    except (OSError, RuntimeError, ifcopenshell.Error) as exc:
        raise EnrichError(f"{in_path}: not a readable IFC model ({exc})") from None
    for a in assets:
        if a["class"] not in CLASS_NAMES:
            raise EnrichError(f"asset {a.get('id')}: unknown class {a['class']!r}")
    detected_at = detected_at or dt.datetime.now(dt.timezone.utc).replace(microsecond=0).isoformat()
    if (f.schema_identifier if hasattr(f, "schema_identifier") else f.schema).upper().startswith("IFC2X3"):
        with owner_settings(None, None):
            pao, app = ifc2x3_owner(f)
    else:
        pao, app = None, None
    with owner_settings(pao, app):
        return _enrich(f, in_path, dst, assets, survey_id, detected_at, match_dist_m, moved_m)


def _enrich(f, in_path, dst, assets, survey_id, detected_at, match_dist_m, moved_m) -> dict:
    w = _Writer(f, in_path)
    old = [o for o in existing_assets(f) if o["status"] != "MISSING"]
    changes: list[Change] = []
    used_old, used_new = set(), set()
    for cls in CLASS_NAMES:
        O = [i for i, o in enumerate(old) if o["class"] == cls]
        N = [i for i, a in enumerate(assets) if a["class"] == cls]
        if not O or not N:
            continue
        D = np.linalg.norm(np.array([old[i]["position_m"] for i in O])[:, None] -
                           np.array([assets[j]["position_m"] for j in N], np.float64)[None], axis=2)
        r, c = linear_sum_assignment(np.where(D <= match_dist_m, D, 1e6))
        for a, b in zip(r, c):
            if D[a, b] > match_dist_m:
                continue
            o, n = old[O[a]], assets[N[b]]
            used_old.add(O[a])
            used_new.add(N[b])
            el = o["element"]
            d = float(D[a, b])
            n = dict(n, id=o["id"])
            if d > moved_m:
                w.place(el, np.asarray(n["position_m"], np.float64))
                changes.append(Change("moved", o["id"], cls, el.GlobalId, d, o["position_m"].tolist(),
                                      list(map(float, n["position_m"]))))
            else:
                changes.append(Change("unchanged", o["id"], cls, el.GlobalId, d))
            w.write_pset(el, n, survey_id, detected_at, "PRESENT")
    for i, o in enumerate(old):
        if i not in used_old:
            w.write_pset(o["element"], {"class": o["class"], "id": o["id"], "confidence": 0.0, "observations": 0,
                                        "method": o["pset"].get("Method", "")}, survey_id, detected_at, "MISSING")
            changes.append(Change("removed", o["id"], o["class"], o["element"].GlobalId,
                                  old_position_m=o["position_m"].tolist()))
    for j, a in enumerate(assets):
        if j in used_new:
            continue
        el, _, _ = w.add(a, survey_id, detected_at)
        changes.append(Change("added", str(a["id"]), a["class"], el.GlobalId,
                              new_position_m=list(map(float, a["position_m"]))))
    canonical_order(f)
    dst.parent.mkdir(parents=True, exist_ok=True)
    f.write(str(dst))
    return {"changes": [c.as_dict() for c in changes], "inventory": inventory(f, w)}


def inventory(f, w: _Writer | None = None) -> list[dict]:
    """Present firebim assets of a model: the asset format plus confidence, storey, space and GlobalId."""
    out = []
    for o in existing_assets(f):
        if o["status"] == "MISSING":
            continue
        el = o["element"]
        storey = ifcopenshell.util.element.get_container(el)
        refs = [r.RelatingStructure for r in getattr(el, "ReferencedInStructures", ()) or ()]
        space = next((r for r in refs if r.is_a("IfcSpace")), None)
        out.append({"id": o["id"], "class": o["class"], "position_m": np.round(o["position_m"], 4).tolist(),
                    "confidence": o["pset"].get("Confidence"), "observations": o["pset"].get("Observations"),
                    "method": o["pset"].get("Method"), "storey": storey.Name if storey else None,
                    "space": (space.LongName or space.Name) if space else None, "global_id": el.GlobalId,
                    "ifc_class": el.is_a()})
    return sorted(out, key=lambda a: a["id"])
