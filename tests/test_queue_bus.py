"""The work queue on real Zenoh (loopback): sharing, crashes, freezes, restarts, bad input, SIGTERM."""
from __future__ import annotations

import collections
import os
import signal
import sys
import time

import pytest

from firebim.v1 import queue_pb2, stages_pb2

from firebim.runtime import keys
from firebim.runtime.bus import Client, RemoteError
from firebim.runtime.queue import TaskQueue

from .busutil import ROOT, LocalBus, Proc, free_port, metric_value, scrape, wait_coordinator

pytestmark = pytest.mark.bus

HANDLER = "tests.queue_handlers:SPEC"


@pytest.fixture
def bus(tmp_path):
    b = LocalBus(tmp_path, stages=("echo",))
    yield b
    b.close()


def enqueue(session, n: int, prefix: str = "t") -> list[str]:
    wait_coordinator(session)
    client = Client(session, keys.queue_enqueue("echo"), queue_pb2.AckReply, 10)
    ids = []
    for i in range(n):
        tid = f"{prefix}{i:04d}"
        msg = stages_pb2.SkippedInput(name=tid)
        client.call(queue_pb2.Task(envelope={"task_id": tid, "survey_id": "raw", "stage": "echo"},
                                   payload=msg.SerializeToString(), payload_type=msg.DESCRIPTOR.full_name))
        ids.append(tid)
    return ids


def wait_done(db_path: str, n: int, timeout_s: float, procs=()) -> TaskQueue:
    q = TaskQueue(db_path)
    deadline = time.time() + timeout_s
    while time.time() < deadline:
        if q.depth().get(("echo", "done"), 0) >= n:
            return q
        time.sleep(0.2)
    logs = "\n".join(p.output()[-2000:] for p in procs)
    raise AssertionError(f"only {q.depth()} after {timeout_s}s\n{logs}")


def results_by_worker(q: TaskQueue) -> collections.Counter:
    c = collections.Counter()
    for rec in q.survey_tasks("raw"):
        assert rec.state == "done", rec
        c[rec.worker_id] += 1
    return c


def start_coordinator(bus, lease_s=3.0, metrics_port=0):
    return bus.start("coordinator", [f"queue.lease_s={lease_s}", "queue.sweep_interval_s=0.2",
                                     "queue.liveliness_grace_s=1.0"], name=f"coord-{time.time_ns()}",
                     metrics_port=metrics_port)


def test_three_workers_share_300_tasks(bus):
    start_coordinator(bus)
    workers = [bus.start("echo", ["stage={sleep_s: 0.01}"], HANDLER, name=f"w{i}") for i in range(3)]
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 300)
    q = wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 300, 90, workers)
    per = results_by_worker(q)
    print(f"(a) 300 tasks by worker: {dict(per)}")
    assert sum(per.values()) == 300
    assert len(per) == 3
    assert min(per.values()) >= 60, per  # each worker did at least 20%


def test_sigkill_worker_mid_run_loses_nothing(bus):
    start_coordinator(bus, lease_s=3.0)
    workers = [bus.start("echo", ["stage={sleep_s: 0.02}"], HANDLER, name=f"w{i}") for i in range(3)]
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 300)
        time.sleep(1.0)
        workers[0].signal(signal.SIGKILL)
    q = wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 300, 90, workers)
    recs = q.survey_tasks("raw")
    assert len(recs) == 300 and all(r.state == "done" for r in recs)
    # Each task has exactly one recorded result (the primary key guarantees one row;
    # the result is the first ack's and later duplicates are only counted).
    assert len({r.task_id for r in recs}) == 300
    print(f"(b) SIGKILL: 300/300 done, by worker {dict(results_by_worker(q))}, redelivered after liveliness loss: "
          f"{q.counter('redelivered_worker_lost')}, lease expiries: {q.counter('redelivered_lease_expired')}, "
          f"duplicate acks: {q.counter('duplicate_acks')}")


def test_sigstop_worker_tasks_redelivered_after_lease(bus):
    start_coordinator(bus, lease_s=2.0)
    frozen = bus.start("echo", ["stage={sleep_s: 0.5}", "worker.max_in_flight=4"], HANDLER, name="frozen")
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 8)
        time.sleep(0.8)
        frozen.signal(signal.SIGSTOP)
        t_stop = time.time()
        healthy = bus.start("echo", [], HANDLER, name="healthy")
        q = wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 8, 60, [healthy])
        elapsed = time.time() - t_stop
        frozen.signal(signal.SIGCONT)
    per = results_by_worker(q)
    print(f"(c) SIGSTOP: by worker {dict(per)}, lease expiries {q.counter('redelivered_lease_expired')}, "
          f"all 8 done {elapsed:.1f}s after the freeze (lease 2 s)")
    assert per["healthy"] >= 3, per
    assert q.counter("redelivered_lease_expired") >= 1
    assert elapsed >= 1.0  # waited for the lease, not instantly stolen


def test_worker_stuck_in_a_task_exits_for_restart_and_the_task_is_redone(bus):
    """A task whose call never returns (a native deadlock looks the same: the loop keeps renewing the
    lease): past the stage's task_timeout_s the worker logs every stack and exits 75 unconfirmed; the
    task is redelivered as a counted attempt and another worker finishes it."""
    from firebim.runtime.worker import EXIT_STUCK
    start_coordinator(bus, lease_s=2.0)
    stuck = bus.start("echo", ["stage={sleep_s: 3600}"], "tests.queue_handlers:IMPATIENT_SPEC", name="stuck")
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 3)
        time.sleep(0.5)
        healthy = bus.start("echo", [], HANDLER, name="healthy")
        q = wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 3, 60, [stuck, healthy])
    assert stuck.wait(10) == EXIT_STUCK
    out = stuck.output()
    assert "stuck; every thread's stack follows" in out and "_echo" in out, out[-3000:]
    recs = {r.task_id: r for r in q.survey_tasks("raw")}
    assert all(r.worker_id == "healthy" for r in recs.values()), recs
    assert max(r.attempt for r in recs.values()) == 2   # the stuck delivery counted


def test_coordinator_restart_mid_run_resumes(bus):
    coord = start_coordinator(bus, lease_s=2.0)
    workers = [bus.start("echo", ["stage={sleep_s: 0.02}"], HANDLER, name=f"w{i}") for i in range(2)]
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 200)
        time.sleep(1.0)
        coord.signal(signal.SIGKILL)
        coord.wait(10)
        time.sleep(1.0)
        start_coordinator(bus, lease_s=2.0)
    q = wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 200, 90, workers)
    recs = q.survey_tasks("raw")
    print(f"(d) coordinator SIGKILL + restart: {sum(r.state == 'done' for r in recs)}/200 done, "
          f"redelivered {q.counter('redelivered_worker_lost') + q.counter('redelivered_lease_expired')}, "
          f"duplicate acks {q.counter('duplicate_acks')}")
    assert len(recs) == 200 and all(r.state == "done" for r in recs)


def test_malformed_and_oversized_rejected_and_counted(bus):
    port = free_port()
    start_coordinator(bus, metrics_port=port)
    bus.procs[-1].p  # noqa: B018
    with bus.session() as s, bus.session("echo") as as_worker:   # only an echo worker may pull echo tasks
        wait_coordinator(s)   # under load it takes longer to come up than a fixed sleep allowed
        pull = Client(as_worker, keys.queue_pull("echo"), queue_pb2.PullReply, 5)
        with pytest.raises(RemoteError, match="not a valid firebim.v1.PullRequest"):
            pull.call_raw(b"\xff\xff\xff\x00garbage")
        big = Client(s, keys.BLOB_PUT, queue_pb2.AckReply, 10)
        with pytest.raises(RemoteError, match="exceeds max_payload_bytes"):
            big.call_raw(b"x" * (64 * 1024 * 1024 + 1), timeout_s=30)
        # still serving
        reply = pull.call(queue_pb2.PullRequest(worker_id="probe", stage="echo", max_tasks=1))
        assert len(reply.tasks) == 0
        enqueue(s, 3)
        worker = bus.start("echo", [], HANDLER, name="w")
        wait_done(f"{bus.tmp}/coordinator/queue.sqlite", 3, 30, [worker])
    text = scrape(port)
    assert metric_value(text, "firebim_coordinator_rejected_messages_total", 'reason="malformed"') == 1
    assert metric_value(text, "firebim_coordinator_rejected_messages_total", 'reason="too_large"') == 1
    log = bus.procs[1].output()
    assert "rejected message" in log


def test_sigterm_clean_exit_keeps_task_in_hand(bus):
    start_coordinator(bus, lease_s=30.0)
    port = free_port()
    w = bus.start("echo", ["stage={sleep_s: 2.0}"], HANDLER, name="slow", metrics_port=port)
    with bus.session() as s:
        time.sleep(1.5)
        enqueue(s, 3)
        time.sleep(1.0)  # first task in hand
        assert "firebim_echo_up 1.0" in scrape(port)
        t0 = time.time()
        w.signal(signal.SIGTERM)
        rc = w.wait(10)
        dt = time.time() - t0
    print(f"(f) SIGTERM: exit {rc} after {dt:.2f}s")
    assert rc == 0 and dt < 10
    q = TaskQueue(f"{bus.tmp}/coordinator/queue.sqlite")
    depth = q.depth()
    # the task in hand was finished (not lost), the rest stay queued, nothing is left leased
    assert depth.get(("echo", "done"), 0) == 1
    assert depth.get(("echo", "queued"), 0) == 2
    assert depth.get(("echo", "leased"), 0) == 0


@pytest.mark.serial
def test_two_workers_double_throughput_when_the_model_step_is_the_bottleneck(bus):
    """Injected 0.25 s per task stands for the model's cost (2 cores cannot show it with real inference)."""
    start_coordinator(bus)
    db = f"{bus.tmp}/coordinator/queue.sqlite"
    times = {}
    with bus.session() as s:
        time.sleep(1.5)
        for n_workers, prefix in ((1, "a"), (2, "b")):
            ws = [bus.start("echo", ["stage={sleep_s: 0.25}"], HANDLER, name=f"{prefix}{i}") for i in range(n_workers)]
            time.sleep(2.0)
            t0 = time.time()
            enqueue(s, 24, prefix)
            q = TaskQueue(db)
            while sum(1 for r in q.survey_tasks("raw") if r.task_id.startswith(prefix) and r.state == "done") < 24:
                time.sleep(0.05)
            times[n_workers] = time.time() - t0
            for w in ws:
                w.stop()
    ratio = times[1] / times[2]
    print(f"scaling: 24 tasks of 0.25 s: 1 worker {times[1]:.2f}s, 2 workers {times[2]:.2f}s, ratio {ratio:.2f}")
    assert ratio >= 1.8, times


def test_service_waiting_for_an_absent_router_stops_on_sigterm(tmp_path):
    """A worker started before (or without) its router waits for it, says so, shows its stacks on
    SIGUSR1, and still honours SIGTERM."""
    port = free_port()
    p = Proc("split", [sys.executable, "-m", "firebim.cli", "serve", "split", "--set",
                       f'bus.connect=["tcp/127.0.0.1:{port}"]', "--set", f"metrics_port={free_port()}"],
             str(tmp_path / "split.log"), dict(os.environ, PYTHONPATH=ROOT))
    # its signal handlers are in place once it serves /metrics (start-up takes 0.2 s idle, >10 s under load)
    deadline = time.time() + 60
    while "metrics on" not in p.output() and p.alive() and time.time() < deadline:
        time.sleep(0.2)
    time.sleep(1.0)
    assert p.alive(), p.output()
    p.signal(signal.SIGUSR1)   # an operator asks where it is waiting: every thread's stack, and it goes on
    time.sleep(0.5)
    assert p.alive() and "open_session" in p.output() and "Thread 0x" in p.output(), p.output()
    p.signal(signal.SIGTERM)
    assert p.wait(10) == 0
    assert f"stopped while waiting for the Zenoh router at tcp/127.0.0.1:{port}" in p.output()
    p.stop()


def test_local_stack_heal_restarts_an_exited_worker(tmp_path, monkeypatch):
    """`firebim run`/`demo`/`wait` keep the local stack up while they wait: a worker that exited
    (killed, or stuck and gave up) is started again with the stack's own worker counts."""
    from firebim import stack
    monkeypatch.setenv("FIREBIM_HOME", str(tmp_path / "home"))
    workers = {s: 0 for s in stack.STAGES} | {"split": 1}
    state = stack.up(workers, port=free_port())
    try:
        split = next(p for p in state["procs"] if p["stage"] == "split")
        assert stack.heal() == []          # nothing to do while all run
        os.kill(split["pid"], signal.SIGKILL)
        time.sleep(0.3)
        assert stack.heal() == [split["name"]]
        now = [p for p in stack.load_state()["procs"] if p["stage"] == "split"]
        assert len(now) == 1 and now[0]["pid"] != split["pid"] and stack._alive(now[0])
        assert stack.load_state()["workers"] == workers
        # a worker that keeps exiting is not restarted forever: the caller is told, with its log's last line
        for k in range(stack.CRASH_LOOP):
            pid = next(p["pid"] for p in stack.load_state()["procs"] if p["stage"] == "split")
            os.kill(pid, signal.SIGKILL)
            time.sleep(0.3)
            if k < stack.CRASH_LOOP - 1:
                assert len(stack.heal()) == 1
        with pytest.raises(stack.StackError, match=f"split exited {stack.CRASH_LOOP + 1} times in 60 s; its log ends"):
            stack.heal()
        # a process is known by pid and start time: the pid of another program (after a reboot) is not ours
        import psutil
        me = {"pid": os.getpid(), "started": psutil.Process().create_time()}
        assert stack._alive(me) and not stack._alive(me | {"started": me["started"] - 3600})
    finally:
        stack.down()
