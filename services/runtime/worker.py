"""The generic stage worker: pull leased tasks, run the stage function, confirm.

One loop per process, polling the stop event that SIGTERM sets. The task in
hand runs on a helper thread so the loop can renew its lease and, on shutdown,
wait up to `shutdown_grace_s` for it before handing it back (RELEASED) — the
task is never lost, only redelivered.
"""
from __future__ import annotations

import faulthandler
import logging
import os
import socket
import sys
import threading
import time

from firebim.v1 import common_pb2, queue_pb2

from . import keys
from .bus import BusError, Client, RejectedMessage, decode
from .config import ServiceConfig
from .metrics import ServiceMetrics
from .stage import StageContext, StageInputError, StageSpec

log = logging.getLogger(__name__)

# Exit status of a worker that gave up on a stuck task (EX_TEMPFAIL): restart me.
EXIT_STUCK = 75


def default_worker_id(stage: str) -> str:
    return f"{stage}-{socket.gethostname()}-{os.getpid()}".replace("/", "_").replace(".", "_")


class Worker:
    def __init__(self, cfg: ServiceConfig, spec: StageSpec, session, metrics: ServiceMetrics, store):
        self.cfg = cfg
        self.spec = spec
        self.session = session
        self.metrics = metrics
        self.store = store
        self.worker_id = cfg.worker_id or default_worker_id(spec.name)
        t = cfg.bus.request_timeout_s
        # the worker's loops retry these themselves, checking for a stop request in between
        self.pull = Client(session, keys.queue_pull(spec.name), queue_pb2.PullReply, t, wait_for_server=False)
        self.ack = Client(session, keys.queue_ack(spec.name), queue_pb2.AckReply, t, wait_for_server=False)
        self.renew = Client(session, keys.queue_renew(spec.name), queue_pb2.AckReply, t, wait_for_server=False)
        self.done = 0

    def run(self, stop: threading.Event) -> None:
        token = self.session.liveliness().declare_token(keys.worker_token(self.spec.name, self.worker_id))
        log.info("worker %s serving stage %s", self.worker_id, self.spec.name)
        last_error = 0.0
        try:
            while not stop.is_set():
                try:
                    reply = self.pull.call(queue_pb2.PullRequest(
                        worker_id=self.worker_id, stage=self.spec.name,
                        max_tasks=self.cfg.worker.max_in_flight))
                except BusError as exc:
                    if time.monotonic() - last_error > 10:
                        log.warning("cannot reach the queue (%s); retrying", exc)
                        last_error = time.monotonic()
                    stop.wait(0.5)
                    continue
                if not reply.tasks:
                    stop.wait(self.cfg.worker.idle_poll_s)
                    continue
                for task in reply.tasks:
                    if stop.is_set():
                        self._confirm(task, queue_pb2.TASK_OUTCOME_RELEASED)
                    else:
                        self._process(task, stop)
        finally:
            token.undeclare()
            log.info("worker %s stopped after %d tasks", self.worker_id, self.done)

    def _process(self, task: queue_pb2.Task, stop: threading.Event) -> None:
        env = task.envelope
        t0 = time.monotonic()
        try:
            msg = decode(self.spec.input_type, task.payload, self.cfg.bus.max_payload_bytes,
                         f"task {env.task_id}")
        except RejectedMessage as exc:
            self.metrics.rejected.labels(exc.reason).inc()
            log.error("rejected task %s: %s", env.task_id, exc)
            self._confirm(task, queue_pb2.TASK_OUTCOME_FAILED, error=common_pb2.Error(
                code=common_pb2.ERROR_CODE_TOO_LARGE if exc.reason == "too_large" else common_pb2.ERROR_CODE_INVALID_INPUT,
                message=str(exc), input_name=env.task_id))
            return
        ctx = StageContext(store=self.store, params=self.cfg.stage, log=logging.getLogger(f"stage.{self.spec.name}"),
                           progress=self.metrics.progress.set,
                           work_dir=os.path.join(self.cfg.store.root, "..", "work", self.spec.name))
        box: dict = {}

        def target():
            try:
                box["result"] = self.spec.run(msg, ctx)
            except BaseException as exc:  # reported to the loop below
                box["error"] = exc

        th = threading.Thread(target=target, name=f"task:{env.task_id}", daemon=True)
        th.start()
        renew_every = max(task.lease_seconds / 3.0, 0.2)
        next_renew = time.monotonic() + renew_every
        stop_since = None
        limit = self.cfg.worker.task_timeout_s
        limit = self.spec.timeout_s(msg) if limit < 0 else limit
        while th.is_alive():
            th.join(0.1)
            now = time.monotonic()
            if limit and now - t0 > limit:
                self._give_up_stuck(env.task_id, now - t0)
            if now >= next_renew and th.is_alive():
                next_renew = now + renew_every
                try:
                    self.renew.call(queue_pb2.LeaseRenewal(worker_id=self.worker_id, task_id=env.task_id,
                                                          lease_id=task.lease_id))
                except BusError as exc:
                    log.warning("lease renewal for %s failed: %s", env.task_id, exc)
            if stop.is_set():
                stop_since = stop_since or now
                if now - stop_since > self.cfg.worker.shutdown_grace_s:
                    log.warning("task %s not finished within the shutdown grace; handing it back", env.task_id)
                    self._confirm(task, queue_pb2.TASK_OUTCOME_RELEASED)
                    return
        dt = time.monotonic() - t0
        self.metrics.task_seconds.observe(dt)
        self.metrics.progress.set(0)
        err = box.get("error")
        if err is None:
            result = box["result"]
            self._confirm(task, queue_pb2.TASK_OUTCOME_SUCCEEDED, result=result.SerializeToString(),
                          result_type=result.DESCRIPTOR.full_name, duration=dt)
        elif isinstance(err, StageInputError):
            log.error("task %s failed on bad input: %s", env.task_id, err)
            self._confirm(task, queue_pb2.TASK_OUTCOME_FAILED, duration=dt, error=common_pb2.Error(
                code=common_pb2.ERROR_CODE_INVALID_INPUT, message=str(err), input_name=env.task_id))
        elif isinstance(err, BusError):
            log.warning("task %s hit a bus error (%s); handing it back for redelivery", env.task_id, err)
            self._confirm(task, queue_pb2.TASK_OUTCOME_RELEASED)
        else:
            log.error("task %s failed: %s: %s", env.task_id, type(err).__name__, err, exc_info=err)
            self._confirm(task, queue_pb2.TASK_OUTCOME_FAILED, duration=dt, error=common_pb2.Error(
                code=common_pb2.ERROR_CODE_STAGE_FAILED, message=f"{type(err).__name__}: {err}",
                input_name=env.task_id))

    def _give_up_stuck(self, task_id: str, seconds: float) -> None:
        """The task's thread has run past worker.task_timeout_s: Python cannot stop it, so the
        process goes. Not confirmed, so the queue redelivers it (counted: a task that hangs every
        time fails its survey after queue.max_attempts instead of hanging it)."""
        log.error("task %s still running after %.0f s (past worker.task_timeout_s): stuck; every thread's "
                  "stack follows; exiting with %d for a restart, the task will be redelivered",
                  task_id, seconds, EXIT_STUCK)
        for h in logging.getLogger().handlers:
            h.flush()
        faulthandler.dump_traceback(sys.stderr, all_threads=True)
        sys.stderr.flush()
        os._exit(EXIT_STUCK)

    def _confirm(self, task, outcome, result: bytes = b"", result_type: str = "", duration: float = 0.0,
                 error: common_pb2.Error | None = None) -> bool:
        req = queue_pb2.AckRequest(worker_id=self.worker_id, task_id=task.envelope.task_id,
                                   lease_id=task.lease_id, outcome=outcome, result=result,
                                   result_type=result_type, duration_seconds=duration, error=error)
        name = queue_pb2.TaskOutcome.Name(outcome).removeprefix("TASK_OUTCOME_").lower()
        deadline = time.monotonic() + self.cfg.worker.ack_retry_s
        while True:
            try:
                reply = self.ack.call(req)
                if reply.accepted:
                    self.metrics.tasks.labels(name).inc()
                    if outcome == queue_pb2.TASK_OUTCOME_SUCCEEDED:
                        self.done += 1
                    return True
                log.error("ack of %s refused: %s", task.envelope.task_id, reply.reason)
                return False
            except BusError as exc:
                if time.monotonic() > deadline:
                    log.error("could not confirm %s (%s); it will be redelivered after its lease",
                              task.envelope.task_id, exc)
                    return False
                time.sleep(0.3)
