"""Fixtures shared across test modules: a throw-away PostgreSQL server for the tests that run on both of the
queue's databases (SQLite, the embedded default, and PostgreSQL; skipped where postgresql is not installed)."""
from __future__ import annotations

import itertools

import pytest

from .pgutil import PostgresServer, pg_bin

QUEUE_BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.skipif(
    pg_bin() is None, reason="postgresql not installed (tools/setup.sh test installs it)"))]
_names = itertools.count()


@pytest.fixture(scope="session")
def pg_server():
    server = PostgresServer()
    yield server
    server.stop()


@pytest.fixture(params=QUEUE_BACKENDS)
def queue_url(request, tmp_path):
    """`queue_url(name)`: a fresh queue database of the test's backend (a SQLite file, or a new PostgreSQL
    database on the session's server); the same name gives the same database (a reopened queue)."""
    made: dict[str, str] = {}

    def make(name: str = "q") -> str:
        if name not in made:
            made[name] = (str(tmp_path / f"{name}.sqlite") if request.param == "sqlite" else
                          request.getfixturevalue("pg_server").create_db(f"q{next(_names)}_{name}"))
        return made[name]
    make.backend = request.param
    return make
