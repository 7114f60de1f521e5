"""Merge: class priority voting (paper Fig. 12) of face label maps onto the panorama.

Every panorama pixel looks, through the exact inverse mapping, at the faces
that cover it. Foreground beats background; among foreground classes the most
votes win, ties to the lower class label. A pixel is foreground only where some
face voted for it: Fig. 12 read literally would also give all-background pixels
a "second-most-voted" class with zero votes, which is not the intent.

Instance identity is carried through: instances of one class in different
faces that vote for the same panorama pixels are the same object (connected
components over co-votes that cover a good share of the smaller instance), so
neighbouring assets of one class stay apart even where their masks touch, and a
mask that one face drew over two assets that others saw apart joins nothing.

Cost: only foreground face pixels are gathered, so the work is proportional
to the covered area (~2.4x the panorama) for the gather, and to the asset
area for the vote.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from firebim.split.stage import Layout, inverse_index

MAX_LABEL = 255


@dataclasses.dataclass
class FaceLabels:
    face_index: int
    labels: np.ndarray                 # (res, res) uint8, 0 = background
    instances: np.ndarray | None = None  # (res, res) uint16, 0 = none; ids local to the face


@dataclasses.dataclass
class MergedMask:
    classes: np.ndarray     # (H, W) uint8
    instances: np.ndarray   # (H, W) uint16, 0 = none, 1..n frame-level instances
    instance_class: np.ndarray  # (n+1,) label of each frame-level instance (index 0 unused)
    sources: list[list[tuple[int, int]]]  # per frame-level instance: (face_index, local id) merged into it
    areas: np.ndarray       # (n,) pixels of instance k + 1
    boxes: np.ndarray       # (n, 4) x0, y0, x1, y1 (exclusive ends) of instance k + 1


def merge_label_maps(face_maps: list[FaceLabels], width: int, height: int,
                     layout: Layout = Layout()) -> MergedMask:
    index = inverse_index(width, height, layout)
    pix_parts, cls_parts, gid_parts = [], [], []
    gid_src: list[tuple[int, int]] = []
    for fm in face_maps:
        if not fm.labels.any():
            continue
        pano_flat, face_flat = index[fm.face_index]
        sel = fm.labels.ravel()[face_flat]
        m = sel > 0
        if not m.any():
            continue
        pix_parts.append(pano_flat[m])
        cls_parts.append(sel[m])
        inst = fm.instances.ravel()[face_flat[m]] if fm.instances is not None else np.zeros(m.sum(), np.uint16)
        # One global id per (face, local instance); local 0 = "no instance" keeps one id per face and class.
        keys_local = inst.astype(np.int64) * (MAX_LABEL + 1) + sel[m]
        uniq, inv = np.unique(keys_local, return_inverse=True)
        base = len(gid_src)
        for k in uniq:
            gid_src.append((fm.face_index, int(k // (MAX_LABEL + 1))))
        gid_parts.append(base + inv)
    classes = np.zeros(height * width, np.uint8)
    instances = np.zeros(height * width, np.uint16)
    if not pix_parts:
        return MergedMask(classes.reshape(height, width), instances.reshape(height, width), np.zeros(1, np.uint8), [],
                          np.zeros(0, np.int64), np.zeros((0, 4)))
    pix = np.concatenate(pix_parts).astype(np.int64)
    cls = np.concatenate(cls_parts).astype(np.int64)
    gid = np.concatenate(gid_parts).astype(np.int64)
    # votes per (pixel, class)
    key = pix * (MAX_LABEL + 1) + cls
    ukey, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    upix, ucls = ukey // (MAX_LABEL + 1), ukey % (MAX_LABEL + 1)
    order = np.lexsort((ucls, -counts, upix))           # per pixel: most votes, then lowest class
    first = np.ones(len(order), bool)
    first[1:] = upix[order][1:] != upix[order][:-1]
    win = order[first]
    classes[upix[win]] = ucls[win]
    # instances: the face instances that are one object (see `_objects`); each winning (pixel, class) takes the
    # object of its largest voter, one that is not a union of others where it can
    area = np.bincount(gid, minlength=len(gid_src))
    face = np.array([f for f, _ in gid_src], np.int64)
    obj = _objects(key, gid, face, area, coverage(width, height, layout)[pix])
    rank = np.where(obj[gid] < 0, 0, area[gid] + 1)
    o = np.lexsort((gid, rank, key))
    last = np.ones(len(o), bool)
    last[:-1] = key[o][1:] != key[o][:-1]
    key_obj = np.empty(len(ukey), np.int64)
    key_obj[inv[o[last]]] = obj[gid[o[last]]]
    winner_obj = key_obj[win]
    keep = winner_obj >= 0           # the pixels only a union voted for belong to no object
    win, winner_obj = win[keep], winner_obj[keep]
    used, compact = np.unique(winner_obj, return_inverse=True)
    if len(used) > np.iinfo(np.uint16).max:
        raise ValueError(f"{len(used)} instances in one frame exceed the uint16 instance map")
    instances[upix[win]] = (compact + 1).astype(np.uint16)
    inst_class = np.zeros(len(used) + 1, np.uint8)
    inst_class[compact + 1] = ucls[win]
    sources: list[list[tuple[int, int]]] = [[] for _ in used]
    pos = {c: i for i, c in enumerate(used)}
    for g, c in enumerate(obj):
        if c in pos:
            sources[pos[c]].append(gid_src[g])
    areas, boxes = _extents(upix[win], compact, len(used), width)
    return MergedMask(classes.reshape(height, width), instances.reshape(height, width), inst_class, sources,
                      areas, boxes)


@functools.lru_cache(maxsize=4)
def coverage(width: int, height: int, layout: Layout) -> np.ndarray:
    """Per panorama pixel, a bit per face that covers it."""
    bits = np.zeros(width * height, np.uint32)
    for f, (pano_flat, _) in enumerate(inverse_index(width, height, layout)):
        bits[pano_flat] |= np.uint32(1 << f)
    return bits


def _objects(key: np.ndarray, gid: np.ndarray, face: np.ndarray, area: np.ndarray, bits: np.ndarray,
             link: float = 0.15, inside: float = 0.7, part: float = 0.25, apart: float = 0.2) -> np.ndarray:
    """Which face instances (global ids; `face` the face of each, `area` its votes) are one object, from the votes
    (`key` (pixel, class), `gid`, `bits` the faces that cover the vote's pixel). Two instances are compared where
    both faces look (`seen[g, f]`: the pixels of g that face f covers): they are one object when their
    votes for the same (pixel, class) cover at least `link` of the smaller there (a mask that bleeds a few pixels
    onto its neighbour's does not join them), joined transitively, except through a union: an instance that
    holds two others, each at least `inside` of itself within it and at least `part` of its size, that are
    apart (one face, or each seen by the other's face and overlapping there by at most `apart` of the smaller):
    one face's mask over both extinguishers of a pair that other faces saw as two. A union joins nothing.
    Returns the object of each id, -1 for a union."""
    n = len(face)
    o = np.lexsort((gid, key))
    ks, gs = key[o], gid[o]
    pairs = []
    for k in range(1, n):                 # every pair of ids voting one (pixel, class): a few faces at most
        same = ks[k:] == ks[:-k]
        if not same.any():
            break
        pairs.append(gs[:-k][same] * n + gs[k:][same])
    if not pairs:
        return np.arange(n)
    seen = np.stack([np.bincount(gid, weights=(bits >> f) & 1, minlength=n)
                     for f in range(int(bits.max()).bit_length())], 1)
    pair, overlap = np.unique(np.concatenate(pairs), return_counts=True)
    a, b = pair // n, pair % n
    a_in_b, b_in_a = seen[a, face[b]], seen[b, face[a]]  # each one's pixels the other's face covers
    shared = dict(zip(pair.tolist(), overlap.tolist()))
    strong = overlap >= link * np.minimum(a_in_b, b_in_a)
    a, b, overlap, a_in_b, b_in_a = a[strong], b[strong], overlap[strong], a_in_b[strong], b_in_a[strong]
    held: dict[int, list[int]] = {}       # id -> the ids that are a part of it
    for x, y, v, xy, yx in zip(a.tolist(), b.tolist(), overlap.tolist(), a_in_b.tolist(), b_in_a.tolist()):
        for big, small, small_seen, big_seen in ((x, y, yx, xy), (y, x, xy, yx)):
            if small_seen < big_seen and v >= inside * small_seen and small_seen >= part * big_seen:
                held.setdefault(big, []).append(small)
    union = np.zeros(n, bool)

    def apart_(p: int, q: int) -> bool:
        if face[p] == face[q]:
            return True
        p_q, q_p = seen[p, face[q]], seen[q, face[p]]
        if p_q < 0.5 * area[p] or q_p < 0.5 * area[q]:
            return False                  # not seen together enough to tell
        return shared.get(min(p, q) * n + max(p, q), 0) <= apart * min(p_q, q_p)

    for big, parts in held.items():
        union[big] = any(apart_(p, q) for i, p in enumerate(parts) for q in parts[i + 1:])
    ok = ~(union[a] | union[b])
    graph = coo_matrix((np.ones(int(ok.sum())), (a[ok], b[ok])), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    return np.where(union, -1, comp)


def _extents(pixels: np.ndarray, ids: np.ndarray, n: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Area and box of each instance from its foreground pixels (flat indices, instance 0..n-1):
    work on the asset pixels only, not two passes over the panorama per instance."""
    areas = np.bincount(ids, minlength=n)
    order = np.argsort(ids, kind="stable")
    starts = np.concatenate([[0], np.cumsum(areas)[:-1]])
    ys, xs = pixels[order] // width, pixels[order] % width
    boxes = np.stack([np.minimum.reduceat(xs, starts), np.minimum.reduceat(ys, starts),
                      np.maximum.reduceat(xs, starts) + 1, np.maximum.reduceat(ys, starts) + 1], 1)
    return areas, boxes.astype(np.float64)
