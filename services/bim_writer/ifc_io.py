"""IFC reading/writing helpers shared by the generator and the BIM writer."""
from __future__ import annotations

import contextlib
import functools

import ifcopenshell
import ifcopenshell.ifcopenshell_wrapper as W


@functools.lru_cache(maxsize=None)
def _set_attributes(schema: str, ifc_class: str) -> tuple[int, ...]:
    decl = W.schema_by_name(schema).declaration_by_name(ifc_class)
    out = []
    for i, attr in enumerate(decl.all_attributes()):
        t = attr.type_of_attribute()
        if isinstance(t, W.aggregation_type) and t.type_of_aggregation() == W.aggregation_type.set_type:
            out.append(i)
    return tuple(out)


def canonical_order(f: ifcopenshell.file) -> None:
    """Sort every SET-typed attribute by entity id.

    ifcopenshell.api fills sets from Python sets, whose order depends on memory
    addresses; IFC sets are unordered, so sorting changes no meaning and makes
    the same input write the same bytes.
    """
    schema = f.schema_identifier if hasattr(f, "schema_identifier") else f.schema
    for e in f:
        for i in _set_attributes(schema, e.is_a()):
            v = e[i]
            if isinstance(v, tuple) and v and all(isinstance(x, ifcopenshell.entity_instance) for x in v):
                srt = tuple(sorted(v, key=lambda x: x.id()))
                if srt != v:
                    e[i] = srt


@contextlib.contextmanager
def owner_settings(user=None, application=None):
    """Set ifcopenshell.api's owner-history callbacks for the duration of a block, then restore them.

    They are process-wide: left set by an IFC2X3 run, they would stamp owner histories with the
    current time into every later file, breaking byte-for-byte reproducibility."""
    import ifcopenshell.api.owner.settings as owner
    saved = owner.get_user, owner.get_application
    owner.get_user = lambda _f: user
    owner.get_application = lambda _f: application
    try:
        yield
    finally:
        owner.get_user, owner.get_application = saved
