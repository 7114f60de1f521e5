"""A stage's work folder kept within a size: what a worker caches there for surveys submitted again (SfM's
features, matches and models: about half a gigabyte for a 200-frame survey) is removed least recently used first
once the folder holds more than its limit, so a worker serving a fleet of buildings does not fill its disk.

Entries are what the stage names (a survey's folder, one cached file). An entry is in use while a task holds it
(`in_use`, which touches a marker inside it every minute), and workers sharing the folder (replicas on one host)
see that: an entry touched within `grace_s` is never removed, nor one the caller keeps. Hand-written because what
counts as one entry, and when it is in use, is the stage's own knowledge; no cache library knows it.
"""
from __future__ import annotations

import contextlib
import logging
import os
import pathlib
import shutil
import threading
import time

MARKER = ".in-use"
log = logging.getLogger(__name__)


@contextlib.contextmanager
def in_use(path: pathlib.Path, beat_s: float = 60.0):
    """Hold the folder `path` (made if missing) as in use until the block ends: its marker is touched now, every
    `beat_s` seconds meanwhile (a mapping may run for hours without writing), and at the end (its last use)."""
    path.mkdir(parents=True, exist_ok=True)
    marker = path / MARKER
    stop = threading.Event()

    def beat():
        while not stop.wait(beat_s):
            with contextlib.suppress(OSError):
                marker.touch()

    # touched here, before the block runs: touched first by the thread, a loaded machine could run a trim (this
    # worker's or another's) before the thread did, see the folder's own old time and remove what is held
    with contextlib.suppress(OSError):
        marker.touch()
    th = threading.Thread(target=beat, name=f"in-use:{path.name}", daemon=True)
    th.start()
    try:
        yield path
    finally:
        stop.set()
        th.join()
        with contextlib.suppress(OSError):
            marker.touch()


def last_used(entry: pathlib.Path) -> float:
    """When `entry` was last used: its marker's time for a folder held by `in_use`, else its own mtime (a cached
    file is touched when read)."""
    for p in (entry / MARKER, entry):
        with contextlib.suppress(OSError):
            return p.stat().st_mtime
    return 0.0


def size_of(entry: pathlib.Path) -> int:
    """Bytes under `entry`, links not followed (an SfM folder links its frames)."""
    try:
        st = entry.lstat()
    except OSError:
        return 0
    if not entry.is_dir() or entry.is_symlink():
        return st.st_size
    total = 0
    for root, dirs, files in os.walk(entry):
        for n in dirs + files:
            with contextlib.suppress(OSError):
                p = os.path.join(root, n)
                if not os.path.isdir(p) or os.path.islink(p):
                    total += os.lstat(p).st_size
    return total


def trim(entries: list[pathlib.Path], limit_bytes: int, keep: set[pathlib.Path] = frozenset(),
         grace_s: float = 900.0, now: float | None = None) -> list[pathlib.Path]:
    """Remove the least recently used of `entries` until they hold at most `limit_bytes` (0: no limit), never
    one in `keep` nor one used within `grace_s`; returns what was removed. A limit the kept entries exceed on their
    own is left exceeded (logged), not enforced on work in progress."""
    if limit_bytes <= 0:
        return []
    now = time.time() if now is None else now
    keep = {pathlib.Path(k).resolve() for k in keep}
    sized = [(last_used(e), size_of(e), e) for e in entries]
    total = sum(s for _, s, _ in sized)
    removed = []
    for used, size, e in sorted(sized, key=lambda t: t[0]):
        if total <= limit_bytes:
            break
        if e.resolve() in keep or now - last_used(e) < grace_s:   # looked at again: another worker may hold it now
            continue
        try:
            shutil.rmtree(e) if e.is_dir() and not e.is_symlink() else e.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            log.warning("could not remove %s from the work folder: %s", e, exc)
            continue
        total -= size
        removed.append(e)
    if removed:
        log.info("work folder over %.1f GB: removed %d least recently used entries (%s); %.1f GB left",
                 limit_bytes / 1e9, len(removed), ", ".join(p.name for p in removed[:5]), total / 1e9)
    if total > limit_bytes:
        log.warning("work folder holds %.1f GB, over its %.1f GB limit, in entries in use", total / 1e9,
                    limit_bytes / 1e9)
    return removed
