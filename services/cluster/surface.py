"""BIM-surface rays: where an asset's detection rays meet the model's own walls, ceilings and slabs.

Wall- and ceiling-mounted assets sit on the model's surfaces. Once the reconstruction is aligned to
the model, each detection ray of an asset (camera centre -> the instance's mask centre, in model
coordinates) is cast into the model's surfaces (Open3D RaycastingScene over the tessellated IFC
elements); the first hits near the asset's triangulated position vote, and their robust centre (median,
then the median of the hits within `agree_m` of it, twice) is where the asset meets the surface; its
centre lies half the class's typical depth in front of it, along the surface normal. Rays that
hit another surface (a door jamb, the far wall past a small sign) fall outside `max_offset_m` and are
ignored; too few agreeing rays leave the triangulated position as it was.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from firebim.runtime.ifcmapping import MAPPING

SURFACE_KINDS = ("wall", "ceiling", "slab", "other")   # not windows: rays pass through glass


@dataclasses.dataclass
class SurfaceParams:
    # Hits farther than this from the triangulated position belong to another surface, metres.
    max_offset_m: float = 0.5
    # Hits within this of the consensus agree with it, metres.
    agree_m: float = 0.12
    # Fewest agreeing rays for a surface position.
    min_rays: int = 3


def surface_scene(elements):
    """A RaycastingScene of the model's surfaces (ifcmodel.ElementMesh list, model metres)."""
    import open3d as o3d
    scene = o3d.t.geometry.RaycastingScene()
    n = 0
    for el in elements:
        if el.kind in SURFACE_KINDS and not el.ifc_class == "IfcSpace":
            scene.add_triangles(o3d.core.Tensor(el.verts.astype(np.float32)),
                                o3d.core.Tensor(el.tris.astype(np.uint32)))
            n += 1
    return scene if n else None


def surface_point(rays: np.ndarray, scene, prior: np.ndarray, params: SurfaceParams = SurfaceParams()):
    """(surface point, unit normal towards the cameras, agreeing rays, RMS spread) from rays (n, 6)
    in model coordinates, or None."""
    import open3d as o3d
    P = params
    if rays is None or len(rays) < P.min_rays or scene is None:
        return None
    hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
    t = hit["t_hit"].numpy()
    N = hit["primitive_normals"].numpy().astype(np.float64)
    ok = np.isfinite(t)
    H = rays[ok, :3] + t[ok, None] * rays[ok, 3:]
    N = N[ok] * -np.sign(np.sum(N[ok] * rays[ok, 3:], axis=1, keepdims=True))   # face the camera
    keep = np.linalg.norm(H - prior, axis=1) < P.max_offset_m
    H, N = H[keep], N[keep]
    if len(H) < P.min_rays:
        return None
    c = np.median(H, axis=0)
    for _ in range(2):
        near = np.linalg.norm(H - c, axis=1) < P.agree_m
        if near.sum() < P.min_rays:
            return None
        c = np.median(H[near], axis=0)
    n = N[near].mean(axis=0)
    n /= np.linalg.norm(n)
    d = np.linalg.norm(H[near] - c, axis=1)
    return c, n, int(near.sum()), float(np.sqrt(np.mean(d ** 2)))


def standoff_m(cls: str, normal: np.ndarray) -> float:
    """Distance from the mounting surface to an asset's centre: half its typical depth (the bodies
    of DESIGN §3.8: box depth, or a cylinder's radius on a wall / half its height on a ceiling)."""
    m = MAPPING[cls]
    if m.body == "cylinder":
        return m.size_m[1] / 2 if abs(normal[2]) > 0.7 else m.size_m[0]
    return m.size_m[2] / 2


def surface_position(cls: str, rays: np.ndarray, scene, prior: np.ndarray,
                     params: SurfaceParams = SurfaceParams()) -> np.ndarray | None:
    """The asset's centre from its rays: the surface consensus plus its standoff along the normal."""
    hit = surface_point(rays, scene, prior, params)
    if hit is None:
        return None
    c, n, _, _ = hit
    return c + n * standoff_m(cls, n)


def rays_to_model(rays: np.ndarray, sim) -> np.ndarray:
    """Rays (n, 6) from reconstruction to model coordinates through a Similarity."""
    O = sim.apply(rays[:, :3])
    D = rays[:, 3:] @ sim.rotation.T
    D /= np.linalg.norm(D, axis=1, keepdims=True)
    return np.concatenate([O, D], 1)
