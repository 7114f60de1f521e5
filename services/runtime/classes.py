"""The 15 Fire-ART asset classes (DESIGN §2), the one list every stage shares.

Label maps store 0 for background and ``1 + index`` for a class, so the index of
a class in `CLASS_NAMES` is part of the contract (proto `FaceLabelMap`). Models
carry their own class list; map it with `class_index`, by name, never by position.
"""
from __future__ import annotations

CLASS_NAMES: tuple[str, ...] = (
    "fire_extinguisher", "fire_exit_sign", "fire_door_sign", "fire_alarm",
    "emergency_light", "smoke_detector", "fire_hose_reel", "piping_system",
    "sprinkler", "fire_call_point", "emergency_door_release", "fire_blanket",
    "fire_equipment_sign", "firefighting_lift_switch", "hidden_fire_equipment",
)
NUM_CLASSES = len(CLASS_NAMES)
PERSON = "person"
_INDEX = {n: i for i, n in enumerate(CLASS_NAMES)}


class UnknownClassError(ValueError):
    """A class name that is not one of the 15 Fire-ART ids."""


def normalise(name: str) -> str:
    """Normalise a free-form class name ("Fire Extinguisher", "fire-extinguisher")."""
    return name.strip().lower().replace("-", "_").replace(" ", "_")


def class_index(name: str) -> int:
    """Index of a class in CLASS_NAMES; raises UnknownClassError naming the class."""
    try:
        return _INDEX[normalise(name)]
    except KeyError:
        raise UnknownClassError(
            f"unknown class {name!r}; expected one of: {', '.join(CLASS_NAMES)}") from None


def label_of(name: str) -> int:
    """Label-map value of a class: 1 + its index (0 is background)."""
    return class_index(name) + 1
