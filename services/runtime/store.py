"""Content-addressed blob store for large artefacts (panoramas, point clouds, IFC).

Artefacts travel by reference (`BlobRef`: sha256 + size). The coordinator holds
the store on its disk and serves it on the bus (`keys.blob_get`, `keys.BLOB_PUT`);
workers reach it only through `BusBlobStore`, with a local read cache, so no
service depends on another's disk.
"""
from __future__ import annotations

import hashlib
import os
import pathlib
import tempfile

from firebim.v1 import common_pb2, survey_pb2

from . import keys
from .bus import Client


class BlobNotFound(KeyError):
    """No blob with that hash."""


class BlobCorrupt(ValueError):
    """Stored or received bytes do not match their hash."""


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def ref_for(data: bytes, media_type: str = "application/octet-stream", name: str = "") -> common_pb2.BlobRef:
    return common_pb2.BlobRef(sha256=sha256(data), size_bytes=len(data), media_type=media_type, name=name)


class LocalBlobStore:
    """Blobs as files `<root>/<aa>/<sha256>`, written atomically."""

    def __init__(self, root: str | os.PathLike):
        self.root = pathlib.Path(root)
        self.root.mkdir(parents=True, exist_ok=True)

    def _path(self, digest: str) -> pathlib.Path:
        if len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest):
            raise BlobNotFound(f"not a sha256: {digest!r}")
        return self.root / digest[:2] / digest

    def put(self, data: bytes, media_type: str = "application/octet-stream", name: str = "") -> common_pb2.BlobRef:
        ref = ref_for(data, media_type, name)
        path = self._path(ref.sha256)
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent)
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        return ref

    def has(self, digest: str) -> bool:
        return self._path(digest).exists()

    def get(self, ref_or_digest) -> bytes:
        digest = ref_or_digest if isinstance(ref_or_digest, str) else ref_or_digest.sha256
        path = self._path(digest)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise BlobNotFound(f"blob {digest} not in store") from None
        if sha256(data) != digest:
            raise BlobCorrupt(f"blob {digest} in {path} is corrupt")
        return data


class BusBlobStore:
    """The coordinator's store reached over the bus, with a local cache."""

    def __init__(self, session, cache_root: str | os.PathLike, timeout_s: float = 30.0):
        self.session = session
        self.cache = LocalBlobStore(cache_root)
        self.timeout_s = timeout_s
        self._put = Client(session, keys.BLOB_PUT, survey_pb2.BlobPutReply, timeout_s)

    def put(self, data: bytes, media_type: str = "application/octet-stream", name: str = "") -> common_pb2.BlobRef:
        reply = self._put.call(data)
        if reply.HasField("error") and reply.error.message:
            raise BlobCorrupt(f"store refused {name or 'blob'}: {reply.error.message}")
        self.cache.put(data)
        ref = reply.ref
        ref.media_type, ref.name = media_type, name
        return ref

    def get(self, ref) -> bytes:
        digest = ref if isinstance(ref, str) else ref.sha256
        if self.cache.has(digest):
            return self.cache.get(digest)
        data = Client(self.session, keys.blob_get(digest), survey_pb2.BlobPutReply, self.timeout_s).call_raw(b"")
        if sha256(data) != digest:
            raise BlobCorrupt(f"blob {digest} arrived corrupt ({len(data)} bytes)")
        self.cache.put(data)
        return data
