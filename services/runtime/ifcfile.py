"""Checks on an IFC file as a file, before any parser sees it (no ifcopenshell here)."""
from __future__ import annotations

import pathlib


class IfcFileError(ValueError):
    """An IFC file that is not one, or not all of one; the message names the file."""


def check_complete(path: str | pathlib.Path, name: str | None = None) -> None:
    """A STEP-encoded IFC (.ifc) starts with ISO-10303-21; and ends with its END-ISO-10303-21; trailer. A file
    cut short (an interrupted copy or upload) otherwise opens as a model that silently lacks the rest of the
    building (half a real model opened with 59 of its 113 walls)."""
    p = pathlib.Path(path)
    label = name or str(p)
    try:
        size = p.stat().st_size
        with p.open("rb") as fh:
            head = fh.read(64)
            fh.seek(max(size - 4096, 0))
            tail = fh.read()
    except OSError as exc:
        raise IfcFileError(f"IFC model {label}: cannot be read ({exc.strerror})") from None
    head = head.lstrip(b"\xef\xbb\xbf \t\r\n")
    if head.startswith(b"ISO-10303-21;"):
        if b"END-ISO-10303-21;" not in tail:
            raise IfcFileError(f"IFC model {label}: the file is cut short (it does not end with END-ISO-10303-21;): "
                               f"an interrupted copy or upload? Use the complete file")
    elif p.suffix.lower() == ".ifc" or name is not None:
        raise IfcFileError(f"IFC model {label}: not an IFC file (an IFC file starts with ISO-10303-21;)")
