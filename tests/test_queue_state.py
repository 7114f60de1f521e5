"""The queue at portfolio scale (issue #21): the round-robin kept as state, no statement of the hot path or the
sweeps scanning the task table, finished counts that do not scan the history, and an older queue file upgraded."""
from __future__ import annotations

import sqlite3
import time

from firebim.runtime.queue import NewTask, TaskQueue


def _tasks(survey, n, stage="segment", start=0):
    return [NewTask(f"{survey}-{stage}-{i}", survey, stage, b"x" * 200, "x") for i in range(start, start + n)]


def _scans(q: TaskQueue, fn) -> list[str]:
    """Run fn and return every statement it executed whose query plan scans the tasks table (a scan of the
    partial indexes over leased tasks is allowed: it is bounded by the tasks in flight, not by the queue)."""
    seen: list[str] = []
    q.db.conn.set_trace_callback(seen.append)
    try:
        fn()
    finally:
        q.db.conn.set_trace_callback(None)
    bad = []
    for sql in seen:
        head = sql.lstrip().split(None, 1)[0].upper()
        if head not in ("SELECT", "UPDATE", "INSERT", "DELETE"):
            continue
        plan = q.db.execute("EXPLAIN QUERY PLAN " + sql).fetchall()
        if any(d.startswith("SCAN tasks") and "INDEX tasks_leased_" not in d for *_, d in plan):
            bad.append(f"{sql}\n  -> {[d for *_, d in plan]}")
    return bad


def test_hot_path_and_sweeps_never_scan_the_task_table(tmp_path):
    q = TaskQueue(str(tmp_path / "q.sqlite"), lease_s=5.0)
    for s in range(20):
        q.enqueue(_tasks(f"s{s}", 200))
    leased = []
    assert _scans(q, lambda: q.enqueue(_tasks("late", 50))) == []
    assert _scans(q, lambda: leased.extend(q.lease("segment", "w1", 3))) == []
    t = leased[0]
    assert _scans(q, lambda: q.complete(t.task_id, t.lease_id, b"r", "y", follow_up=lambda rec: _tasks(
        rec.survey_id, 1, stage="merge"))) == []
    assert _scans(q, lambda: q.fail(leased[1].task_id, leased[1].lease_id, "boom")) == []
    assert _scans(q, lambda: q.release(leased[2].task_id, leased[2].lease_id)) == []
    assert _scans(q, lambda: q.expire(time.time() + 60)) == []
    assert _scans(q, lambda: q.release_workers_not_in({"w1"})) == []
    assert _scans(q, lambda: q.overdue(time.time_ns())) == []
    # the coordinator asks every ack's task stage (a worker may confirm only its own stage's tasks)
    assert _scans(q, lambda: q.stage_of(t.task_id)) == []
    assert q.stage_of(t.task_id) == "segment" and q.stage_of("no-such-task") is None
    # merge task from the follow-up, the failed one and the done one are all counted
    d = q.depth()
    assert d[("segment", "done")] == 1 and d[("segment", "failed")] == 1 and d[("merge", "queued")] == 1
    assert d[("segment", "queued")] == 20 * 200 + 50 - 2


def test_round_robin_state_follows_every_way_work_comes_and_goes(queue_url, tmp_path):
    q = TaskQueue(queue_url(), lease_s=1.0, max_attempts=3)
    q.enqueue(_tasks("a", 3))
    (a0,) = q.lease("segment", "w", 1)
    assert a0.survey_id == "a"
    q.enqueue(_tasks("b", 3))
    # b was never served: it goes before a, then they alternate
    order = [t.survey_id for t in (q.lease("segment", "w", 1)[0] for _ in range(4))]
    assert order == ["b", "a", "b", "a"], order
    # a is drained, b has one left. A task of a handed back puts a in the round-robin again at its own turn:
    # a was served last, so b goes first
    q.release(a0.task_id, a0.lease_id)
    assert [q.lease("segment", "w", 1)[0].survey_id for _ in range(2)] == ["b", "a"]
    assert q.lease("segment", "w", 1) == []
    # an expired lease comes back too
    q2 = TaskQueue(queue_url("q2"), lease_s=1.0)
    q2.enqueue(_tasks("c", 1))
    (c0,) = q2.lease("segment", "w", 1, now=time.time())
    assert q2.lease("segment", "w", 1) == []
    assert q2.expire(time.time() + 10) == [c0.task_id]
    assert q2.lease("segment", "w", 1)[0].task_id == c0.task_id


def test_a_failed_survey_is_skipped_and_counted(queue_url, tmp_path):
    q = TaskQueue(queue_url())
    q.enqueue(_tasks("dead", 100) + _tasks("live", 2))
    with q.transaction():
        assert q.drop_queued("dead", "survey failed") == 100
    got = [t.survey_id for t in q.lease("segment", "w", 5)]
    assert got == ["live", "live"]
    assert q.depth() == {("segment", "failed"): 100, ("segment", "leased"): 2}


def test_a_queue_file_from_before_the_ready_set_is_upgraded_on_open(tmp_path):
    path = str(tmp_path / "q.sqlite")
    q = TaskQueue(path)
    q.enqueue(_tasks("old", 4) + _tasks("older", 2))
    (t,) = q.lease("segment", "w", 1)
    q.complete(t.task_id, t.lease_id, b"r", "y")
    q.close()
    # what an older version left: no ready set, no finished counters
    db = sqlite3.connect(path)
    db.executescript("DROP TABLE ready; DELETE FROM counters WHERE name LIKE 'done:%' OR name LIKE 'failed:%'"
                     " OR name='finished_counted';")
    db.commit()
    db.close()
    q2 = TaskQueue(path)
    assert q2.depth() == {("segment", "queued"): 5, ("segment", "done"): 1}
    assert sorted(t.survey_id for t in q2.lease("segment", "w", 10)) == ["old"] * 3 + ["older"] * 2
    q2.close()
    assert TaskQueue(path).depth()[("segment", "done")] == 1  # counted once, not again on every open


def _survey(tmp_path, queue_url, **queue_kw):
    """A pipeline over a fresh queue with one submitted survey; returns (queue, pipeline, survey id)."""
    from firebim.v1 import survey_pb2

    from firebim.coordinator.pipeline import Pipeline
    from firebim.runtime.store import LocalBlobStore
    q = TaskQueue(queue_url(), **queue_kw)
    store = LocalBlobStore(tmp_path / "store")
    p = Pipeline(q, store)
    req = survey_pb2.SurveyRequest(survey_id="b1-s1", images=[store.put(b"\xff\xd8frame", "image/jpeg", "f0.jpg")],
                                   ifc=store.put(b"ISO-10303-21;", "application/x-step", "m.ifc"))
    assert p.submit(req).accepted
    return q, p, "b1-s1"


def test_a_task_given_up_on_fails_its_survey_at_once_with_the_reason(queue_url, tmp_path):
    q, p, sid = _survey(tmp_path, queue_url, lease_s=1.0, max_attempts=2)
    for _ in range(2):
        (t,) = q.lease("ingest", "w", 1, now=time.time())
        q.expire(time.time() + 10)
    st = p.status(sid).surveys[0]
    assert st.state == survey_pb2_state("FAILED")
    assert "gave up after 2 deliveries" in st.failure.message and st.failure.input_name == t.task_id


def test_a_task_handed_back_on_every_try_is_bounded(queue_url, tmp_path):
    q, p, sid = _survey(tmp_path, queue_url, max_releases=3)
    for i in range(3):
        (t,) = q.lease("ingest", "w", 1)
        q.release(t.task_id, t.lease_id)
    assert q.lease("ingest", "w", 1) == []
    assert q.get(t.task_id).state == "failed" and "handed back 3 times" in q.get(t.task_id).error
    st = p.status(sid).surveys[0]
    assert st.state == survey_pb2_state("FAILED") and "queue.max_releases" in st.failure.message


def survey_pb2_state(name: str) -> int:
    from firebim.v1 import survey_pb2
    return survey_pb2.SurveyState.Value(f"SURVEY_STATE_{name}")
