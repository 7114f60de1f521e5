"""The portfolio's SQL database: an embedded SQLite file by default, PostgreSQL when configured.

One small adapter instead of an ORM: the store issues a handful of portable statements written with
`?` placeholders; for PostgreSQL (psycopg 3) they become `%s`, and the DDL's loose types are spelt out
(BLOB -> BYTEA, REAL -> DOUBLE PRECISION, INTEGER -> BIGINT), as for the queue (`runtime/sqldb.py`). `url` is either a file path / `sqlite:///path` or a
`postgresql://` URL (libpq syntax, e.g. `postgresql://firebim@db.internal/firebim`).
"""
from __future__ import annotations

import contextlib
import pathlib
import sqlite3
import threading

from firebim.runtime.sqldb import (SCHEMA_LOCK, DatabaseError, check_own_table, connect_postgres, is_postgres, pg_ddl,
                                   pg_row, pg_sql)

SCHEMA = [
    """CREATE TABLE IF NOT EXISTS buildings (
        building_id TEXT PRIMARY KEY,
        name TEXT NOT NULL,
        interval_days REAL NOT NULL,
        created REAL NOT NULL)""",
    """CREATE TABLE IF NOT EXISTS models (
        building_id TEXT NOT NULL,
        version INTEGER NOT NULL,
        file_name TEXT NOT NULL,
        sha256 TEXT NOT NULL,
        data BLOB NOT NULL,
        storeys TEXT NOT NULL,
        survey_id TEXT,
        created REAL NOT NULL,
        PRIMARY KEY (building_id, version))""",
    """CREATE TABLE IF NOT EXISTS uploads (
        building_id TEXT NOT NULL,
        content_sha256 TEXT NOT NULL,
        name TEXT NOT NULL,
        path TEXT NOT NULL,
        state TEXT NOT NULL,
        reason TEXT,
        survey_id TEXT,
        arrived REAL NOT NULL,
        PRIMARY KEY (building_id, content_sha256))""",
    """CREATE TABLE IF NOT EXISTS surveys (
        survey_id TEXT PRIMARY KEY,
        building_id TEXT NOT NULL,
        content_sha256 TEXT NOT NULL,
        source_name TEXT NOT NULL,
        state TEXT NOT NULL,
        model_version_in INTEGER NOT NULL,
        model_version_out INTEGER,
        submitted REAL,
        finished REAL,
        failure TEXT,
        stage_seconds TEXT,
        inventory TEXT,
        changes TEXT,
        notes TEXT)""",
    "CREATE INDEX IF NOT EXISTS surveys_by_building ON surveys (building_id, finished)",
]


class Database:
    """A thread-safe connection with `execute`/`query` and a transaction context."""

    def __init__(self, url: str, create: bool = True):
        """`create=False`: a SQLite file that does not exist is an error (a typo'd --db), not a new database."""
        self.url = url
        self.postgres = is_postgres(url)
        self._lock = threading.RLock()
        if self.postgres:
            self.conn = connect_postgres(url, "the portfolio database")
        else:
            path = pathlib.Path(url.removeprefix("sqlite:///") if url.startswith("sqlite:///") else url)
            if not create and not path.exists():
                raise DatabaseError(f"no portfolio database at {path} (firebim buildings add creates one; "
                                    f"is the path right?)")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                self.conn = sqlite3.connect(str(path), check_same_thread=False, isolation_level=None, timeout=30)
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA busy_timeout=30000")
            except (OSError, sqlite3.Error) as exc:
                raise DatabaseError(f"cannot open portfolio database {path}: {exc}") from None
        self._depth = 0
        if not self.postgres:
            try:
                tables = {r[0] for r in self.conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            except sqlite3.Error as exc:  # not an SQLite file at all
                raise DatabaseError(f"cannot open portfolio database {url}: {exc}") from None
            if tables and "buildings" not in tables:  # another application's database: leave it alone
                raise DatabaseError(f"{url} is not a firebim portfolio database (it holds tables "
                                    f"{', '.join(sorted(tables)[:5])}); give another --db")
        with self.transaction():
            if self.postgres:
                self.execute(SCHEMA_LOCK)   # several portfolio or coordinator processes starting at once
            check_own_table(self.query, self.postgres, url, "surveys", "building_id", "a firebim portfolio database")
            for stmt in SCHEMA:
                self.execute(pg_ddl(stmt) if self.postgres else stmt)

    def _sql(self, sql: str) -> str:
        if not self.postgres:
            return sql
        return pg_sql(sql)

    def execute(self, sql: str, params: tuple = ()) -> int:
        """Run one statement; returns the number of rows it changed."""
        with self._lock:
            cur = self.conn.execute(self._sql(sql), params)
            return cur.rowcount

    def query(self, sql: str, params: tuple = ()) -> list[tuple]:
        with self._lock:
            rows = self.conn.execute(self._sql(sql), params).fetchall()
        return [pg_row(r) for r in rows] if self.postgres else rows

    @contextlib.contextmanager
    def transaction(self):
        """All statements inside commit together (nested uses join the outer one)."""
        with self._lock:
            if self._depth:
                self._depth += 1
                try:
                    yield self
                finally:
                    self._depth -= 1
                return
            self._depth = 1
            if self.postgres:
                try:
                    with self.conn.transaction():
                        yield self
                finally:
                    self._depth = 0
                return
            self.conn.execute("BEGIN IMMEDIATE")
            try:
                yield self
            except BaseException:
                self.conn.execute("ROLLBACK")
                raise
            else:
                self.conn.execute("COMMIT")
            finally:
                self._depth = 0

    def close(self) -> None:
        with self._lock:
            self.conn.close()
