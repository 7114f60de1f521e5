"""`make bench-queue`: the task queue's cost as it grows (in process, SQLite, no bus).

For each depth (tasks queued, across surveys) it fills a fresh queue in batches (200-byte payloads, as the
coordinator enqueues a frame's 18 faces or a survey's frames at once) and then times `lease(n=1)` + `complete`
in a loop, as one worker pulling one task at a time does. The baseline in the same run is the former round-robin
(grouping every queued task of the stage by survey on every lease), on the same database at the same depth.
Medians of --repeat runs. Writes build/bench_queue.json.

--postgres runs the same on PostgreSQL (a throw-away server, tools/pgserver.py; a fresh database per run; one
connection, so the client-server round trips are in the figures; no baseline: the former query was SQLite's).
Writes build/bench_queue_postgresql.json.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import sys
import tempfile
import time
import uuid

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))

from firebim.runtime.queue import LEASED, QUEUED, LeasedTask, NewTask, TaskQueue  # noqa: E402

DEPTHS = ((2_000, 10), (20_000, 10), (60_000, 30), (200_000, 100))


class GroupByQueue(TaskQueue):
    """The baseline: the round-robin recomputed from every queued row on each lease (the queue before #21)."""

    def lease(self, stage, worker_id, n=1, lease_s=None, now=None):
        lease_s = self.lease_s if lease_s is None else lease_s
        now = time.time() if now is None else now
        with self.transaction():
            out = []
            for _ in range(n):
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
                self.db.execute("UPDATE tasks SET state=?, attempt=attempt+1, lease_id=?, worker_id=?,"
                                " lease_expires=? WHERE task_id=?", (LEASED, lease_id, worker_id, now + lease_s, task_id))
                r = self.db.execute("SELECT survey_id, payload, payload_type, attempt, deadline_unix_nano,"
                                    " created_unix_nano FROM tasks WHERE task_id=?", (task_id,)).fetchone()
                out.append(LeasedTask(task_id, r[0], stage, r[1], r[2], r[3], lease_id, lease_s, r[4], r[5]))
            return out


def fill(q: TaskQueue, tasks: int, surveys: int, batch: int) -> tuple[float, float]:
    """Enqueue `tasks` round the surveys in batches; returns (overall rate, rate of the last batch)."""
    payload = b"x" * 200
    t0 = time.perf_counter()
    last = 0.0
    for start in range(0, tasks, batch):
        sid = f"s{(start // batch) % surveys:03d}"
        chunk = [NewTask(f"{sid}-t{i}", sid, "segment", payload, "x") for i in range(start, min(tasks, start + batch))]
        tb = time.perf_counter()
        q.enqueue(chunk)
        last = len(chunk) / max(time.perf_counter() - tb, 1e-9)
    return tasks / (time.perf_counter() - t0), last


def lease_complete(q: TaskQueue, ops: int, budget_s: float) -> float:
    """lease(n=1) + complete in a loop; tasks per second (stops early after budget_s)."""
    t0 = time.perf_counter()
    done = 0
    while done < ops:
        (t,) = q.lease("segment", "w1", 1)
        q.complete(t.task_id, t.lease_id, b"r" * 64, "y")
        done += 1
        if time.perf_counter() - t0 > budget_s:
            break
    return done / (time.perf_counter() - t0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3, help="runs per depth; medians are reported (default 3)")
    ap.add_argument("--ops", type=int, default=2000, help="lease + complete operations timed per run (default 2000)")
    ap.add_argument("--batch", type=int, default=1000, help="tasks per enqueue call (default 1000)")
    ap.add_argument("--max-tasks", type=int, default=200_000, help="skip depths above this (default 200000)")
    ap.add_argument("--postgres", action="store_true", help="the queue on PostgreSQL (a throw-away server)")
    args = ap.parse_args()
    server = None
    if args.postgres:
        from pgserver import PostgresServer
        server = PostgresServer()
    try:
        return _bench(args, server)
    finally:
        if server is not None:
            server.stop()


def _bench(args, server) -> int:
    rows = []
    print(f"{'queued':>8} {'surveys':>7} {'enqueue/s':>10} {'(last batch)':>12} {'lease+complete/s':>17}"
          f" {'group-by baseline/s':>20} {'ratio':>6}", flush=True)
    for tasks, surveys in DEPTHS:
        if tasks > args.max_tasks:
            continue
        runs = []
        for _ in range(args.repeat):
            with tempfile.TemporaryDirectory() as tmp:
                url = server.create_db(f"bench{uuid.uuid4().hex[:12]}") if server else f"{tmp}/q.sqlite"
                q = TaskQueue(url)
                # both loops below take tasks out; fill so that at least `tasks` stay queued throughout
                enq, enq_last = fill(q, tasks + 2 * args.ops, surveys, args.batch)
                ours = lease_complete(q, args.ops, budget_s=20)
                q.close()
                base = float("nan")
                if server is None:
                    b = GroupByQueue(url)
                    base = lease_complete(b, args.ops, budget_s=5)
                    b.close()
            runs.append((enq, enq_last, ours, base))
        med = [statistics.median(r[i] for r in runs) for i in range(4)]
        rows.append(dict(tasks=tasks, surveys=surveys, enqueue_per_s=med[0], enqueue_last_per_s=med[1],
                         lease_complete_per_s=med[2], baseline_lease_complete_per_s=None if server else med[3]))
        print(f"{tasks:>8,} {surveys:>7} {med[0]:>10,.0f} {med[1]:>12,.0f} {med[2]:>17,.0f}"
              + (f" {med[3]:>20,.0f} {med[2] / med[3]:>5.1f}x" if server is None else f" {'-':>20} {'-':>6}"),
              flush=True)
    if len(rows) > 1:
        flat = rows[-1]["lease_complete_per_s"] / rows[0]["lease_complete_per_s"]
        print(f"lease + complete at {rows[-1]['tasks']:,} queued is {flat:.2f}x the rate at {rows[0]['tasks']:,}")
    (ROOT / "build").mkdir(exist_ok=True)
    name = "bench_queue_postgresql.json" if server else "bench_queue.json"
    (ROOT / "build" / name).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
