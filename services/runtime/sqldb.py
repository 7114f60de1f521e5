"""The SQL database under the task queue and the coordinator's survey state: an embedded SQLite file (the
default: one coordinator) or PostgreSQL (one queue that several coordinators serve at once).

One small adapter instead of an ORM. The queue and the pipeline write their statements once, in the subset
both engines speak (`?` placeholders, `INSERT … ON CONFLICT …`, partial indexes, `excluded.`); the adapter
turns them into psycopg's dialect and supplies the few things that differ by engine:

- a write transaction: SQLite's `BEGIN IMMEDIATE` serialises writers (one coordinator, one writer at a time);
  PostgreSQL runs several at once (READ COMMITTED), so
- `lock_survey(id)`: every change that can decide a survey's next step (an ack and the fan-in it triggers, a
  task given up on, a deadline, control frames) holds the survey's transaction-scoped advisory lock, so two
  coordinators acking the last two faces of a frame never both miss (or both make) its merge; on SQLite a
  no-op (the writer holds the whole database);
- `skip_locked`: the lease path's row locks (`FOR UPDATE SKIP LOCKED`), so coordinators leasing at once take
  different tasks without waiting for each other;
- `next_value(name)`: a number that only grows (task order, round-robin turns): a sequence on PostgreSQL (no
  row lock shared by every lease), a counter row on SQLite.
"""
from __future__ import annotations

import re
import sqlite3


def is_postgres(url: str) -> bool:
    return url.startswith(("postgresql://", "postgres://"))


class DatabaseError(RuntimeError):
    """A database (the queue's, the portfolio's) cannot be opened or used; the message names it."""


def pg_sql(sql: str) -> str:
    """A statement in the project's portable SQL as psycopg takes it: `?` -> `%s` (a literal % doubled)."""
    return sql.replace("%", "%%").replace("?", "%s")


# DDL types SQLite takes loosely that PostgreSQL needs spelt out (INTEGER holds nanosecond timestamps: 64 bits)
_PG_TYPES = ((re.compile(r"\bBLOB\b"), "BYTEA"), (re.compile(r"\bREAL\b"), "DOUBLE PRECISION"),
             (re.compile(r"\bINTEGER\b"), "BIGINT"))


def pg_ddl(sql: str) -> str:
    for pat, typ in _PG_TYPES:
        sql = pat.sub(typ, sql)
    return sql


def connect_postgres(url: str, what: str):
    """An autocommit psycopg connection; DatabaseError naming `what` and the URL (without its password)."""
    try:
        import psycopg  # only where PostgreSQL is configured
    except ImportError:
        raise DatabaseError(f"{what} is PostgreSQL ({redact(url)}) but psycopg is not installed") from None
    try:
        return psycopg.connect(url, autocommit=True)
    except psycopg.Error as exc:
        raise DatabaseError(f"cannot connect to {what} {redact(url)}: {exc}".strip()) from None


def pg_row(r: tuple | None) -> tuple | None:
    """A psycopg row with bytea read as bytes (as sqlite3 gives BLOBs)."""
    return None if r is None else tuple(bytes(v) if isinstance(v, memoryview) else v for v in r)


# A survey's transaction-scoped advisory lock (PostgreSQL), on its id: one expression, so that every path that
# takes it takes the same lock
_SURVEY_LOCK = "pg_advisory_xact_lock(hashtextextended({}, 21))"
# Schema creation's (PostgreSQL): two processes that run `CREATE TABLE IF NOT EXISTS` at once (two coordinators
# starting together) can both miss the table and one then fails on the catalogue's unique index; under this lock
# the second waits and finds it made
SCHEMA_LOCK = "SELECT pg_advisory_xact_lock(hashtextextended('firebim schema', 0))"


class _PgCursor:
    """psycopg's cursor with rows as `pg_row` gives them."""

    def __init__(self, cur):
        self.cur = cur
        self.rowcount = cur.rowcount

    def fetchone(self):
        return pg_row(self.cur.fetchone()) if self.cur.description is not None else None

    def fetchall(self):
        return [pg_row(r) for r in self.cur.fetchall()] if self.cur.description is not None else []


class Connection:
    """A connection with `execute(sql, args) -> cursor` (fetchone, fetchall, rowcount), `insert_many`,
    `script` and the engine-specific pieces above. Not thread-safe by itself: the queue holds its lock."""

    def __init__(self, url: str):
        self.url = url
        self.postgres = is_postgres(url)
        self.skip_locked = " FOR UPDATE SKIP LOCKED" if self.postgres else ""
        self.for_update = " FOR UPDATE" if self.postgres else ""
        self.in_transaction = False
        if self.postgres:
            self.conn = connect_postgres(url, "the queue database")
        else:
            path = url.removeprefix("sqlite:///")
            try:
                self.conn = sqlite3.connect(path, check_same_thread=False, isolation_level=None, timeout=30)
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA synchronous=NORMAL")
            except sqlite3.Error as exc:
                raise DatabaseError(f"cannot open the queue database {path}: {exc}") from None

    def _reconnect_if_lost(self) -> None:
        """PostgreSQL restarted, failed over or dropped the connection: a new one, at the start of the next
        transaction or read (the one in flight failed with its error, and its request is retried or its lease
        runs out; nothing half-done was committed)."""
        if self.postgres and self.conn.closed:
            self.conn = connect_postgres(self.url, "the queue database")

    def execute(self, sql: str, args: tuple = ()):
        if self.postgres:
            if not self.in_transaction:   # inside one, a lost connection must fail the rest of it, not resume
                self._reconnect_if_lost()
            return _PgCursor(self.conn.execute(pg_sql(sql), args))
        return self.conn.execute(sql, args)

    def insert_many(self, sql: str, rows: list[tuple]) -> int:
        """Run one INSERT per row; returns how many rows it added (conflicts that did nothing not counted)."""
        if self.postgres:
            with self.conn.cursor() as cur:
                cur.executemany(pg_sql(sql), rows)
                return cur.rowcount
        before = self.conn.total_changes
        self.conn.executemany(sql, rows)
        return self.conn.total_changes - before

    def script(self, ddl: str, expect: tuple[str, str, str] | None = None) -> None:
        """Statements separated by `;` (schema creation; idempotent). `expect` (table, column, what it is): the
        table, if it is there already, must have that column (see `check_own_table`)."""
        def guard():
            if expect:
                check_own_table(lambda q, a: self.execute(q, a).fetchall(), self.postgres, self.url, *expect)
        if not self.postgres:
            guard()
            self.conn.executescript(ddl)
            return
        body = "\n".join(line for line in ddl.splitlines() if not line.lstrip().startswith("--"))
        with self.conn.transaction():
            self.conn.execute(SCHEMA_LOCK)
            guard()
            for stmt in body.split(";"):
                if stmt.strip():
                    self.conn.execute(pg_ddl(stmt))

    def begin(self) -> None:
        self._reconnect_if_lost()
        if not self.postgres:
            self.conn.execute("BEGIN IMMEDIATE")
            self.in_transaction = True
            return
        import psycopg
        try:
            self.conn.execute("BEGIN")
        except psycopg.OperationalError:
            # the server dropped the idle connection (a restart, a failover): nothing was done yet, so once more
            # on a new one
            if not self.conn.closed:
                raise
            self._reconnect_if_lost()
            self.conn.execute("BEGIN")
        self.in_transaction = True

    def end(self, commit: bool) -> None:
        self.in_transaction = False
        if self.postgres and self.conn.closed:
            if commit:   # (a rollback of a lost connection is what the server did already)
                raise DatabaseError(f"the connection to the queue database {redact(self.url)} was lost; the "
                                    f"transaction was not committed")
            return
        self.conn.execute("COMMIT" if commit else "ROLLBACK")

    def lock_survey(self, survey_id: str) -> None:
        """(Inside a transaction.) Hold the survey's advisory lock until the transaction ends (PostgreSQL)."""
        if self.postgres:
            self.conn.execute("SELECT " + _SURVEY_LOCK.format("%s"), (survey_id,))

    def lock_survey_of(self, task_id: str) -> str | None:
        """(Inside a transaction.) `lock_survey` for the survey of a task, in one round trip; its survey id, or
        None for an unknown task."""
        if self.postgres:
            row = self.conn.execute("SELECT survey_id, " + _SURVEY_LOCK.format("survey_id") +
                                    " FROM tasks WHERE task_id = %s", (task_id,)).fetchone()
        else:
            row = self.conn.execute("SELECT survey_id FROM tasks WHERE task_id = ?", (task_id,)).fetchone()
        return None if row is None else row[0]

    def next_value(self, name: str) -> int:
        """(Inside a transaction.) The next number of a series that only grows."""
        if self.postgres:
            return self.conn.execute(f"SELECT nextval('firebim_{name}')").fetchone()[0]
        return self.conn.execute("INSERT INTO counters(name, value) VALUES(?, 1) ON CONFLICT(name) DO UPDATE"
                                 " SET value = counters.value + 1 RETURNING value", (name,)).fetchone()[0]

    def close(self) -> None:
        self.conn.close()


def check_own_table(fetch, postgres: bool, url: str, table: str, column: str, what: str) -> None:
    """DatabaseError when `table` exists without `column`: the database is another one's. The coordinator's
    queue and the portfolio each have a table `surveys`, so one database given to both breaks whichever comes
    second, on its first statement that names a column the other's table lacks ("column building_id does not
    exist"). `fetch(sql, args)` gives rows; `what` names the database this code expects."""
    if postgres:
        cols = {r[0] for r in fetch("SELECT column_name FROM information_schema.columns"
                                    " WHERE table_schema = current_schema() AND table_name = ?", (table,))}
    else:
        cols = {r[1] for r in fetch(f"PRAGMA table_info({table})", ())}
    if cols and column not in cols:
        raise DatabaseError(f"{redact(url)} is not {what}: its table {table!r} is another one's (it has no column "
                            f"{column}). The coordinator's queue and the portfolio each need a database of their "
                            f"own: give this one another database URL")


def redact(url: str) -> str:
    """A URL without its password, for messages."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        return f"{scheme}://{cred.split(':', 1)[0]}@{host}"
    return url
