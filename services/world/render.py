"""Ray-cast equirectangular panoramas of a building with assets (Open3D RaycastingScene).

Surfaces get a solid-looking texture that SIFT can match: multi-octave value
noise (DESIGN §6: tiled noise fails), looked up by the dominant axis of the
surface normal from one of three large noise images (period 41 m, with a random
offset per element so no two walls look alike). Assets get their procedural
images (`assets.py`). The surveyor is analytic geometry (a body cylinder, a head
sphere and the camera stick) under the camera. Shading is a soft headlight.
Output per frame: BGR image, per-pixel instance ids (0 = building,
k = asset k, 65535 = surveyor) and the range in metres.
"""
from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import open3d as o3d

from firebim.runtime import panorama as pano

from .assets import AssetModel, Part
from firebim.runtime.ifcmodel import ElementMesh
from .scene import LOOKS

SURVEYOR_ID = 65535
TEX_SIZE = 4096
TEX_M_PER_PX = 0.01

BASE_COLOURS = {  # BGR
    "wall": [(200, 205, 210), (180, 195, 205), (210, 200, 190), (170, 180, 175), (190, 190, 200)],
    "slab": [(90, 100, 110), (70, 85, 105), (110, 110, 100)],
    "ceiling": [(225, 228, 230), (215, 220, 222)],
    "window": [(200, 170, 140)],
    "other": [(120, 140, 160), (150, 120, 110)],
}


def noise_texture(rng: np.random.Generator, size: int = TEX_SIZE) -> np.ndarray:
    """Multi-octave value noise, uint8, size x size."""
    acc = np.zeros((size, size), np.float32)
    # mid and high octaves carry the corners SIFT needs; the low ones give large-scale variation
    for cells, amp in ((8, 0.5), (32, 0.6), (128, 0.9), (512, 1.0), (1024, 0.8)):
        cells = max(2, cells * size // TEX_SIZE)
        small = rng.random((cells, cells), dtype=np.float32)
        acc += amp * cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
    acc -= acc.min()
    acc /= acc.max()
    return (acc * 255).astype(np.uint8)


@dataclasses.dataclass
class PlacedAsset:
    index: int                   # 1-based instance id in the instance maps
    asset_id: str
    cls: str
    model: AssetModel
    world_from_local: np.ndarray  # 4x4

    @property
    def position_m(self) -> np.ndarray:
        c = self.model.centre_local
        return self.world_from_local[:3, :3] @ c + self.world_from_local[:3, 3]


def _part_rotation(axis: str) -> np.ndarray:
    if axis == "y":
        return np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # columns: (1,0,0), (0,0,-1), (0,1,0)
    if axis == "x":
        return np.array([[0, 0, 1.0], [1.0, 0, 0], [0, 1.0, 0]])   # columns: (0,1,0), (0,0,1), (1,0,0)
    return np.eye(3)


def part_transform(part: Part) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = _part_rotation(part.axis) if part.shape in ("cylinder", "frustum") else np.eye(3)
    T[:3, 3] = part.offset
    return T


def part_mesh(part: Part) -> o3d.geometry.TriangleMesh:
    if part.shape == "box":
        w, h, d = part.size
        m = o3d.geometry.TriangleMesh.create_box(w, h, d)
        m.translate((-w / 2, -h / 2, -d / 2))
    elif part.shape == "sphere":
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=12)
        v = np.asarray(m.vertices) * np.asarray(part.size, np.float64)[None, :]
        m.vertices = o3d.utility.Vector3dVector(v)
    elif part.shape == "frustum":
        r0, length, r1 = part.size
        m = o3d.geometry.TriangleMesh.create_cylinder(1.0, length, resolution=24, split=1)
        v = np.asarray(m.vertices).copy()
        v[:, :2] *= (r0 + (r1 - r0) * (v[:, 2:] / length + 0.5))
        m.vertices = o3d.utility.Vector3dVector(v)
    else:
        r, length = part.size
        m = o3d.geometry.TriangleMesh.create_cylinder(r, length, resolution=24, split=1)
    return m


class World:
    """A building, its assets and the textures; renders panoramas."""

    def __init__(self, elements: list[ElementMesh], assets: list[PlacedAsset], seed: int = 0, look: str = "classic",
                 wall_texture: float = 1.0, lights: np.ndarray | None = None, floor_texture: float | None = None,
                 ceiling_texture: float | None = None, ceiling_bounce: float = 0.0):
        if look not in LOOKS:
            raise ValueError(f"unknown look {look!r} (one of {', '.join(LOOKS)})")
        self.look = look
        self.wall_texture = float(wall_texture)
        self.floor_texture = self.wall_texture if floor_texture is None else float(floor_texture)
        self.ceiling_texture = None if ceiling_texture is None else float(ceiling_texture)
        self.ceiling_bounce = float(ceiling_bounce)
        self.lights = np.zeros((0, 4), np.float32) if lights is None else np.asarray(lights, np.float32).reshape(-1, 4)
        rng = np.random.default_rng(seed)
        self.textures = [noise_texture(rng) for _ in range(3)]
        self.fine = noise_texture(np.random.default_rng(seed + 1), 1024)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.geom: dict[int, tuple] = {}
        self.elements = elements
        for el in elements:
            gid = self.scene.add_triangles(o3d.core.Tensor(el.verts.astype(np.float32)),
                                           o3d.core.Tensor(el.tris.astype(np.uint32)))
            palette = BASE_COLOURS.get(el.kind, BASE_COLOURS["other"])
            colour = np.array(palette[rng.integers(len(palette))], np.float32)
            self.geom[gid] = ("building", colour, rng.uniform(0, TEX_SIZE, 2), el.kind)
        # the ceilings' paint, from a stream of its own: the draws above (and so every scene rendered before
        # ceiling_texture existed) stay as they were
        crng = np.random.default_rng([seed, 21])
        self.ceiling_colour = {} if self.ceiling_texture is None else {
            gid: np.array(BASE_COLOURS["ceiling"][crng.integers(len(BASE_COLOURS["ceiling"]))], np.float32)
            for gid in sorted(self.geom)}
        self.assets = assets
        for a in assets:
            for part in a.model.parts:
                world_from_part = a.world_from_local @ part_transform(part)
                m = part_mesh(part)
                m.transform(world_from_part)
                gid = self.scene.add_triangles(o3d.core.Tensor(np.asarray(m.vertices, np.float32)),
                                               o3d.core.Tensor(np.asarray(m.triangles, np.uint32)))
                self.geom[gid] = ("asset", a, part, np.linalg.inv(world_from_part))
        self._closest = None

    # --- geometry queries used to mount assets ----------------------------
    def cast(self, origins: np.ndarray, dirs: np.ndarray):
        rays = o3d.core.Tensor(np.concatenate([origins, dirs], 1).astype(np.float32))
        ans = self.scene.cast_rays(rays)
        return ans["t_hit"].numpy(), ans["geometry_ids"].numpy(), ans["primitive_normals"].numpy()

    # --- rendering ----------------------------------------------------------
    def render(self, world_from_camera: np.ndarray, width: int, height: int,
               surveyor: dict | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        vv, uu = np.mgrid[0:height, 0:width].astype(np.float32)
        d_cam = pano.equirect_to_dirs(uu, vv, width, height).reshape(-1, 3).astype(np.float32)
        R = world_from_camera[:3, :3].astype(np.float32)
        c = world_from_camera[:3, 3].astype(np.float32)
        d = d_cam @ R.T
        o = np.broadcast_to(c, d.shape)
        t, gids, normals = self.cast(o, d)
        n_rays = len(d)
        colour = np.zeros((n_rays, 3), np.float32)
        inst = np.zeros(n_rays, np.uint16)
        hit = np.isfinite(t)
        if surveyor is not None:
            ts = _surveyor_hits(c.astype(np.float64), d.astype(np.float64), surveyor)
            sv = ts < np.where(hit, t, np.inf)
        else:
            sv = np.zeros(n_rays, bool)
        p = o + d * np.where(hit, t, 0)[:, None]
        real = self.look == "real"
        gloss = np.zeros(n_rays, np.float32) if real else None
        emissive = np.zeros(n_rays, np.float32) if real else None
        for gid in np.unique(gids[hit & ~sv]):
            sel = np.flatnonzero((gids == gid) & hit & ~sv)
            info = self.geom[int(gid)]
            if info[0] == "building":
                if self.ceiling_texture is not None:   # what is seen from below: a ceiling, in its own paint
                    below = (np.abs(normals[sel, 2]) > 0.7) & (d[sel, 2] > 0)
                    up, sel = sel[below], sel[~below]
                    if len(up):
                        colour[up] = self._surface(p[up], normals[up], self.ceiling_colour[int(gid)], info[2],
                                                   self.ceiling_texture)
                if len(sel):
                    colour[sel] = self._surface(p[sel], normals[sel], info[1], info[2],
                                                self.floor_texture if info[3] == "slab" else self.wall_texture)
            else:
                a, part, part_from_world = info[1], info[2], info[3]
                colour[sel] = _asset_colour(part, part_from_world, p[sel], normals[sel])
                colour[sel] *= (0.92 + 0.16 * self._fine(p[sel]))[:, None]
                inst[sel] = a.index
                if real:
                    normals[sel] = smooth_normals(part, part_from_world, p[sel], normals[sel])
                    gloss[sel] = part.gloss
                    emissive[sel] = part.emissive
        if sv.any():
            idx = np.flatnonzero(sv)
            colour[idx] = np.array(surveyor.get("colour", (70, 60, 50)), np.float32) * \
                (0.7 + 0.6 * self._fine(c + d[idx] * ts[idx, None]))[:, None]
            inst[idx] = SURVEYOR_ID
            t = np.where(sv, ts, t)
            normals[idx] = -d[idx]
        miss = ~np.isfinite(t)
        colour[miss] = (235, 225, 215)
        tt = np.where(miss, 0, t)
        if real:
            lit = self._lit(colour, o + d * tt[:, None], normals, d, c, gloss, emissive, miss)
            img = np.clip(lit, 0, 255).astype(np.uint8).reshape(height, width, 3)
        else:
            # soft headlight shading and distance fall-off
            cosang = np.abs(np.einsum("ij,ij->i", normals, d))
            shade = (0.45 + 0.55 * cosang) / (1.0 + 0.02 * tt)
            shade[miss] = 1.0
            img = np.clip(colour * shade[:, None], 0, 255).astype(np.uint8).reshape(height, width, 3)
        rng_m = np.where(miss, 0, t).astype(np.float32).reshape(height, width)
        return img, inst.reshape(height, width), rng_m

    def _lit(self, colour, p, n, d, cam, gloss, emissive, miss) -> np.ndarray:
        """The "real" look: ambient fill, the scene's point lights (inverse-square fall-off, Lambert and
        Blinn-Phong highlights on glossy parts) and unshaded lit panels. No shadows (one cast per light
        and frame would cost more than the whole render)."""
        n = n * np.where(np.einsum("ij,ij->i", n, d) > 0, -1.0, 1.0)[:, None].astype(np.float32)
        v = -d
        cosv = np.abs(np.einsum("ij,ij->i", n, v))
        shade = 0.30 + 0.12 * cosv
        if self.ceiling_bounce > 0:   # the floor's and walls' light, thrown back onto what faces down
            shade += self.ceiling_bounce * np.clip(-n[:, 2], 0.0, 1.0)
        spec = np.zeros(len(p), np.float32)
        if len(self.lights):
            near = self.lights[np.argsort(np.linalg.norm(self.lights[:, :3] - cam[None, :], axis=1))[:8]]
            for lx, ly, lz, power in near:
                lv = np.array([lx, ly, lz], np.float32)[None, :] - p
                dist = np.maximum(np.linalg.norm(lv, axis=1), 0.05)
                lv /= dist[:, None]
                fall = power / (1.0 + np.square(dist / 2.2))
                shade += 0.55 * fall * np.maximum(np.einsum("ij,ij->i", n, lv), 0)
                h = lv + v
                h /= np.maximum(np.linalg.norm(h, axis=1, keepdims=True), 1e-6)
                spec += fall * np.power(np.maximum(np.einsum("ij,ij->i", n, h), 0), 60)
        out = colour * shade[:, None] + (200.0 * gloss * spec)[:, None]
        lit = emissive > 0
        out[lit] = colour[lit] * emissive[lit, None]
        out[miss] = colour[miss]
        return out

    def _lookup(self, tex: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        n = len(a)
        cols = 1024
        rows = (n + cols - 1) // cols
        pad = rows * cols - n
        ma = np.pad(a, (0, pad)).astype(np.float32).reshape(rows, cols)
        mb = np.pad(b, (0, pad)).astype(np.float32).reshape(rows, cols)
        out = cv2.remap(tex, ma, mb, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return out.reshape(-1)[:n].astype(np.float32) / 255.0

    def _fine(self, p: np.ndarray) -> np.ndarray:
        s = 1.0 / 0.004
        return self._lookup(self.fine, (p[:, 0] + p[:, 2]) * s, (p[:, 1] - p[:, 2]) * s)

    def _surface(self, p, n, base, offset, a: float) -> np.ndarray:
        axis = np.abs(n).argmax(axis=1)
        val = np.zeros(len(p), np.float32)
        s = 1.0 / TEX_M_PER_PX
        for ax in range(3):
            sel = axis == ax
            if not sel.any():
                continue
            u_ax, v_ax = [(1, 2), (0, 2), (0, 1)][ax]
            val[sel] = self._lookup(self.textures[ax], p[sel, u_ax] * s + offset[0], p[sel, v_ax] * s + offset[1])
        fine = self._fine(p)
        # a (the surface's texture): 1, the multi-octave noise walls; towards 0, plain paint with a faint grain
        if a == 1.0:
            tone = 0.55 + 0.7 * val * (0.8 + 0.4 * fine)
        else:
            tone = 1.0 - 0.45 * a + 0.7 * a * val * (0.8 + 0.4 * fine) + (1 - a) * 0.06 * (fine - 0.5)
        return base[None, :] * tone[:, None]


def _asset_colour(part: Part, part_from_world: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    q = p @ part_from_world[:3, :3].T + part_from_world[:3, 3]
    nq = n @ part_from_world[:3, :3].T
    out = np.tile(np.array(part.colour, np.float32), (len(p), 1))
    if part.shape == "box":
        w, h, _ = part.size
        front = nq[:, 2] > 0.7
        if part.front is not None and front.any():
            s = np.clip(q[front, 0] / w + 0.5, 0, 1)
            t = np.clip(0.5 - q[front, 1] / h, 0, 1)
            out[front] = _sample(part.front, s, t)
    elif part.shape == "sphere":
        rz = part.size[2]
        if part.side is not None:
            ang = (np.arctan2(q[:, 1], q[:, 0]) + np.pi) / (2 * np.pi)
            out[:] = _sample(part.side, ang, np.clip(0.5 - q[:, 2] / (2 * rz), 0, 1))
    else:
        r, length = (max(part.size[0], part.size[2]), part.size[1]) if part.shape == "frustum" else part.size
        capm = np.abs(nq[:, 2]) > 0.7
        if part.cap is not None and capm.any():
            out[capm] = _sample(part.cap, np.clip(0.5 + q[capm, 0] / (2 * r), 0, 1),
                                np.clip(0.5 - q[capm, 1] / (2 * r), 0, 1))
        side = ~capm
        if part.side is not None and side.any():
            ang = (np.arctan2(q[side, 1], q[side, 0]) + np.pi) / (2 * np.pi)
            out[side] = _sample(part.side, ang, np.clip(0.5 - q[side, 2] / length, 0, 1))
    return out


def smooth_normals(part: Part, part_from_world: np.ndarray, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Normals of the ideal surface (not of its facets) at hit points p: curved parts shade smoothly."""
    if part.shape == "box":
        return n
    R = part_from_world[:3, :3]
    q = p @ R.T + part_from_world[:3, 3]
    if part.shape == "sphere":
        nl = q / np.square(np.asarray(part.size, np.float64))[None, :]
    else:
        nl = np.concatenate([q[:, :2], np.zeros((len(q), 1))], 1)
        nq = n @ R.T
        cap = np.abs(nq[:, 2]) > 0.7
        nl[cap] = nq[cap]
    nl /= np.maximum(np.linalg.norm(nl, axis=1, keepdims=True), 1e-9)
    return (nl @ R).astype(np.float32)


def _sample(img: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    x = np.clip((s * (w - 1)).round().astype(np.int64), 0, w - 1)
    y = np.clip((t * (h - 1)).round().astype(np.int64), 0, h - 1)
    return img[y, x].astype(np.float32)


def _ray_vcyl(o, d, cx, cy, r, z0, z1):
    ox, oy = o[0] - cx, o[1] - cy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    cc = ox ** 2 + oy ** 2 - r ** 2
    disc = b * b - 4 * a * cc
    t = np.full(len(d), np.inf)
    ok = (disc > 0) & (a > 1e-12)
    sq = np.sqrt(np.where(ok, disc, 0))
    for tt in ((-b - sq) / (2 * np.where(ok, a, 1)), (-b + sq) / (2 * np.where(ok, a, 1))):
        z = o[2] + tt * d[:, 2]
        good = ok & (tt > 1e-4) & (z >= z0) & (z <= z1) & (tt < t)
        t = np.where(good, tt, t)
    return t


def _ray_sphere(o, d, centre, r):
    oc = o - centre
    b = d @ oc
    cc = oc @ oc - r * r
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0))
    return np.where((disc > 0) & (t > 1e-4), t, np.inf)


def _surveyor_hits(c: np.ndarray, d: np.ndarray, sv: dict) -> np.ndarray:
    """Range to the surveyor along each ray (inf where missed)."""
    fwd = np.asarray(sv["forward"], np.float64)
    body = c[:2] - 0.28 * fwd[:2]
    cam_h = c[2] - sv.get("floor_z", 0.0)
    z_floor = sv.get("floor_z", 0.0)
    head_z = z_floor + min(cam_h - 0.25, 1.62)
    t = _ray_vcyl(c, d, body[0], body[1], 0.19, z_floor, head_z - 0.2)
    t = np.minimum(t, _ray_sphere(c, d, np.array([body[0], body[1], head_z]), 0.11))
    t = np.minimum(t, _ray_vcyl(c, d, c[0], c[1], 0.016, head_z - 0.5, c[2] - 0.06))  # the stick
    return t
