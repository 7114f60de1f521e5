"""Read located assets back from an enriched IFC (placement -> model coordinates in metres)."""
from __future__ import annotations

import ifcopenshell

from .writer import inventory


def assets_from_ifc(path: str) -> list[dict]:
    return inventory(ifcopenshell.open(path))
