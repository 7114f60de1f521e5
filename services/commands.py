"""Subcommands of `firebim` other than `serve`: each a thin adapter over library code."""
from __future__ import annotations


def register(sub) -> None:
    from services.runtime import stack
    stack.register(sub)
