"""Image and point-chunk codecs used on the bus (JPEG faces, PNG label maps, PointChunk arrays)."""
from __future__ import annotations

import cv2
import numpy as np

from firebim.v1 import stages_pb2

from .stage import StageInputError


def decode_image(data: bytes, name: str, flags=cv2.IMREAD_COLOR) -> np.ndarray:
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if img is None:
        raise StageInputError(f"{name}: not a decodable image ({len(data)} bytes; truncated or corrupt)")
    return img


def encode_jpeg(img: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


# Label and instance maps are large flat regions: PNG's row filters gain nothing on them (same size)
# and cost 3-4x the encode time (2048x1024 uint16 instance map: 31 -> 8 ms; uint8 class map 14 -> 4 ms).
# Run-length deflate would be 2x smaller but slower to decode, and merge decodes 36 face maps a frame.
PNG_LABEL_PARAMS = [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]


def encode_png(img: np.ndarray) -> bytes:
    """Lossless PNG of a label or instance map (uint8 or uint16)."""
    ok, buf = cv2.imencode(".png", img, PNG_LABEL_PARAMS)
    if not ok:
        raise ValueError(f"could not encode a {img.dtype} {img.shape} image as PNG")
    return buf.tobytes()


def decode_png(data: bytes, name: str) -> np.ndarray:
    return decode_image(data, name, cv2.IMREAD_UNCHANGED)


CHUNK_POINTS = 200_000


def points_to_chunks(xyz: np.ndarray, rgb: np.ndarray, track: np.ndarray, labels: np.ndarray | None = None,
                     chunk_points: int = CHUNK_POINTS) -> list[stages_pb2.PointChunk]:
    n = len(xyz)
    count = max(1, -(-n // chunk_points))
    out = []
    for i in range(count):
        s = slice(i * chunk_points, (i + 1) * chunk_points)
        c = stages_pb2.PointChunk(chunk_index=i, chunk_count=count,
                                  xyz_m=np.ascontiguousarray(xyz[s], "<f4").tobytes(),
                                  rgb=np.ascontiguousarray(rgb[s], np.uint8).tobytes(),
                                  track_length=np.ascontiguousarray(track[s], "<u4").tobytes())
        if labels is not None:
            c.labels = np.ascontiguousarray(labels[s], "<i4").tobytes()
        out.append(c)
    return out


def chunks_to_points(chunks: list[stages_pb2.PointChunk]):
    chunks = sorted(chunks, key=lambda c: c.chunk_index)
    if chunks and len(chunks) != chunks[0].chunk_count:
        raise StageInputError(f"point cloud has {len(chunks)} of {chunks[0].chunk_count} chunks")
    xyz = np.concatenate([np.frombuffer(c.xyz_m, "<f4").reshape(-1, 3) for c in chunks]) if chunks else np.zeros((0, 3), "<f4")
    rgb = np.concatenate([np.frombuffer(c.rgb, np.uint8).reshape(-1, 3) for c in chunks]) if chunks else np.zeros((0, 3), np.uint8)
    track = np.concatenate([np.frombuffer(c.track_length, "<u4") for c in chunks]) if chunks else np.zeros(0, "<u4")
    labels = None
    if chunks and all(c.labels for c in chunks):
        labels = np.concatenate([np.frombuffer(c.labels, "<i4") for c in chunks])
    return xyz.astype(np.float64), rgb, track, labels


def matrix_to_proto(M: np.ndarray, msg) -> None:
    del msg.values[:]
    msg.values.extend(np.asarray(M, np.float64).reshape(-1).tolist())


def proto_to_matrix(msg) -> np.ndarray:
    v = np.asarray(msg.values, np.float64)
    if v.size != 16:
        raise StageInputError(f"a 4x4 matrix needs 16 values, got {v.size}")
    return v.reshape(4, 4)


def load_point_chunks(refs, store):
    """xyz, rgb, track length, labels of a cloud stored as serialized PointChunk blobs."""
    chunks = []
    for ref in refs:
        c = stages_pb2.PointChunk()
        c.ParseFromString(store.get(ref))
        chunks.append(c)
    return chunks_to_points(chunks)
