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
- Everything is in one database: a SQLite file in WAL mode (the embedded default) or PostgreSQL, where
  several coordinators serve one queue at once (`runtime.sqldb`: leases take rows `FOR UPDATE SKIP LOCKED`,
  a survey's acks and fan-in hold its advisory lock). A restarted coordinator resumes with every queued,
  leased and finished task as it was.
"""
from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from collections.abc import Callable, Iterable

from .sqldb import SCHEMA_LOCK, Connection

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
  finished_unix_nano INTEGER,
  releases INTEGER NOT NULL DEFAULT 0
);
CREATE INDEX IF NOT EXISTS tasks_stage_state ON tasks(stage, state);
CREATE INDEX IF NOT EXISTS tasks_survey ON tasks(survey_id, stage);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE INDEX IF NOT EXISTS tasks_stage_state_survey ON tasks(stage, state, survey_id, seq);
-- round-robin across surveys: the turn (a global counter) at which each survey last got a task of a stage
CREATE TABLE IF NOT EXISTS turns (stage TEXT NOT NULL, survey_id TEXT NOT NULL, turn INTEGER NOT NULL,
                                  PRIMARY KEY (stage, survey_id));
-- the round-robin kept as state: the surveys that may have queued tasks of a stage, in serving order (turn last
-- served, -1 for never; then the seq of the task that brought the survey in). A superset: a survey whose work was
-- taken out of the queue some other way (failed, deadline) is dropped when a lease finds it empty.
CREATE TABLE IF NOT EXISTS ready (stage TEXT NOT NULL, survey_id TEXT NOT NULL, turn INTEGER NOT NULL,
                                  first_seq INTEGER NOT NULL, PRIMARY KEY (stage, survey_id));
CREATE INDEX IF NOT EXISTS ready_order ON ready(stage, turn, first_seq);
-- the sweeps look only at leased tasks and tasks with a deadline: partial indexes keep them off the history
CREATE INDEX IF NOT EXISTS tasks_leased_expiry ON tasks(lease_expires) WHERE state='leased';
CREATE INDEX IF NOT EXISTS tasks_leased_worker ON tasks(worker_id) WHERE state='leased';
CREATE INDEX IF NOT EXISTS tasks_deadline ON tasks(deadline_unix_nano)
  WHERE deadline_unix_nano > 0 AND state IN ('queued', 'leased');
CREATE INDEX IF NOT EXISTS tasks_active ON tasks(stage, state) WHERE state IN ('queued', 'leased');
-- the lease's lookup (a survey's oldest queued task of a stage): an index of the queued tasks alone, which the
-- statement names by its literal state, so that a prepared (generic) plan can use it too (PostgreSQL)
CREATE INDEX IF NOT EXISTS tasks_queued ON tasks(stage, survey_id, seq) WHERE state = 'queued';
"""
# PostgreSQL's series (sqldb.Connection.next_value); on SQLite a counter row and MAX(seq), which its index on seq
# answers. Not on PostgreSQL: there the planner walked that index in seq order to find a survey's oldest queued
# task, past every finished task before it (cost growing with the queue's history), instead of tasks_queued.
_PG_SCHEMA = "CREATE SEQUENCE IF NOT EXISTS firebim_seq; CREATE SEQUENCE IF NOT EXISTS firebim_turn"
_SQLITE_SCHEMA = "CREATE INDEX IF NOT EXISTS tasks_seq ON tasks(seq);"

# (Re)build the ready set from the tasks: on open, so a queue written by an older version (or repaired by hand)
# serves every survey that has queued work.
_READY_REBUILD = """
INSERT INTO ready(stage, survey_id, turn, first_seq)
SELECT t.stage, t.survey_id, COALESCE(MAX(r.turn), -1), MIN(t.seq) FROM tasks t
LEFT JOIN turns r ON r.stage = t.stage AND r.survey_id = t.survey_id
WHERE t.state = 'queued' GROUP BY t.stage, t.survey_id
ON CONFLICT DO NOTHING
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

    def __init__(self, path: str, lease_s: float = 10.0, max_attempts: int = 5, max_releases: int = 20):
        """`path`: a SQLite file, or a `postgresql://` URL (libpq syntax) of a queue several coordinators share."""
        self.path = path
        self.lease_s = lease_s
        self.max_attempts = max_attempts
        self.max_releases = max_releases
        # called with the record of a task that failed on the queue's side (delivered max_attempts times,
        # handed back max_releases times), inside the transaction: the pipeline fails its survey with it
        self.on_poison: Callable[[TaskRecord], None] | None = None
        self._lock = threading.RLock()
        self.db = Connection(path)
        self._unanalysed, self._analysed_rows = 0, 0   # PostgreSQL's planner statistics (see insert)
        # new tasks' place in the queue: a sequence on PostgreSQL (coordinators inserting at once), MAX + 1 here
        self._seq = "nextval('firebim_seq')" if self.db.postgres else "(SELECT COALESCE(MAX(seq),0)+1 FROM tasks)"
        # the coordinator's table `surveys` (coordinator/pipeline.py) lives in this database too: one that holds
        # another one's `surveys` (the portfolio's) is refused before anything is written to it
        self.db.script(_SCHEMA, expect=("surveys", "request", "a firebim queue database"))
        self.db.script(_PG_SCHEMA if self.db.postgres else _SQLITE_SCHEMA)
        with self.transaction():
            if self.db.postgres:   # coordinators starting together: the one-off counting below done once
                self.db.execute(SCHEMA_LOCK)
            if not self.db.postgres and "releases" not in {
                    r[1] for r in self.db.execute("PRAGMA table_info(tasks)")}:  # an older file
                self.db.execute("ALTER TABLE tasks ADD COLUMN releases INTEGER NOT NULL DEFAULT 0")
            self.db.execute(_READY_REBUILD)
            # finished tasks are counted as they finish (`depth` must not scan the history); a queue written
            # before the counters existed is counted once
            if self.db.execute("SELECT 1 FROM counters WHERE name='finished_counted'").fetchone() is None:
                for stage, state, n in self.db.execute("SELECT stage, state, COUNT(*) FROM tasks WHERE state IN"
                                                       " (?, ?) GROUP BY stage, state", (DONE, FAILED)).fetchall():
                    self._bump(f"{state}:{stage}", n)
                self._bump("finished_counted")

    def close(self) -> None:
        with self._lock:
            self.db.close()

    def transaction(self):
        """`with q.transaction():` one atomic step over the queue's database (the coordinator's survey state lives
        beside the tasks, so a result, its follow-up tasks and the survey's state commit together). Inside it,
        `insert`, `record` and `done_tasks` may be used; nothing else of the queue (they take its lock)."""
        return _Tx(self)

    def reading(self):
        """`with q.reading():` consistent reads of the queue's database (the coordinator's status queries)."""
        return self._lock

    def _bump(self, name: str, n: int = 1) -> None:
        self.db.execute("INSERT INTO counters(name, value) VALUES(?, ?) "
                        "ON CONFLICT(name) DO UPDATE SET value = counters.value + excluded.value", (name, n))

    def counter(self, name: str) -> int:
        with self._lock:
            row = self.db.execute("SELECT value FROM counters WHERE name=?", (name,)).fetchone()
        return row[0] if row else 0

    def insert(self, tasks: Iterable[NewTask]) -> int:
        """(Inside `transaction`; `enqueue` is the same on its own.) Insert in one batch (ids already known are ignored) and put each survey with new work in the
        round-robin. Costs O(log n) per task, however many tasks are queued."""
        rows, surveys = [], {}
        now = time.time_ns()
        for t in tasks:
            rows.append((t.task_id, t.survey_id, t.stage, t.payload, t.payload_type, QUEUED,
                         t.deadline_unix_nano, now))
            surveys.setdefault((t.stage, t.survey_id), t.task_id)
        if not rows:
            return 0
        added = self.db.insert_many(
            "INSERT INTO tasks(task_id, survey_id, stage, payload, payload_type, state,"
            f" deadline_unix_nano, created_unix_nano, seq) VALUES(?,?,?,?,?,?,?,?,{self._seq})"
            " ON CONFLICT DO NOTHING", rows)
        if self.db.postgres:
            self._keep_statistics(added)
        for (stage, survey_id), task_id in surveys.items():
            self._make_ready(stage, survey_id, task_id)
        return added

    def _keep_statistics(self, added: int) -> None:
        """PostgreSQL plans the lease's lookups from its statistics of the task table; without them (a queue that
        grew faster than autovacuum looked, e.g. 20,000 faces queued in a minute) it takes the partial index of
        unfinished tasks and sorts every queued task of the stage on each lease (5.4 ms at 21,000 queued; the index
        of queued tasks answers in 0.01-0.03 ms): throughput fell with depth. So the table is analysed again
        whenever it has grown by a fifth since (at least 1,000 rows; ANALYZE samples 30,000 rows, ~0.1 s)."""
        self._unanalysed += added
        if self._unanalysed >= max(1000, self._analysed_rows // 5):
            self.db.execute("ANALYZE tasks")
            self._analysed_rows = int(self.db.execute(
                "SELECT reltuples FROM pg_class WHERE relname = 'tasks'").fetchone()[0])
            self._unanalysed = 0

    def _make_ready(self, stage: str, survey_id: str, task_id: str) -> None:
        """The survey has (or may have) queued work of `stage`: put it in the round-robin at its turn. On a
        conflict the row is updated to itself rather than left alone: that takes its lock, so a lease that has
        just found the survey empty (its new tasks not yet committed) and is taking it out of the round-robin
        finishes first, and the row is then inserted again (PostgreSQL; on SQLite writers do not overlap)."""
        self.db.execute(
            "INSERT INTO ready(stage, survey_id, turn, first_seq) VALUES(?, ?,"
            " COALESCE((SELECT turn FROM turns WHERE stage=? AND survey_id=?), -1),"
            " (SELECT seq FROM tasks WHERE task_id=?)) ON CONFLICT(stage, survey_id) DO UPDATE SET turn=ready.turn",
            (stage, survey_id, stage, survey_id, task_id))

    def enqueue(self, tasks: Iterable[NewTask]) -> int:
        """Add tasks; ids already known are ignored. Returns how many were new."""
        with self.transaction():
            return self.insert(tasks)

    def lease(self, stage: str, worker_id: str, n: int = 1, lease_s: float | None = None,
              now: float | None = None) -> list[LeasedTask]:
        """Lease up to `n` queued tasks of `stage` to `worker_id`."""
        lease_s = self.lease_s if lease_s is None else lease_s
        now = time.time() if now is None else now
        with self.transaction():
            out = []
            for _ in range(n):
                # Round-robin across surveys: the oldest queued task of the survey served longest ago
                # (never served first), so a survey with thousands of faces does not hold back one that
                # arrived later, and every survey in flight makes progress. Both lookups are index
                # seeks: the cost does not grow with the number of queued tasks. On PostgreSQL both rows are
                # taken FOR UPDATE SKIP LOCKED: another coordinator's lease in flight takes the next survey.
                task_id, busy = None, []
                while task_id is None:
                    head = self.db.execute(
                        "SELECT survey_id FROM ready WHERE stage=?" + " AND survey_id <> ?" * len(busy) +
                        " ORDER BY turn, first_seq LIMIT 1" + self.db.skip_locked, (stage, *busy)).fetchone()
                    if head is None:
                        break
                    survey_id = head[0]
                    row = self.db.execute("SELECT task_id FROM tasks WHERE stage=? AND state='queued' AND survey_id=?"
                                          " ORDER BY seq LIMIT 1" + self.db.skip_locked,
                                          (stage, survey_id)).fetchone()
                    if row is not None:
                        task_id = row[0]
                    elif self.db.postgres and self.db.execute(
                            "SELECT 1 FROM tasks WHERE stage=? AND state='queued' AND survey_id=? LIMIT 1",
                            (stage, survey_id)).fetchone() is not None:
                        busy.append(survey_id)  # its queued tasks are locked by a change in flight: not empty
                    else:  # drained (or its work was failed): out of the round-robin until new work
                        self.db.execute("DELETE FROM ready WHERE stage=? AND survey_id=?", (stage, survey_id))
                if task_id is None:
                    break
                turn = self.db.next_value("turn")
                self.db.execute("INSERT INTO turns(stage, survey_id, turn) VALUES(?, ?, ?) ON CONFLICT(stage, survey_id)"
                                " DO UPDATE SET turn=excluded.turn", (stage, survey_id, turn))
                self.db.execute("UPDATE ready SET turn=? WHERE stage=? AND survey_id=?", (turn, stage, survey_id))
                lease_id = uuid.uuid4().hex
                r = self.db.execute(
                    "UPDATE tasks SET state=?, attempt=attempt+1, lease_id=?, worker_id=?, lease_expires=?"
                    " WHERE task_id=? RETURNING survey_id, payload, payload_type, attempt, deadline_unix_nano,"
                    " created_unix_nano", (LEASED, lease_id, worker_id, now + lease_s, task_id)).fetchone()
                out.append(LeasedTask(task_id, r[0], stage, r[1], r[2], r[3], lease_id, lease_s, r[4], r[5]))
            return out

    def renew(self, task_id: str, lease_id: str, lease_s: float | None = None) -> bool:
        lease_s = self.lease_s if lease_s is None else lease_s
        with self.transaction():
            cur = self.db.execute("UPDATE tasks SET lease_expires=? WHERE task_id=? AND lease_id=? AND state=?",
                                  (time.time() + lease_s, task_id, lease_id, LEASED))
            return cur.rowcount == 1

    def stage_of(self, task_id: str) -> str | None:
        """The stage a task belongs to (a primary-key seek on one column: cheap enough for every ack)."""
        with self._lock:
            row = self.db.execute("SELECT stage FROM tasks WHERE task_id=?", (task_id,)).fetchone()
        return row[0] if row else None

    def get(self, task_id: str) -> TaskRecord | None:
        with self._lock:
            r = self.db.execute(RECORD_SELECT + " WHERE task_id=?", (task_id,)).fetchone()
        return TaskRecord(*r) if r else None

    def complete(self, task_id: str, lease_id: str, result: bytes, result_type: str,
                 duration_s: float = 0.0, follow_up=None) -> AckResult:
        """Record a success. `follow_up(record) -> list[NewTask]` runs in the same
        transaction, only for the first result of the task."""
        with self.transaction():
            rec = self._locked(task_id)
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
            self._bump(f"{DONE}:{rec.stage}")
            rec = dataclasses.replace(rec, state=DONE, result=result, result_type=result_type,
                                      duration_seconds=duration_s)   # what the row now holds, without reading it
            if follow_up is not None:
                self.insert(follow_up(rec))
            return AckResult(True, record=rec, first=True)

    def _locked(self, task_id: str) -> TaskRecord | None:
        """(Inside `transaction`.) The task's record, read under its survey's lock and its own row lock (on
        PostgreSQL: a second coordinator acking the same task, or another task of the same survey, waits)."""
        if self.db.lock_survey_of(task_id) is None:
            return None
        return self.record(task_id, lock=True)

    def fail(self, task_id: str, lease_id: str, error: str, duration_s: float = 0.0) -> AckResult:
        with self.transaction():
            rec = self._locked(task_id)
            if rec is None:
                return AckResult(False, reason=f"unknown task {task_id}")
            if rec.state in (DONE, FAILED):
                return AckResult(True, duplicate=True, record=rec)
            self.db.execute("UPDATE tasks SET state=?, error=?, duration_seconds=?, lease_id=NULL,"
                            " lease_expires=NULL, finished_unix_nano=? WHERE task_id=?",
                            (FAILED, error, duration_s, time.time_ns(), task_id))
            self._bump(f"{FAILED}:{rec.stage}")
            return AckResult(True, record=self.record(task_id), first=True)

    def fail_task(self, task_id: str, error: str) -> bool:
        """Fail a queued or leased task from the coordinator's side (e.g. its deadline passed); in the
        caller's transaction. True if it was still unfinished."""
        rec = self._locked(task_id)
        if rec is None or rec.state not in (QUEUED, LEASED):
            return False
        self.db.execute("UPDATE tasks SET state=?, error=?, lease_id=NULL, lease_expires=NULL, finished_unix_nano=?"
                        " WHERE task_id=?", (FAILED, error, time.time_ns(), task_id))
        self._bump(f"{FAILED}:{rec.stage}")
        return True

    def overdue(self, now_unix_nano: int) -> list[tuple[str, str, str]]:
        """(task_id, survey_id, stage) of unfinished tasks past their deadline (a partial-index range)."""
        return self.db.execute("SELECT task_id, survey_id, stage FROM tasks WHERE state IN ('queued', 'leased')"
                               " AND deadline_unix_nano > 0 AND deadline_unix_nano < ?", (now_unix_nano,)).fetchall()

    def drop_queued(self, survey_id: str, error: str) -> int:
        """Fail every queued task of a survey (nothing downstream can use them); in the caller's
        transaction. Returns how many."""
        self.db.lock_survey(survey_id)
        rows = self.db.execute("SELECT stage, COUNT(*) FROM tasks WHERE survey_id=? AND state=? GROUP BY stage",
                               (survey_id, QUEUED)).fetchall()
        self.db.execute("UPDATE tasks SET state=?, error=?, finished_unix_nano=? WHERE survey_id=? AND state=?",
                        (FAILED, error, time.time_ns(), survey_id, QUEUED))
        for stage, n in rows:
            self._bump(f"{FAILED}:{stage}", n)
        return sum(n for _, n in rows)

    def release(self, task_id: str, lease_id: str) -> AckResult:
        """A worker hands a task back unfinished: redeliver at once, not counted as an attempt. Hand-backs
        have their own limit (`max_releases`): a task handed back on every try (e.g. a bus error in its stage)
        fails instead of going round for ever."""
        with self.transaction():
            if self._locked(task_id) is None:
                return AckResult(True)
            cur = self.db.execute("UPDATE tasks SET state=?, attempt=CASE WHEN attempt > 0 THEN attempt-1 ELSE 0 END,"
                                  " releases=releases+1,"
                                  " lease_id=NULL, worker_id=NULL, lease_expires=NULL WHERE task_id=? AND lease_id=?"
                                  " AND state=?", (QUEUED, task_id, lease_id, LEASED))
            if cur.rowcount:
                self._bump("released")
                rec = self.record(task_id)
                n = self.db.execute("SELECT releases FROM tasks WHERE task_id=?", (task_id,)).fetchone()[0]
                if n >= self.max_releases:
                    self._poison(task_id, rec.stage, f"handed back {n} times unfinished (queue.max_releases)")
                else:
                    self._make_ready(rec.stage, rec.survey_id, task_id)
            return AckResult(True)

    def _poison(self, task_id: str, stage: str, error: str) -> None:
        self.db.execute("UPDATE tasks SET state=?, error=?, lease_id=NULL, lease_expires=NULL, finished_unix_nano=?"
                        " WHERE task_id=?", (FAILED, error, time.time_ns(), task_id))
        self._bump("poisoned")
        self._bump(f"{FAILED}:{stage}")
        if self.on_poison is not None:
            self.on_poison(self.record(task_id))

    def _requeue_where(self, where: str, args: tuple, reason: str) -> list[str]:
        rows = self.db.execute(f"SELECT task_id, survey_id FROM tasks WHERE state='leased' AND {where}",
                               args).fetchall()
        ids = []
        for task_id, survey_id in rows:
            # under the survey's lock, then the task's: read again (another coordinator may have swept it or its
            # ack may have come in meanwhile; on SQLite nothing can have changed)
            self.db.lock_survey(survey_id)
            row = self.db.execute(f"SELECT attempt, stage FROM tasks WHERE task_id=? AND state='leased' AND {where}"
                                  + self.db.for_update, (task_id, *args)).fetchone()
            if row is None:
                continue
            attempt, stage = row
            if attempt >= self.max_attempts:
                self._poison(task_id, stage, f"gave up after {attempt} deliveries (last: {reason})")
            else:
                self.db.execute("UPDATE tasks SET state=?, lease_id=NULL, worker_id=NULL, lease_expires=NULL"
                                " WHERE task_id=?", (QUEUED, task_id))
                self._make_ready(stage, survey_id, task_id)
                self._bump(f"redelivered_{reason}")
            ids.append(task_id)
        return ids

    def expire(self, now: float | None = None) -> list[str]:
        """Requeue tasks whose lease ran out. Returns their ids."""
        now = time.time() if now is None else now
        with self.transaction():
            return self._requeue_where("lease_expires < ?", (now,), "lease_expired")

    def release_worker(self, worker_id: str) -> list[str]:
        """Requeue every task leased to a worker that is gone."""
        with self.transaction():
            return self._requeue_where("worker_id = ?", (worker_id,), "worker_lost")

    def release_workers_not_in(self, alive: set[str]) -> list[str]:
        with self.transaction():
            rows = self.db.execute("SELECT DISTINCT worker_id FROM tasks WHERE state='leased'").fetchall()
            ids = []
            for (w,) in rows:
                if w not in alive:
                    ids += self._requeue_where("worker_id = ?", (w,), "worker_lost")
            return ids

    def depth(self) -> dict[tuple[str, str], int]:
        """Task counts by (stage, state), nonzero only. Queued and leased tasks are counted from a partial
        index over the unfinished ones, finished tasks from counters: the cost does not grow with history."""
        with self._lock:
            rows = self.db.execute("SELECT stage, state, COUNT(*) FROM tasks WHERE state IN ('queued', 'leased')"
                                   " GROUP BY stage, state").fetchall()
            done = self.db.execute("SELECT name, value FROM counters WHERE name LIKE 'done:%' OR name LIKE"
                                   " 'failed:%'").fetchall()
        out = {(s, st): n for s, st, n in rows}
        for name, n in done:
            state, stage = name.split(":", 1)
            if n:
                out[(stage, state)] = n
        return out

    def survey_tasks(self, survey_id: str, stage: str | None = None) -> list[TaskRecord]:
        q = RECORD_SELECT + " WHERE survey_id=?"
        args: tuple = (survey_id,)
        if stage:
            q += " AND stage=?"
            args += (stage,)
        with self._lock:
            return [TaskRecord(*r) for r in self.db.execute(q + " ORDER BY seq", args).fetchall()]

    def record(self, task_id: str, lock: bool = False) -> TaskRecord | None:
        """(Inside `transaction`; `get` is the same on its own.) A task by id, or None; `lock`: its row locked
        until the transaction ends (PostgreSQL)."""
        r = self.db.execute(RECORD_SELECT + " WHERE task_id=?" + (self.db.for_update if lock else ""),
                            (task_id,)).fetchone()
        return TaskRecord(*r) if r else None

    def done_tasks(self, survey_id: str, stage: str, prefix: str | None = None) -> list[TaskRecord]:
        """(Inside `transaction`.) A survey's finished tasks of one stage (whose ids start with `prefix`), in
        the order they were queued."""
        q = RECORD_SELECT + " WHERE survey_id=? AND stage=? AND state=?"
        args: tuple = (survey_id, stage, DONE)
        if prefix:
            q += " AND task_id LIKE ?"
            args += (prefix.replace("%", r"\%").replace("_", r"\_") + "%",)
            q += " ESCAPE '\\'"
        return [TaskRecord(*r) for r in self.db.execute(q + " ORDER BY seq", args).fetchall()]


class _Tx:
    def __init__(self, q: TaskQueue):
        self.q = q

    def __enter__(self):
        self.q._lock.acquire()
        try:
            self.q.db.begin()
        except BaseException:
            self.q._lock.release()
            raise
        return self.q.db

    def __exit__(self, exc_type, exc, tb):
        try:
            self.q.db.end(commit=exc_type is None)
        finally:
            self.q._lock.release()
        return False
