"""The tests' throw-away PostgreSQL server: tools/pgserver.py (the queue benchmark starts one too)."""
from __future__ import annotations

import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tools"))

from pgserver import PostgresServer, pg_bin  # noqa: E402

__all__ = ["PostgresServer", "pg_bin"]
