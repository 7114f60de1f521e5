"""Merge: class priority voting (paper Fig. 12) of face label maps onto the panorama.

Every panorama pixel looks, through the exact inverse mapping, at the faces
that cover it. Foreground beats background; among foreground classes the most
votes win, ties to the lower class label. A pixel is foreground only where some
face voted for it: Fig. 12 read literally would also give all-background pixels
a "second-most-voted" class with zero votes, which is not the intent.

Instance identity is carried through: instances of one class in different
faces that vote for the same panorama pixel are the same object (connected
components over co-votes), so neighbouring assets of one class stay apart
unless their masks touch.

Cost: only foreground face pixels are gathered, so the work is proportional
to the covered area (~2.4x the panorama) for the gather, and to the asset
area for the vote.
"""
from __future__ import annotations

import dataclasses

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
    gid_of: dict[tuple[int, int], int] = {}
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
            gid_of[(fm.face_index, int(k))] = len(gid_src)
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
    # instances: connect global ids that co-vote the same class at the same pixel
    n = len(gid_src)
    o = np.lexsort((gid, key))
    same = key[o][1:] == key[o][:-1]
    a, b = gid[o][:-1][same], gid[o][1:][same]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    # each winning (pixel, class) takes the component of its votes (all votes of a key share one)
    key_comp = np.zeros(len(ukey), np.int64)
    key_comp[inv] = comp[gid]
    winner_comp = key_comp[win]
    used, compact = np.unique(winner_comp, return_inverse=True)
    if len(used) > np.iinfo(np.uint16).max:
        raise ValueError(f"{len(used)} instances in one frame exceed the uint16 instance map")
    instances[upix[win]] = (compact + 1).astype(np.uint16)
    inst_class = np.zeros(len(used) + 1, np.uint8)
    inst_class[compact + 1] = ucls[win]
    sources: list[list[tuple[int, int]]] = [[] for _ in used]
    pos = {c: i for i, c in enumerate(used)}
    for g, c in enumerate(comp):
        if c in pos:
            sources[pos[c]].append(gid_src[g])
    areas, boxes = _extents(upix[win], compact, len(used), width)
    return MergedMask(classes.reshape(height, width), instances.reshape(height, width), inst_class, sources,
                      areas, boxes)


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
