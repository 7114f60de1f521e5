"""The portfolio service: inbox intake -> surveys on the stack -> history, model versions, schedules.

    firebim serve portfolio [--set portfolio.db=postgresql://...] [--set portfolio.inbox=DIR]

Each tick: scan the inbox (intake.py), submit what is ready, poll the surveys in flight, record the
finished ones, export metrics. A building has at most one survey in flight: each survey re-enriches
the model its predecessor produced, so the change list is always against the previous survey and the
building's current model always shows the latest one. Different buildings run at once and share the
workers: the coordinator leases round-robin across surveys, so a large building does not starve a
small one.

Restart-safe: a survey recorded as submitted but unknown to the coordinator (crash between the two,
or a coordinator that lost its state) is submitted again under the same id, which the coordinator
treats as a no-op when it already has it.
"""
from __future__ import annotations

import json
import logging
import pathlib
import tempfile
import threading
import time

from prometheus_client import Counter, Gauge

from firebim.v1 import survey_pb2

from firebim.runtime.bus import BusError
from firebim.runtime.config import ServiceConfig
from firebim.runtime.metrics import ServiceMetrics, prefix
from firebim.runtime.surveys import SurveyError, fetch_outcome, status, submit

from firebim.runtime.sqldb import redact
from .history import change_list
from .intake import Intake
from .store import PENDING, S_SUBMITTED, PortfolioStore

log = logging.getLogger(__name__)


class PortfolioMetrics(ServiceMetrics):
    def __init__(self):
        super().__init__("portfolio")
        p, r = prefix("portfolio"), self.registry
        self.buildings = Gauge(f"{p}_buildings", "Buildings in the portfolio", registry=r)
        self.by_status = Gauge(f"{p}_buildings_by_schedule", "Buildings by schedule status (ok, due, overdue)",
                               ["status"], registry=r)
        self.due = Gauge(f"{p}_survey_due_timestamp_seconds", "When each building's next survey is due",
                         ["building"], registry=r)
        self.overdue_days = Gauge(f"{p}_overdue_days", "Days past each building's due date (0 when not overdue)",
                                  ["building"], registry=r)
        self.surveys = Gauge(f"{p}_surveys", "Surveys by state", ["state"], registry=r)
        self.uploads = Counter(f"{p}_uploads_total", "Uploads taken from the inbox, by outcome", ["outcome"],
                               registry=r)


def survey_id_for(building_id: str, sha: str) -> str:
    return f"{building_id}-{sha[:12]}"


class Portfolio:
    def __init__(self, cfg: ServiceConfig, session, store: PortfolioStore | None = None,
                 metrics: PortfolioMetrics | None = None):
        pc = cfg.portfolio
        self.cfg = pc
        self.session = session
        self.store = store or PortfolioStore(pc.db)
        self.metrics = metrics or PortfolioMetrics()
        self.intake = Intake(self.store, pc.inbox, pc.settle_s, pc.min_frames)
        self.results = pathlib.Path(pc.results)
        self.client_cache = self.results.parent / "client-cache"

    # --- one pass -------------------------------------------------------------------
    def tick(self) -> None:
        res = self.intake.scan()
        self.metrics.uploads.labels("accepted").inc(len(res.accepted))
        self.metrics.uploads.labels("rejected").inc(len(res.rejected))
        self.metrics.uploads.labels("duplicate").inc(len(res.duplicates))
        self._start_ready()
        self._poll()
        self._update_metrics()

    def _start_ready(self) -> None:
        busy = {s.building_id for s in self.store.surveys(state=S_SUBMITTED)}
        for b in self.store.buildings():
            if b.building_id in busy:
                continue
            pending = self.store.uploads(b.building_id, PENDING)
            if not pending:
                continue
            up = pending[0]
            sid = survey_id_for(b.building_id, up["content_sha256"])
            version = self.store.latest_version(b.building_id)
            self.store.start_survey(sid, b.building_id, up["content_sha256"], up["name"], version)
            log.info("survey %s: %s/%s on model v%d", sid, b.building_id, up["name"], version)
            self._submit(self.store.survey(sid), up)

    def _submit(self, s, up: dict | None = None) -> None:
        up = up or self.store.upload(s.building_id, s.content_sha256)
        try:
            u = self.intake.load(up)
        except Exception as exc:
            self.store.fail_survey(s.survey_id, f"upload {up['name']}: {exc}")
            return
        v, name, data = self.store.model_version(s.building_id, s.model_version_in)
        with tempfile.TemporaryDirectory() as tmp:
            ifc = pathlib.Path(tmp) / name
            ifc.write_bytes(data)
            try:
                submit(self.session, frames=u.frames_dir, video=u.video, ifc=ifc, survey_id=s.survey_id,
                       camera_height_m=u.camera_height_m, control_frames=u.control_frames,
                       sample_fps=u.sample_fps, face_res_px=u.face_res_px, building_id=s.building_id,
                       storey=u.storey, spaces=u.spaces,
                       cache_root=self.client_cache)
            except BusError as exc:
                log.warning("survey %s: coordinator not reachable (%s); retrying next tick", s.survey_id, exc)
            except SurveyError as exc:
                self.store.fail_survey(s.survey_id, str(exc))

    def _poll(self) -> None:
        for s in self.store.surveys(state=S_SUBMITTED):
            try:
                reply = status(self.session, s.survey_id)
            except BusError as exc:
                log.warning("coordinator not answering (%s)", exc)
                return
            if not reply.surveys:
                log.warning("survey %s unknown to the coordinator: submitting it again", s.survey_id)
                self._submit(s)
                continue
            st = reply.surveys[0]
            seconds = {g.stage: round(g.busy_seconds, 3) for g in st.stages}
            if st.state == survey_pb2.SURVEY_STATE_SUCCEEDED:
                self._finish(s, st, seconds)
            elif st.state == survey_pb2.SURVEY_STATE_FAILED:
                why = f"{st.failure.message} (input: {st.failure.input_name})" if st.failure.input_name \
                    else st.failure.message
                self.store.fail_survey(s.survey_id, why or "failed", seconds)
                log.warning("survey %s failed: %s", s.survey_id, why)
            elif s.submitted and time.time() - s.submitted > self.cfg.survey_timeout_h * 3600:
                self.store.fail_survey(s.survey_id, f"still running after {self.cfg.survey_timeout_h} h", seconds)

    def _finish(self, s, st, seconds: dict) -> None:
        out = self.results / s.survey_id
        fetch_outcome(self.session, st.outcome, out, self.client_cache)
        inventory = json.loads((out / "inventory.json").read_text())["assets"]
        writer_changes = json.loads((out / "changes.json").read_text())["changes"] \
            if (out / "changes.json").exists() else []
        prev = self.store.last_success(s.building_id)
        changes = change_list(writer_changes) | {"previous_survey": prev.survey_id if prev else None}
        seconds["wall"] = round(st.outcome.wall_seconds, 3)
        version = self.store.finish_survey(s.survey_id, inventory, changes, seconds,
                                           (out / "enriched.ifc").read_bytes(), list(st.notes))
        log.info("survey %s succeeded: %d assets, model v%d, %d added, %d removed, %d moved, %d reclassified",
                 s.survey_id, len(inventory), version, len(changes["added"]), len(changes["removed"]),
                 len(changes["moved"]), len(changes["reclassified"]))

    def _update_metrics(self) -> None:
        m = self.metrics
        sched = self.store.schedule()
        m.buildings.set(len(sched))
        for k in ("ok", "due", "overdue"):
            m.by_status.labels(k).set(sum(1 for r in sched if r["status"] == k))
        for r in sched:
            m.due.labels(r["building_id"]).set(r["due"])
            m.overdue_days.labels(r["building_id"]).set(r["overdue_days"])
        counts: dict = {}
        for s in self.store.surveys():
            counts[s.state] = counts.get(s.state, 0) + 1
        for k in ("submitted", "succeeded", "failed"):
            m.surveys.labels(k).set(counts.get(k, 0))

    def run(self, stop: threading.Event) -> None:
        log.info("portfolio ready (db %s, inbox %s)", redact(self.store.db.url), self.cfg.inbox)
        while not stop.is_set():
            try:
                self.tick()
            except Exception:
                log.exception("portfolio tick failed")
            stop.wait(self.cfg.poll_s)

    def close(self) -> None:
        self.store.close()
