"""Coordinator service: holds the durable queue, the blob store and survey state.

Why the queue lives here and not in each producing stage: a survey fans out
(1 frame -> 18 faces) and back in (18 face maps -> 1 mask; all masks + the
reconstruction -> projection). Deciding "all inputs are in, enqueue the next
step" must happen atomically with recording the result that completed the set,
or a crash between the two loses or duplicates work. With one SQLite file the
ack, the result and the follow-up tasks commit in one transaction; stages stay
stateless and scale freely. The coordinator is a single process; its restart
loses nothing (tests (d)), and workers simply retry while it is away.
"""
from __future__ import annotations

import logging
import os
import threading
import time

from prometheus_client import Gauge

from firebim.v1 import common_pb2, queue_pb2, survey_pb2

from firebim.runtime import keys
from firebim.runtime.bus import LivelinessWatch, Server
from firebim.runtime.config import ServiceConfig
from firebim.runtime.metrics import ServiceMetrics, prefix
from firebim.runtime.queue import DONE, FAILED, LEASED, QUEUED, NewTask, TaskQueue
from firebim.runtime.sqldb import redact
from firebim.runtime.store import BlobNotFound, LocalBlobStore

from .pipeline import Pipeline

log = logging.getLogger(__name__)


class CoordinatorMetrics(ServiceMetrics):
    def __init__(self):
        super().__init__("coordinator")
        p, r = prefix("coordinator"), self.registry
        self.depth = Gauge(f"{p}_queue_depth_tasks", "Queued tasks per stage", ["stage"], registry=r)
        self.in_flight = Gauge(f"{p}_in_flight_tasks", "Leased tasks per stage", ["stage"], registry=r)
        self.finished = Gauge(f"{p}_finished_tasks", "Finished tasks per stage and outcome",
                              ["stage", "outcome"], registry=r)
        self.redeliveries = Gauge(f"{p}_redeliveries_total", "Tasks redelivered, by reason",
                                  ["reason"], registry=r)
        self.duplicates = Gauge(f"{p}_duplicate_acks_total", "Acks of tasks already finished", registry=r)
        self.workers = Gauge(f"{p}_workers", "Workers alive per stage", ["stage"], registry=r)
        self.surveys = Gauge(f"{p}_surveys", "Surveys by state", ["state"], registry=r)


class Coordinator:
    def __init__(self, cfg: ServiceConfig, session, metrics: CoordinatorMetrics | None = None):
        self.cfg = cfg
        self.session = session
        self.metrics = metrics or CoordinatorMetrics()
        where = cfg.queue.url or cfg.queue.db_path
        if not cfg.queue.url:
            os.makedirs(os.path.dirname(os.path.abspath(cfg.queue.db_path)), exist_ok=True)
        self.queue = TaskQueue(where, cfg.queue.lease_s, cfg.queue.max_attempts, cfg.queue.max_releases)
        self._metrics_at = float("-inf")
        self.store = LocalBlobStore(cfg.store.root)
        self.pipeline = Pipeline(self.queue, self.store, cfg.stage)
        self.alive: dict[str, str] = {}
        self._alive_lock = threading.Lock()
        self.started = time.monotonic()
        self._reclaimed_after_start = False
        mb = cfg.bus.max_payload_bytes
        m = self.metrics
        self.servers = [
            Server(session, keys.QUEUE_PULL_ALL, queue_pb2.PullRequest, self._pull, m, mb, "pull"),
            Server(session, keys.QUEUE_ACK_ALL, queue_pb2.AckRequest, self._ack, m, mb, "ack"),
            Server(session, keys.QUEUE_RENEW_ALL, queue_pb2.LeaseRenewal, self._renew, m, mb, "renew"),
            Server(session, keys.QUEUE_ENQUEUE_ALL, queue_pb2.Task, self._enqueue, m, mb, "enqueue"),
            Server(session, keys.QUEUE_RESULT_ALL, None, self._result, m, mb, "result"),
            Server(session, keys.BLOB_GET_ALL, None, self._blob_get, m, mb, "blob-get"),
            Server(session, keys.BLOB_PUT, None, self._blob_put, m, mb, "blob-put"),
            Server(session, keys.SURVEY_SUBMIT, survey_pb2.SurveyRequest, self._submit, m, mb, "submit"),
            Server(session, keys.SURVEY_STATUS, survey_pb2.StatusRequest, self._status, m, mb, "status"),
            Server(session, keys.SURVEY_ADD_CONTROL, survey_pb2.AddControlRequest,
                   lambda key, req: self.pipeline.add_control(req), m, mb, "add-control"),
        ]
        self.liveliness = LivelinessWatch(session, keys.WORKERS_ALL)
        self._threads = [threading.Thread(target=self._watch_workers, daemon=True, name="liveliness")]
        for t in self._threads:
            t.start()

    # --- queue endpoints -------------------------------------------------
    def _pull(self, key, req: queue_pb2.PullRequest):
        stage = keys.tail(key)
        if req.stage and req.stage != stage:
            raise ValueError(f"pull on {key} for stage {req.stage!r}")
        with self._alive_lock:
            self.alive.setdefault(req.worker_id, stage)
        n = max(1, min(req.max_tasks or 1, 64))
        leased = self.queue.lease(stage, req.worker_id, n)
        reply = queue_pb2.PullReply()
        for t in leased:
            reply.tasks.add(envelope=common_pb2.TaskEnvelope(
                survey_id=t.survey_id, task_id=t.task_id, stage=t.stage, attempt=t.attempt,
                deadline_unix_nano=t.deadline_unix_nano, created_unix_nano=t.created_unix_nano),
                lease_id=t.lease_id, lease_seconds=t.lease_s, payload=t.payload, payload_type=t.payload_type)
        return reply

    def _own_stage(self, key, task_id: str, what: str) -> None:
        """A worker confirms or renews only its own stage's tasks (the router's access rules let a stage's
        identity reach only its own stage's keys; this holds the key to the task)."""
        stage = self.queue.stage_of(task_id)   # not the whole record: its payload and result may be megabytes
        if stage is not None and stage != keys.tail(key):
            raise ValueError(f"{what} on {key} of {task_id}, a {stage} task: refused")

    def _ack(self, key, req: queue_pb2.AckRequest):
        self._own_stage(key, req.task_id, "ack")
        if req.outcome == queue_pb2.TASK_OUTCOME_SUCCEEDED:
            res = self.queue.complete(req.task_id, req.lease_id, req.result, req.result_type,
                                      req.duration_seconds, follow_up=self.pipeline.follow_up)
        elif req.outcome == queue_pb2.TASK_OUTCOME_FAILED:
            reason = req.error.message or "failed"
            res = self.queue.fail(req.task_id, req.lease_id, reason, req.duration_seconds)
            if res.first and res.record is not None:
                self.pipeline.on_failed(res.record, req.error)
        elif req.outcome == queue_pb2.TASK_OUTCOME_RELEASED:
            res = self.queue.release(req.task_id, req.lease_id)
        else:
            raise ValueError(f"ack of {req.task_id} without outcome")
        return queue_pb2.AckReply(accepted=res.accepted, duplicate=res.duplicate, reason=res.reason)

    def _renew(self, key, req: queue_pb2.LeaseRenewal):
        self._own_stage(key, req.task_id, "renewal")
        ok = self.queue.renew(req.task_id, req.lease_id)
        return queue_pb2.AckReply(accepted=ok, reason="" if ok else "lease no longer held")

    def _enqueue(self, key, task: queue_pb2.Task):
        stage = keys.tail(key)
        env = task.envelope
        if not env.task_id:
            raise ValueError("task without task_id")
        keys.queue_result(env.task_id)  # validates the id as a key segment
        added = self.queue.enqueue([NewTask(env.task_id, env.survey_id or "-", stage, task.payload,
                                            task.payload_type, env.deadline_unix_nano)])
        return queue_pb2.AckReply(accepted=True, duplicate=added == 0)

    def _result(self, key, _payload: bytes):
        rec = self.queue.get(keys.tail(key))
        if rec is None or rec.state not in (DONE, FAILED):
            return None
        return queue_pb2.AckRequest(task_id=rec.task_id, worker_id=rec.worker_id or "",
                                    outcome=queue_pb2.TASK_OUTCOME_SUCCEEDED if rec.state == DONE
                                    else queue_pb2.TASK_OUTCOME_FAILED,
                                    result=rec.result or b"", result_type=rec.result_type or "",
                                    error=common_pb2.Error(message=rec.error or ""),
                                    duration_seconds=rec.duration_seconds or 0.0)

    # --- store endpoints -------------------------------------------------
    def _blob_get(self, key, _payload: bytes):
        try:
            return self.store.get(keys.tail(key))
        except BlobNotFound:
            return None

    def _blob_put(self, key, payload: bytes):
        ref = self.store.put(payload)
        return survey_pb2.BlobPutReply(ref=ref)

    # --- surveys ---------------------------------------------------------
    def _submit(self, key, req: survey_pb2.SurveyRequest):
        return self.pipeline.submit(req)

    def _status(self, key, req: survey_pb2.StatusRequest):
        return self.pipeline.status(req.survey_id)

    # --- liveness and leases --------------------------------------------
    def _watch_workers(self) -> None:
        while True:
            try:
                key, alive = self.liveliness.recv()
            except Exception:
                return
            stage, worker = keys.parse_worker_token(key)
            if alive:
                with self._alive_lock:
                    self.alive[worker] = stage
            else:
                with self._alive_lock:
                    self.alive.pop(worker, None)
                ids = self.queue.release_worker(worker)
                if ids:
                    log.warning("worker %s gone: %d task(s) back in the queue", worker, len(ids))

    def sweep(self) -> None:
        expired = self.queue.expire()
        if expired:
            log.warning("%d lease(s) expired: redelivering %s", len(expired), ", ".join(expired[:5]))
        if not self._reclaimed_after_start and time.monotonic() - self.started > self.cfg.queue.liveliness_grace_s:
            # Leases held by workers that died while we were down: nobody will renew them.
            self._reclaimed_after_start = True
            with self._alive_lock:
                alive = set(self.alive)
            ids = self.queue.release_workers_not_in(alive)
            if ids:
                log.warning("after restart: %d task(s) of vanished workers back in the queue", len(ids))
        self.pipeline.check_deadlines()
        if time.monotonic() - self._metrics_at >= self.cfg.queue.metrics_interval_s:
            self._metrics_at = time.monotonic()
            self._update_metrics()

    def _update_metrics(self) -> None:
        m = self.metrics
        stages = set(keys.STAGES)
        depth = self.queue.depth()
        stages |= {s for s, _ in depth}
        for s in stages:
            m.depth.labels(s).set(depth.get((s, QUEUED), 0))
            m.in_flight.labels(s).set(depth.get((s, LEASED), 0))
            m.finished.labels(s, "succeeded").set(depth.get((s, DONE), 0))
            m.finished.labels(s, "failed").set(depth.get((s, FAILED), 0))
        for reason in ("lease_expired", "worker_lost"):
            m.redeliveries.labels(reason).set(self.queue.counter(f"redelivered_{reason}"))
        m.redeliveries.labels("released").set(self.queue.counter("released"))
        m.duplicates.set(self.queue.counter("duplicate_acks"))
        with self._alive_lock:
            per: dict = {}
            for stage in self.alive.values():
                per[stage] = per.get(stage, 0) + 1
        for s in stages:
            m.workers.labels(s).set(per.get(s, 0))
        for state, n in self.pipeline.survey_counts().items():
            m.surveys.labels(state).set(n)

    def run(self, stop: threading.Event) -> None:
        log.info("coordinator ready (queue %s, store %s)", redact(self.cfg.queue.url) or self.cfg.queue.db_path,
                 self.cfg.store.root)
        while not stop.is_set():
            try:
                self.sweep()
            except Exception:
                log.exception("sweep failed")
            stop.wait(self.cfg.queue.sweep_interval_s)

    def close(self) -> None:
        for s in self.servers:
            s.close()
        self.queue.close()
