"""Two coordinators on one PostgreSQL queue (#21), in process: each its own connection, pipeline and threads,
leasing and acking the same surveys at once, with the DAG's stages faked (tests/test_dag.py). What a user would
see go wrong if the queue were not safe to share: a frame whose last two faces were acked by different
coordinators at the same moment and never merged (a survey that hangs), a task whose effect happens twice, a
survey left waiting after one coordinator died in the middle of an ack."""
from __future__ import annotations

import collections
import threading
import time

import pytest

from firebim.coordinator.pipeline import PIPELINE_STAGES, Pipeline
from firebim.runtime.queue import TaskQueue
from firebim.runtime.store import LocalBlobStore
from firebim.v1 import survey_pb2

from .pgutil import pg_bin
from . import test_dag
from .test_dag import fakes, request

pytestmark = pytest.mark.skipif(pg_bin() is None, reason="postgresql not installed (tools/setup.sh test)")
SURVEYS = ("s-a", "s-b")
# the cube map's 18 faces per frame: consecutive leases of one survey are faces of one frame, acked by either
N_FRAMES, N_FACES = 4, 18


class Coordinator:
    """A coordinator's queue and pipeline with `threads` loops that lease every stage's tasks, run the fakes and
    ack them (as its workers would), and sweep expired leases."""
    # SfM's parts one frame each, and its mapping cut around the revisit pairs' matching (off by default), so that
    # its every fan-in is raced by the two coordinators
    SFM = {"frames_per_part": 1, "match_frames_per_part": 1, "revisit_pairs_per_part": 96}

    def __init__(self, url: str, store: LocalBlobStore, handlers: dict, acks: collections.Counter, name: str):
        self.q = TaskQueue(url, lease_s=1.0)
        # SfM's parts one frame each: the most fan-in
        self.p = Pipeline(self.q, store, {"reconstruct": self.SFM})
        self.handlers, self.acks, self.name = handlers, acks, name
        self.stop = threading.Event()
        self.errors: list[BaseException] = []
        self.die_after: int | None = None   # follow-ups before this coordinator dies in the middle of an ack
        self.follow_ups = 0

    def follow_up(self, rec):
        self.follow_ups += 1
        if self.die_after is not None and self.follow_ups > self.die_after:
            self.q.db.conn.close()   # as SIGKILL does: the server rolls the open transaction back
            raise SystemExit("killed")
        time.sleep(0.002)   # a real follow-up parses results and writes blobs: the other coordinator acks meanwhile
        return self.p.follow_up(rec)

    def loop(self, worker: str) -> None:
        try:
            while not self.stop.is_set():
                ran = False
                for stage in PIPELINE_STAGES:
                    for t in self.q.lease(stage, f"{self.name}-{worker}", 1):
                        spec = self.handlers[stage]
                        msg = spec.input_type()
                        msg.ParseFromString(t.payload)
                        res = spec.run(msg, None)
                        ack = self.q.complete(t.task_id, t.lease_id, res.SerializeToString(),
                                              res.DESCRIPTOR.full_name, follow_up=self.follow_up)
                        if ack.first:
                            self.acks[t.task_id] += 1
                        ran = True
                self.q.expire()
                if not ran:
                    time.sleep(0.01)
        except SystemExit:
            pass
        except BaseException as exc:  # noqa: BLE001 -- reported by the test
            self.errors.append(exc)


def _run(pg_server, tmp_path, kill: bool, monkeypatch):
    monkeypatch.setattr(test_dag, "N_FRAMES", N_FRAMES)
    monkeypatch.setattr(test_dag, "N_FACES", N_FACES)
    url = pg_server.create_db(f"shared{time.time_ns()}")
    store = LocalBlobStore(tmp_path / "store")   # one store both reach (a shared volume in a deployment)
    log: list[str] = []
    acks: collections.Counter = collections.Counter()
    a = Coordinator(url, store, fakes(log), acks, "a")
    b = Coordinator(url, store, fakes(log), acks, "b")
    if kill:
        b.die_after = 40
    for sid in SURVEYS:
        assert (a, b)[SURVEYS.index(sid) % 2].p.submit(request(store, sid)).accepted
    threads = [threading.Thread(target=c.loop, args=(str(i),), daemon=True) for c in (a, b) for i in range(3)]
    for t in threads:
        t.start()
    deadline = time.monotonic() + 60
    states = {}
    while time.monotonic() < deadline:
        states = {s.survey_id: s.state for s in a.p.status().surveys}
        if all(v == survey_pb2.SURVEY_STATE_SUCCEEDED for v in states.values()) and len(states) == len(SURVEYS):
            break
        time.sleep(0.05)
    a.stop.set()
    b.stop.set()
    for t in threads:
        t.join(10)
    assert not a.errors and (kill or not b.errors), a.errors + b.errors
    return a, acks, log, states


@pytest.mark.parametrize("kill", [False, True], ids=["both-alive", "one-killed-mid-ack"])
def test_two_coordinators_on_one_queue_finish_every_survey_with_each_effect_once(pg_server, tmp_path, kill,
                                                                                  monkeypatch):
    a, acks, log, states = _run(pg_server, tmp_path, kill, monkeypatch)
    assert states == {s: survey_pb2.SURVEY_STATE_SUCCEEDED for s in SURVEYS}, states
    # ingest, split, segment, merge; reconstruct's features and matches per frame (none for the last) and mapping
    # (shared out, `revisits_as_tasks`: its first mapping, one task for the revisit pairs the fake chooses, those of
    # these frames, and the mapping that closes the loop); the four per survey
    from firebim.reconstruct.inputs import revisits_as_tasks
    revisit_tasks = int(any(max(int(a[1]), int(b[1])) < N_FRAMES for a, b in test_dag.REVISITS))
    tasks_per_survey = (1 + N_FRAMES + N_FRAMES * N_FACES + N_FRAMES + 2 * N_FRAMES
                        + (1 + revisit_tasks if revisits_as_tasks(Coordinator.SFM) else 0) + 4)   # (frames_per_part 1)
    for sid in SURVEYS:
        recs = a.q.survey_tasks(sid)
        assert len(recs) == tasks_per_survey and all(r.state == "done" for r in recs), \
            collections.Counter((r.stage, r.state) for r in recs)
        # every frame merged exactly once, from its faces; one writer: no fan-in lost or made twice
        assert sorted(r.task_id for r in recs if r.stage == "merge") == [f"merge:{sid}:{i}" for i in range(N_FRAMES)]
    # each task's result recorded once (a late or repeated ack is a duplicate, not a second effect)
    assert acks and max(acks.values()) == 1 and sum(acks.values()) == tasks_per_survey * len(SURVEYS)
    depth = a.q.depth()
    assert {k: v for k, v in depth.items() if k[1] != "done"} == {}
    assert sum(v for (_, st), v in depth.items() if st == "done") == tasks_per_survey * len(SURVEYS)
    if kill:  # the killed coordinator's ack never landed: its task was leased again and done by the other
        assert a.q.counter("redelivered_lease_expired") >= 1
    a.q.close()


def test_a_surveys_acks_wait_for_each_other_across_coordinators_and_other_surveys_do_not(pg_server):
    """The rule that makes fan-in safe on a shared queue, shown directly: while coordinator A is inside an ack of
    survey S (its follow-up still deciding what comes next), coordinator B's ack of another stage's task of S waits
    for it, and sees A's result when it runs; an ack of another survey does not wait."""
    from firebim.runtime.queue import NewTask
    url = pg_server.create_db(f"locks{time.time_ns()}")
    qa, qb = TaskQueue(url), TaskQueue(url)
    qa.enqueue([NewTask("reconstruct:S", "S", "reconstruct", b"", "x"), NewTask("merge:S:3", "S", "merge", b"", "x"),
                NewTask("merge:T:0", "T", "merge", b"", "x")])
    (rec_s,) = qa.lease("reconstruct", "w", 1)
    leased = {t.task_id: t for t in qb.lease("merge", "w", 2)}
    inside, release = threading.Event(), threading.Event()
    seen_by_b: list[str] = []

    def slow_follow_up(rec):
        inside.set()
        release.wait(10)
        return []

    def b_follow_up(rec):
        seen_by_b.append(qb.record("reconstruct:S").state)
        return []

    ta = threading.Thread(target=qa.complete, args=(rec_s.task_id, rec_s.lease_id, b"r", "x", 0.0, slow_follow_up))
    ta.start()
    assert inside.wait(10)
    t_other = leased["merge:T:0"]
    started = time.monotonic()
    assert qb.complete(t_other.task_id, t_other.lease_id, b"r", "x").first       # another survey: not held up
    assert time.monotonic() - started < 1.0
    t_same = leased["merge:S:3"]
    tb = threading.Thread(target=qb.complete, args=(t_same.task_id, t_same.lease_id, b"r", "x", 0.0, b_follow_up))
    tb.start()
    tb.join(0.5)
    assert tb.is_alive() and not seen_by_b, "an ack of the same survey ran while another coordinator's was open"
    release.set()
    ta.join(10)
    tb.join(10)
    assert seen_by_b == ["done"]   # B decided with A's result in view: a fan-in waiting on both cannot be missed
    qa.close()
    qb.close()


def test_a_coordinator_whose_database_connection_is_dropped_carries_on(pg_server):
    """PostgreSQL restarted or failed over under a coordinator: the server ends its connection. The next request
    works on a new connection; nothing queued is lost."""
    import psycopg

    from firebim.runtime.queue import NewTask
    url = pg_server.create_db(f"drop{time.time_ns()}")
    q = TaskQueue(url)
    q.enqueue([NewTask(f"t{i}", "S", "echo", b"", "x") for i in range(3)])
    (t,) = q.lease("echo", "w", 1)
    with psycopg.connect(url, autocommit=True) as admin:   # what a server restart does to every session
        admin.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = current_database()"
                      " AND pid <> pg_backend_pid()")
    time.sleep(0.2)
    assert q.complete(t.task_id, t.lease_id, b"r", "x").first   # on a new connection, without an error
    assert {r.task_id: r.state for r in q.survey_tasks("S")} == {"t0": "done", "t1": "queued", "t2": "queued"}
    assert len(q.lease("echo", "w", 5)) == 2
    q.close()


def test_one_database_given_to_both_the_queue_and_the_portfolio_is_refused_by_the_second(pg_server, tmp_path):
    """The coordinator's queue and the portfolio each have a table `surveys`. Given one database URL for both, the
    second used to fail on "column building_id does not exist" (or the coordinator on its first survey); it is
    refused, whichever comes second, with a message that says what to do. The first one's data is untouched."""
    from firebim.portfolio.db import Database
    from firebim.runtime.sqldb import DatabaseError
    url = pg_server.create_db(f"both_{time.time_ns()}")
    Pipeline(TaskQueue(url), LocalBlobStore(tmp_path / "s1"))
    with pytest.raises(DatabaseError, match="not a firebim portfolio database.*each need a database of their own"):
        Database(url)
    Pipeline(TaskQueue(url), LocalBlobStore(tmp_path / "s1"))   # the queue still opens
    url2 = pg_server.create_db(f"both2_{time.time_ns()}")
    Database(url2).execute("INSERT INTO buildings VALUES ('b1', 'Hall', 90, 0)")
    with pytest.raises(DatabaseError, match="not a firebim queue database.*each need a database of their own"):
        TaskQueue(url2)
    assert Database(url2).query("SELECT name FROM buildings") == [("Hall",)]
    # SQLite: a portfolio file given to a coordinator as its queue
    Database(f"sqlite:///{tmp_path / 'portfolio.db'}")
    with pytest.raises(DatabaseError, match="not a firebim queue database"):
        TaskQueue(f"sqlite:///{tmp_path / 'portfolio.db'}")
    assert "tasks" not in {r[0] for r in Database(f"sqlite:///{tmp_path / 'portfolio.db'}").query(
        "SELECT name FROM sqlite_master WHERE type='table'")}       # nothing of the queue's written into it


def test_coordinators_starting_together_on_a_new_database_all_come_up(pg_server, tmp_path):
    """Two coordinators (and portfolio processes) started at the same moment on an empty database both create
    the schema; without the schema lock one of them dies on the catalogue's unique index ("duplicate key ...
    pg_type") and the deployment runs one coordinator short. Several rounds, each on fresh databases (the queue's
    and the portfolio's: each needs its own, see the next test)."""
    from firebim.portfolio.db import Database
    for rnd in range(4):
        url = pg_server.create_db(f"start{rnd}_{time.time_ns()}")
        url_portfolio = pg_server.create_db(f"startp{rnd}_{time.time_ns()}")
        barrier = threading.Barrier(4)
        errors: list[BaseException] = []

        def start(k: int) -> None:
            try:
                barrier.wait()
                if k % 2:
                    Database(url_portfolio)
                else:
                    Pipeline(TaskQueue(url), LocalBlobStore(tmp_path / f"store{rnd}"))
            except BaseException as exc:   # noqa: BLE001 - reported below
                errors.append(exc)
        threads = [threading.Thread(target=start, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert not errors, errors
        q = TaskQueue(url)
        assert q.counter("finished_counted") == 1   # the schema made once, its one-off counting done once
