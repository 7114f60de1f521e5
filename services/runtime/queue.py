"""Durable task queue with leases, in SQLite (pure: no bus).

Semantics (at-least-once, idempotent by task id):
- `enqueue` is idempotent: a task id seen before is ignored, so a producer that
  crashes and re-sends, or a pipeline step replayed after a restart, adds nothing.
- `lease` hands up to n queued tasks to a worker for `lease_s` seconds, oldest
  first but round-robin across surveys, so a large survey cannot starve a small one.
- `complete` records the first result of a task and, in the same transaction,
  the follow-up tasks the caller derived from it; later results of the same task
  (a redelivered copy finishing too) are acknowledged as duplicates and ignored.
- A lease that expires, or whose worker's liveliness token disappears, puts the
  task back in the queue (a redelivery); after `max_attempts` deliveries it fails.
- Everything is in one SQLite file in WAL mode: a restarted coordinator resumes
  with every queued, leased and finished task as it was.
"""
from __future__ import annotations

import dataclasses
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable

QUEUED, LEASED, DONE, FAILED = "queued", "leased", "done", "failed"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS tasks (
  task_id TEXT PRIMARY KEY,
  survey_id TEXT NOT NULL,
  stage TEXT NOT NULL,
  payload BLOB NOT NULL,
  payload_type TEXT NOT NULL,
  state TEXT NOT NULL,
  attempt INTEGER NOT NULL DEFAULT 0,
  lease_id TEXT,
  worker_id TEXT,
  lease_expires REAL,
  deadline_unix_nano INTEGER NOT NULL DEFAULT 0,
  created_unix_nano INTEGER NOT NULL,
  seq INTEGER NOT NULL,
  result BLOB,
  result_type TEXT,
  error TEXT,
  duration_seconds REAL,
  finished_unix_nano INTEGER
);
CREATE INDEX IF NOT EXISTS tasks_stage_state ON tasks(stage, state);
CREATE INDEX IF NOT EXISTS tasks_survey ON tasks(survey_id, stage);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS tasks_stage_state_survey ON tasks(stage, state, survey_id, seq);
-- round-robin across surveys: the turn (a global counter) at which each survey last got a task of a stage
CREATE TABLE IF NOT EXISTS turns (stage TEXT NOT NULL, survey_id TEXT NOT NULL, turn INTEGER NOT NULL,
                                  PRIMARY KEY (stage, survey_id));
"""


# The columns of a TaskRecord, in its field order.
RECORD_SELECT = ("SELECT task_id, survey_id, stage, state, attempt, worker_id, result, result_type, error,"
                 " duration_seconds, payload, payload_type FROM tasks")


@dataclasses.dataclass
class NewTask:
    """A task to enqueue."""
    task_id: str
    survey_id: str
    stage: str
    payload: bytes
    payload_type: str
    deadline_unix_nano: int = 0


@dataclasses.dataclass
class LeasedTask:
    task_id: str
    survey_id: str
    stage: str
    payload: bytes
    payload_type: str
    attempt: int
    lease_id: str
    lease_s: float
    deadline_unix_nano: int
    created_unix_nano: int


@dataclasses.dataclass
class TaskRecord:
    task_id: str
    survey_id: str
    stage: str
    state: str
    attempt: int
    worker_id: str | None
    result: bytes | None
    result_type: str | None
    error: str | None
    duration_seconds: float | None
    payload: bytes
    payload_type: str


@dataclasses.dataclass
class AckResult:
    accepted: bool
    duplicate: bool = False
    reason: str = ""
    record: TaskRecord | None = None
    first: bool = False  # this ack is the one that finished the task


class TaskQueue:
    """The durable queue. Thread-safe; one instance per coordinator process."""

    def __init__(self, path: str, lease_s: float = 10.0, max_attempts: int = 5):
        self.path = path
        self.lease_s = lease_s
        self.max_attempts = max_attempts
        self._lock = threading.RLock()
        self.db = sqlite3.connect(path, check_same_thread=False, isolation_level=None)
        self.db.execute("PRAGMA journal_mode=WAL")
        self.db.execute("PRAGMA synchronous=NORMAL")
        self.db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self.db.close()

    def _tx(self):
        return _Tx(self)

    def _bump(self, name: str, n: int = 1) -> None:
        self.db.execute("INSERT INTO counters(name, value) VALUES(?, ?) "
                        "ON CONFLICT(name) DO UPDATE SET value = value + excluded.value", (name, n))

    def counter(self, name: str) -> int:
        with self._lock:
            row = self.db.execute("SELECT value FROM counters WHERE name=?", (name,)).fetchone()
        return row[0] if row else 0

    def _insert(self, tasks: Iterable[NewTask]) -> int:
        added = 0
        for t in tasks:
            now = time.time_ns()
            cur = self.db.execute(
                "INSERT OR IGNORE INTO tasks(task_id, survey_id, stage, payload, payload_type, state,"
                " deadline_unix_nano, created_unix_nano, seq)"
                " VALUES(?,?,?,?,?,?,?,?,(SELECT COALESCE(MAX(seq),0)+1 FROM tasks))",
                (t.task_id, t.survey_id, t.stage, t.payload, t.payload_type, QUEUED,
                 t.deadline_unix_nano, now))
            added += cur.rowcount
        return added

    def enqueue(self, tasks: Iterable[NewTask]) -> int:
        """Add tasks; ids already known are ignored. Returns how many were new."""
        with self._tx():
            return self._insert(tasks)

    def lease(self, stage: str, worker_id: str, n: int = 1, lease_s: float | None = None,
              now: float | None = None) -> list[LeasedTask]:
        """Lease up to `n` queued tasks of `stage` to `worker_id`."""
        lease_s = self.lease_s if lease_s is None else lease_s
        now = time.time() if now is None else now
        with self._tx():
            out = []
            for _ in range(n):
                # Round-robin across surveys: the oldest queued task of the survey served longest ago
                # (never served first), so a survey with thousands of faces does not hold back one that
                # arrived later, and every survey in flight makes progress.
                row = self.db.execute(
                    "SELECT h.task_id, h.survey_id FROM ("
                    " SELECT survey_id, MIN(seq) AS seq, task_id FROM tasks WHERE stage=? AND state=?"
                    " GROUP BY survey_id) h LEFT JOIN turns r ON r.stage=? AND r.survey_id=h.survey_id"
                    " ORDER BY COALESCE(r.turn, -1), h.seq LIMIT 1", (stage, QUEUED, stage)).fetchone()
                if row is None:
                    break
                task_id, survey_id = row
                self._bump("turn")
                turn = self.db.execute("SELECT value FROM counters WHERE name='turn'").fetchone()[0]
                self.db.execute("INSERT INTO turns(stage, survey_id, turn) VALUES(?, ?, ?) ON CONFLICT(stage, survey_id)"
                                " DO UPDATE SET turn=excluded.turn", (stage, survey_id, turn))
                lease_id = uuid.uuid4().hex
                self.db.execute(
                    "UPDATE tasks SET state=?, attempt=attempt+1, lease_id=?, worker_id=?, lease_expires=?"
                    " WHERE task_id=?", (LEASED, lease_id, worker_id, now + lease_s, task_id))
                r = self.db.execute(
                    "SELECT survey_id, payload, payload_type, attempt, deadline_unix_nano, created_unix_nano"
                    " FROM tasks WHERE task_id=?", (task_id,)).fetchone()
                out.append(LeasedTask(task_id, r[0], stage, r[1], r[2], r[3], lease_id, lease_s, r[4], r[5]))
            return out

    def renew(self, task_id: str, lease_id: str, lease_s: float | None = None) -> bool:
        lease_s = self.lease_s if lease_s is None else lease_s
        with self._tx():
            cur = self.db.execute("UPDATE tasks SET lease_expires=? WHERE task_id=? AND lease_id=? AND state=?",
                                  (time.time() + lease_s, task_id, lease_id, LEASED))
            return cur.rowcount == 1

    def get(self, task_id: str) -> TaskRecord | None:
        with self._lock:
            r = self.db.execute(RECORD_SELECT + " WHERE task_id=?", (task_id,)).fetchone()
        return TaskRecord(*r) if r else None

    def complete(self, task_id: str, lease_id: str, result: bytes, result_type: str,
                 duration_s: float = 0.0, follow_up=None) -> AckResult:
        """Record a success. `follow_up(record) -> list[NewTask]` runs in the same
        transaction, only for the first result of the task."""
        with self._tx():
            rec = self._get_locked(task_id)
            if rec is None:
                return AckResult(False, reason=f"unknown task {task_id}")
            if rec.state in (DONE, FAILED):
                self._bump("duplicate_acks")
                return AckResult(True, duplicate=True, record=rec)
            # A result is accepted even from a worker whose lease expired and whose task
            # was re-leased: the work is done and consumers are idempotent.
            self.db.execute(
                "UPDATE tasks SET state=?, result=?, result_type=?, duration_seconds=?, lease_id=NULL,"
                " lease_expires=NULL, finished_unix_nano=? WHERE task_id=?",
                (DONE, result, result_type, duration_s, time.time_ns(), task_id))
            rec = self._get_locked(task_id)
            if follow_up is not None:
                self._insert(follow_up(rec))
            return AckResult(True, record=rec, first=True)

    def fail(self, task_id: str, lease_id: str, error: str, duration_s: float = 0.0) -> AckResult:
        with self._tx():
            rec = self._get_locked(task_id)
            if rec is None:
                return AckResult(False, reason=f"unknown task {task_id}")
            if rec.state in (DONE, FAILED):
                return AckResult(True, duplicate=True, record=rec)
            self.db.execute("UPDATE tasks SET state=?, error=?, duration_seconds=?, lease_id=NULL,"
                            " lease_expires=NULL, finished_unix_nano=? WHERE task_id=?",
                            (FAILED, error, duration_s, time.time_ns(), task_id))
            return AckResult(True, record=self._get_locked(task_id), first=True)

    def release(self, task_id: str, lease_id: str) -> AckResult:
        """A worker hands a task back unfinished: redeliver at once, not counted as an attempt."""
        with self._tx():
            cur = self.db.execute("UPDATE tasks SET state=?, attempt=MAX(attempt-1,0), lease_id=NULL,"
                                  " worker_id=NULL, lease_expires=NULL WHERE task_id=? AND lease_id=? AND state=?",
                                  (QUEUED, task_id, lease_id, LEASED))
            if cur.rowcount:
                self._bump("released")
            return AckResult(True)

    def _requeue_where(self, where: str, args: tuple, reason: str) -> list[str]:
        rows = self.db.execute(f"SELECT task_id, attempt FROM tasks WHERE state=? AND {where}",
                               (LEASED, *args)).fetchall()
        ids = []
        for task_id, attempt in rows:
            if attempt >= self.max_attempts:
                self.db.execute("UPDATE tasks SET state=?, error=?, lease_id=NULL, lease_expires=NULL,"
                                " finished_unix_nano=? WHERE task_id=?",
                                (FAILED, f"gave up after {attempt} deliveries (last: {reason})",
                                 time.time_ns(), task_id))
                self._bump("poisoned")
            else:
                self.db.execute("UPDATE tasks SET state=?, lease_id=NULL, worker_id=NULL, lease_expires=NULL"
                                " WHERE task_id=?", (QUEUED, task_id))
                self._bump(f"redelivered_{reason}")
            ids.append(task_id)
        return ids

    def expire(self, now: float | None = None) -> list[str]:
        """Requeue tasks whose lease ran out. Returns their ids."""
        now = time.time() if now is None else now
        with self._tx():
            return self._requeue_where("lease_expires < ?", (now,), "lease_expired")

    def release_worker(self, worker_id: str) -> list[str]:
        """Requeue every task leased to a worker that is gone."""
        with self._tx():
            return self._requeue_where("worker_id = ?", (worker_id,), "worker_lost")

    def release_workers_not_in(self, alive: set[str]) -> list[str]:
        with self._tx():
            rows = self.db.execute("SELECT DISTINCT worker_id FROM tasks WHERE state=?", (LEASED,)).fetchall()
            ids = []
            for (w,) in rows:
                if w not in alive:
                    ids += self._requeue_where("worker_id = ?", (w,), "worker_lost")
            return ids

    def depth(self) -> dict[tuple[str, str], int]:
        """Task counts by (stage, state)."""
        with self._lock:
            rows = self.db.execute("SELECT stage, state, COUNT(*) FROM tasks GROUP BY stage, state").fetchall()
        return {(s, st): n for s, st, n in rows}

    def survey_tasks(self, survey_id: str, stage: str | None = None) -> list[TaskRecord]:
        q = RECORD_SELECT + " WHERE survey_id=?"
        args: tuple = (survey_id,)
        if stage:
            q += " AND stage=?"
            args += (stage,)
        with self._lock:
            return [TaskRecord(*r) for r in self.db.execute(q + " ORDER BY seq", args).fetchall()]

    def _get_locked(self, task_id: str) -> TaskRecord | None:
        r = self.db.execute(RECORD_SELECT + " WHERE task_id=?", (task_id,)).fetchone()
        return TaskRecord(*r) if r else None


class _Tx:
    def __init__(self, q: TaskQueue):
        self.q = q

    def __enter__(self):
        self.q._lock.acquire()
        self.q.db.execute("BEGIN IMMEDIATE")
        return self.q.db

    def __exit__(self, exc_type, exc, tb):
        try:
            self.q.db.execute("ROLLBACK" if exc_type else "COMMIT")
        finally:
            self.q._lock.release()
        return False
