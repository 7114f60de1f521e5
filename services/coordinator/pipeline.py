"""Survey orchestration: which tasks follow from a finished one (the pipeline DAG).

    ingest ─┬─> split (per frame) ─> segment (per face) ─> merge (per frame) ─┐
            └─> reconstruct (per survey) ─┬─────────────────────────────────────┴─> project ─> cluster ─┐
                                          └─> align (per survey and set of control frames) ─────────────┴─> bim-writer

`follow_up` runs inside the queue's transaction that records a result, so a
crash can never record a result without its follow-up tasks, or the reverse.
Task ids are deterministic (`<stage>:<survey>[:<frame>[:<face>]]`), so
replaying a step enqueues nothing new: duplicates are harmless.
"""
from __future__ import annotations

import dataclasses
import logging
import re
import time

from firebim.v1 import common_pb2, stages_pb2, survey_pb2

from firebim.runtime.queue import DONE, RECORD_SELECT, NewTask, TaskQueue, TaskRecord
from firebim.runtime.store import LocalBlobStore
from firebim.stageparams import SplitSection
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

log = logging.getLogger(__name__)

SURVEY_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
PIPELINE_STAGES = ("ingest", "split", "segment", "merge", "reconstruct", "align", "project", "cluster", "bim-writer")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS surveys (
  survey_id TEXT PRIMARY KEY,
  request BLOB NOT NULL,
  state INTEGER NOT NULL,
  submitted REAL NOT NULL,
  finished REAL,
  failure BLOB,
  outcome BLOB,
  notes TEXT NOT NULL DEFAULT ''
);
CREATE TABLE IF NOT EXISTS expectations (
  survey_id TEXT NOT NULL, name TEXT NOT NULL, n INTEGER NOT NULL,
  PRIMARY KEY (survey_id, name)
);
"""

DEFAULT_SPLIT = dataclasses.asdict(SplitSection())


def _task(stage: str, survey_id: str, msg, *parts) -> NewTask:
    tid = ":".join([stage, survey_id, *[str(p) for p in parts]])
    return NewTask(tid, survey_id, stage, msg.SerializeToString(), msg.DESCRIPTOR.full_name)


def _parse(cls, data: bytes):
    m = cls()
    m.ParseFromString(data)
    return m


class Pipeline:
    def __init__(self, queue: TaskQueue, store: LocalBlobStore, params: dict | None = None):
        self.q = queue
        self.db = queue.db
        self.store = store
        self.params = params or {}
        queue.db.executescript(_SCHEMA)
        queue.on_poison = self._on_poison

    # --- submission and status ---------------------------------------------
    def submit(self, req: survey_pb2.SurveyRequest) -> survey_pb2.SubmitReply:
        def refuse(msg: str, name: str = ""):
            return survey_pb2.SubmitReply(accepted=False, error=common_pb2.Error(
                code=common_pb2.ERROR_CODE_INVALID_INPUT, message=msg, input_name=name or req.survey_id))

        if not SURVEY_ID.match(req.survey_id):
            return refuse(f"survey id {req.survey_id!r} must match {SURVEY_ID.pattern}")
        if not req.images and not req.video.sha256:
            return refuse("survey has neither frames nor a video")
        for ref in [*req.images, req.video, req.ifc]:
            if ref.sha256 and not self.store.has(ref.sha256):
                return refuse(f"artefact {ref.name or ref.sha256} was not uploaded to the store", ref.name)
        opts = req.options
        from firebim.runtime.surveys import option_problems
        problems = option_problems(opts.camera_height_m or None, opts.sample_fps or None)
        if problems:
            return refuse("; ".join(problems))
        ingest = stages_pb2.IngestInput(survey_id=req.survey_id, images=req.images, video=req.video,
                                        sample_fps=opts.sample_fps or 3.0,
                                        min_sharpness=float(self.params.get("min_sharpness", 0.0)),
                                        min_difference=float(self.params.get("min_difference", 0.0)))
        with self.q._tx():
            cur = self.db.execute("INSERT OR IGNORE INTO surveys(survey_id, request, state, submitted)"
                                  " VALUES(?,?,?,?)", (req.survey_id, req.SerializeToString(),
                                                       survey_pb2.SURVEY_STATE_QUEUED, time.time()))
            if cur.rowcount:
                self.q._insert([_task("ingest", req.survey_id, ingest)])
                log.info("survey %s accepted (%d frames%s)", req.survey_id, len(req.images),
                         ", video" if req.video.sha256 else "")
        return survey_pb2.SubmitReply(accepted=True)

    def _request(self, survey_id: str) -> survey_pb2.SurveyRequest:
        row = self.db.execute("SELECT request FROM surveys WHERE survey_id=?", (survey_id,)).fetchone()
        return _parse(survey_pb2.SurveyRequest, row[0])

    def status(self, survey_id: str = "") -> survey_pb2.StatusReply:
        with self.q._lock:
            q = "SELECT survey_id, state, failure, outcome, notes FROM surveys"
            rows = self.db.execute(q + (" WHERE survey_id=?" if survey_id else " ORDER BY submitted"),
                                   (survey_id,) if survey_id else ()).fetchall()
            reply = survey_pb2.StatusReply()
            for sid, state, failure, outcome, notes in rows:
                st = reply.surveys.add(survey_id=sid, state=state)
                if failure:
                    st.failure.ParseFromString(failure)
                if outcome:
                    st.outcome.ParseFromString(outcome)
                st.notes.extend([n for n in notes.split("\n") if n])
                stats = {r[0]: r[1:] for r in self.db.execute(
                    "SELECT stage, COUNT(*), SUM(state='done'), SUM(state='failed'), COALESCE(SUM(duration_seconds),0)"
                    " FROM tasks WHERE survey_id=? GROUP BY stage", (sid,)).fetchall()}
                for stage in PIPELINE_STAGES:
                    n, done, failed, busy = stats.get(stage, (0, 0, 0, 0.0))
                    st.stages.add(stage=stage, tasks_total=n, tasks_done=done or 0,
                                  tasks_failed=failed or 0, busy_seconds=busy or 0.0)
        return reply

    def survey_counts(self) -> dict[str, int]:
        with self.q._lock:
            rows = self.db.execute("SELECT state, COUNT(*) FROM surveys GROUP BY state").fetchall()
        out = {survey_pb2.SurveyState.Name(s).removeprefix("SURVEY_STATE_").lower(): 0
               for s in survey_pb2.SurveyState.values() if s}
        for s, n in rows:
            out[survey_pb2.SurveyState.Name(s).removeprefix("SURVEY_STATE_").lower()] = n
        return out

    # --- state changes (called inside the queue transaction) -----------------
    def _set_state(self, survey_id: str, state: int) -> None:
        self.db.execute("UPDATE surveys SET state=? WHERE survey_id=? AND state NOT IN (?,?)",
                        (state, survey_id, survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED))

    def _note(self, survey_id: str, note: str) -> None:
        self.db.execute("UPDATE surveys SET notes = notes || ? WHERE survey_id=?", (note + "\n", survey_id))

    def _fail(self, survey_id: str, error: common_pb2.Error) -> None:
        """Fail a survey (inside the caller's transaction); nothing for a raw queue task's id (tests, operators)."""
        if self.db.execute("SELECT 1 FROM surveys WHERE survey_id=?", (survey_id,)).fetchone() is None:
            return
        self.db.execute("UPDATE surveys SET state=?, failure=?, finished=? WHERE survey_id=? AND state<>?",
                        (survey_pb2.SURVEY_STATE_FAILED, error.SerializeToString(), time.time(), survey_id,
                         survey_pb2.SURVEY_STATE_FAILED))
        # Drop the survey's queued work: nothing downstream can use it any more.
        self.q.drop_queued(survey_id, "survey failed")
        log.error("survey %s failed: %s (%s)", survey_id, error.message, error.input_name)

    def on_failed(self, rec: TaskRecord, error: common_pb2.Error) -> None:
        with self.q._tx():
            err = common_pb2.Error()
            err.CopyFrom(error)
            err.message = f"stage {rec.stage} failed on {rec.task_id}: {error.message}"
            self._fail(rec.survey_id, err)

    def _on_poison(self, rec: TaskRecord) -> None:
        """The queue gave up on a task (inside its transaction): its survey cannot finish, so it fails now
        with the reason, instead of waiting for its deadline."""
        self._fail(rec.survey_id, common_pb2.Error(code=common_pb2.ERROR_CODE_STAGE_FAILED,
                                                   message=f"stage {rec.stage}: {rec.error}", input_name=rec.task_id))

    def check_deadlines(self) -> None:
        now = time.time_ns()
        with self.q._tx():
            for task_id, survey_id, stage in self.q.overdue(now):
                self.q.fail_task(task_id, "deadline exceeded")
                self._fail(survey_id, common_pb2.Error(code=common_pb2.ERROR_CODE_DEADLINE_EXCEEDED,
                                                       message=f"{stage} task passed its deadline", input_name=task_id))

    def _expect(self, survey_id: str, name: str, n: int) -> None:
        self.db.execute("INSERT OR REPLACE INTO expectations VALUES(?,?,?)", (survey_id, name, n))

    def _expected(self, survey_id: str, name: str) -> int | None:
        row = self.db.execute("SELECT n FROM expectations WHERE survey_id=? AND name=?", (survey_id, name)).fetchone()
        return row[0] if row else None

    def _done(self, survey_id: str, stage: str, prefix: str | None = None) -> list[TaskRecord]:
        q = RECORD_SELECT + " WHERE survey_id=? AND stage=? AND state=?"
        args: tuple = (survey_id, stage, DONE)
        if prefix:
            q += " AND task_id LIKE ?"
            args += (prefix + "%",)
        return [TaskRecord(*r) for r in self.db.execute(q + " ORDER BY seq", args).fetchall()]

    def follow_up(self, rec: TaskRecord) -> list[NewTask]:
        """Tasks that follow from a finished task (inside the ack transaction)."""
        sid = rec.survey_id
        row = self.db.execute("SELECT state FROM surveys WHERE survey_id=?", (sid,)).fetchone()
        if row is None or row[0] == survey_pb2.SURVEY_STATE_FAILED:
            return []  # raw queue task (tests, operators) or a survey that already failed
        handler = getattr(self, "_after_" + rec.stage.replace("-", "_"), None)
        return handler(rec) if handler else []

    def _after_ingest(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        out = _parse(stages_pb2.IngestOutput, rec.result)
        for s in out.skipped:
            self._note(sid, f"skipped {s.name}: {s.reason}")
        for w in out.warnings:
            self._note(sid, f"warning: {w}")
        if len(out.frames) < 2:
            self._fail(sid, common_pb2.Error(code=common_pb2.ERROR_CODE_STAGE_FAILED,
                                             message=f"only {len(out.frames)} usable frame(s); at least 2 needed",
                                             input_name=sid))
            return []
        self._set_state(sid, survey_pb2.SURVEY_STATE_RUNNING)
        req = self._request(sid)
        split = dict(DEFAULT_SPLIT)
        split.update({k: v for k, v in self.params.get("split", {}).items() if k in split})
        if req.options.face_res_px:
            split["face_res_px"] = req.options.face_res_px
        params = stages_pb2.SplitParams(**split)
        self._expect(sid, "frames", len(out.frames))
        tasks = [_task("split", sid, stages_pb2.SplitInput(survey_id=sid, frame=f, params=params), f.index)
                 for f in out.frames]
        tasks.append(_task("reconstruct", sid, stages_pb2.ReconstructInput(
            survey_id=sid, frames=out.frames, camera_height_m=req.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M)))
        return tasks

    def _after_split(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        inp = _parse(stages_pb2.SplitInput, rec.payload)
        out = _parse(stages_pb2.SplitOutput, rec.result)
        self._expect(sid, f"faces:{inp.frame.index}", len(out.faces))
        return [_task("segment", sid, stages_pb2.SegmentInput(survey_id=sid, face=face),
                      inp.frame.index, face.face_index) for face in out.faces]

    def _after_segment(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        frame_index = rec.task_id.split(":")[2]
        expected = self._expected(sid, f"faces:{frame_index}")
        done = self._done(sid, "segment", f"segment:{sid}:{frame_index}:")
        if expected is None or len(done) < expected:
            return []
        split_rec = self.q._get_locked(f"split:{sid}:{frame_index}")
        split_in = _parse(stages_pb2.SplitInput, split_rec.payload)
        maps = sorted((_parse(stages_pb2.FaceLabelMap, r.result) for r in done), key=lambda m: m.face_index)
        return [_task("merge", sid, stages_pb2.MergeInput(survey_id=sid, frame=split_in.frame,
                                                          params=split_in.params, face_label_maps=maps),
                      frame_index)]

    def _localise_input(self, sid: str) -> stages_pb2.LocaliseInput | None:
        frames = self._expected(sid, "frames")
        merges = self._done(sid, "merge")
        recon = self.q._get_locked(f"reconstruct:{sid}")
        if frames is None or len(merges) < frames or recon is None or recon.state != DONE:
            return None
        masks = [self.store.put(r.result, "application/x-protobuf", r.task_id) for r in merges]
        return stages_pb2.LocaliseInput(survey_id=sid, reconstruction=_parse(stages_pb2.Reconstruction, recon.result),
                                        masks=masks)

    def _after_merge(self, rec: TaskRecord) -> list[NewTask]:
        inp = self._localise_input(rec.survey_id)
        return [_task("project", rec.survey_id, inp)] if inp else []

    def _after_reconstruct(self, rec: TaskRecord) -> list[NewTask]:
        # the alignment is decided now, beside segmentation, not at the end of the survey
        return self._align_task(rec.survey_id, rec) + self._after_merge(rec)

    def _align_task(self, sid: str, recon: TaskRecord | None = None) -> list[NewTask]:
        """The next alignment attempt (`align:<survey>:<n>`; a new one for each set of control frames)."""
        recon = recon or self.q._get_locked(f"reconstruct:{sid}")
        if recon is None or recon.state != DONE:
            return []  # not reconstructed yet: the alignment follows the reconstruction
        req = self._request(sid)
        n = (self._expected(sid, "align") or 0) + 1
        self._expect(sid, "align", n)
        r = _parse(stages_pb2.Reconstruction, recon.result)
        return [_task("align", sid, stages_pb2.AlignInput(
            survey_id=sid, ifc=req.ifc, poses=r.poses, point_chunks=r.point_chunks,
            control_frames_csv=req.options.control_frames_csv,
            camera_height_m=req.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M,
            storey=req.options.storey, spaces=req.options.spaces), n)]

    def _alignment(self, sid: str) -> stages_pb2.AlignResult | None:
        """The latest alignment attempt's result, when it is done."""
        n = self._expected(sid, "align")
        rec = self.q._get_locked(f"align:{sid}:{n}") if n else None
        return _parse(stages_pb2.AlignResult, rec.result) if rec is not None and rec.state == DONE else None

    def _after_align(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        if rec.task_id != f"align:{sid}:{self._expected(sid, 'align')}":
            return []  # an older attempt, superseded by newer control frames
        res = _parse(stages_pb2.AlignResult, rec.result)
        if not res.accepted:
            err = common_pb2.Error(code=common_pb2.ERROR_CODE_INVALID_INPUT, input_name=sid,
                                   message=f"{res.method} alignment refused: {res.reason}")
            self.db.execute("UPDATE surveys SET state=?, failure=? WHERE survey_id=? AND state NOT IN (?,?)",
                            (survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES, err.SerializeToString(), sid,
                             survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED))
            self._note(sid, f"needs control frames: {err.message}")
            log.warning("survey %s needs control frames: %s", sid, err.message)
            return []
        return self._bim_writer_task(sid)

    def _after_project(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        inp = _parse(stages_pb2.LocaliseInput, rec.payload)
        inp.reconstruction.CopyFrom(_parse(stages_pb2.Reconstruction, rec.result))
        return [_task("cluster", sid, inp)]

    def _after_cluster(self, rec: TaskRecord) -> list[NewTask]:
        return self._bim_writer_task(rec.survey_id, rec)

    def _bim_writer_task(self, sid: str, cluster: TaskRecord | None = None) -> list[NewTask]:
        """The deliverables, once the assets are located (cluster) and the alignment is accepted."""
        cluster = cluster or self.q._get_locked(f"cluster:{sid}")
        alignment = self._alignment(sid)
        if cluster is None or cluster.state != DONE or alignment is None or not alignment.accepted:
            return []
        req = self._request(sid)
        inv = _parse(stages_pb2.AssetInventory, cluster.result)
        loc = _parse(stages_pb2.LocaliseInput, cluster.payload)
        ingest = _parse(stages_pb2.IngestOutput, self.q._get_locked(f"ingest:{sid}").result)
        models = {}
        for r in self._done(sid, "segment"):
            m = _parse(stages_pb2.FaceLabelMap, r.result).model
            if m.sha256:
                models.setdefault(m.sha256, m)
        if len(models) > 1:
            self._note(sid, f"faces were labelled by {len(models)} different models: "
                            f"{', '.join(m.name + ' ' + m.sha256[:12] for m in models.values())}")
        self._set_state(sid, survey_pb2.SURVEY_STATE_RUNNING)
        return [_task("bim-writer", sid, stages_pb2.BimInput(models=list(models.values()),
            survey_id=sid, ifc=req.ifc, inventory=inv, poses=loc.reconstruction.poses,
            control_frames_csv=req.options.control_frames_csv,
            camera_height_m=req.options.camera_height_m or DEFAULT_CAMERA_HEIGHT_M,
            point_chunks=loc.reconstruction.point_chunks, frames=ingest.frames, alignment=alignment))]

    def add_control(self, req: survey_pb2.AddControlRequest) -> survey_pb2.SubmitReply:
        """Control frames for a survey whose alignment was refused (or that has not aligned yet): stored in
        its request, and a new alignment attempt queued; nothing else is redone."""
        def refuse(msg: str):
            return survey_pb2.SubmitReply(accepted=False, error=common_pb2.Error(
                code=common_pb2.ERROR_CODE_INVALID_INPUT, message=msg, input_name=req.survey_id))
        rows = [r for r in req.control_frames_csv.decode("utf-8", "replace").splitlines() if r.strip()]
        spaces = [p.strip() for p in req.spaces if p.strip()]
        hints = bool(req.storey or spaces)
        if not hints and len(rows) < 3:
            return refuse(f"control frames: need at least 3 rows frame,x_m,y_m[,z_m], got {len(rows)}")
        if hints and rows and len(rows) < 3:
            return refuse(f"control frames: need at least 3 rows frame,x_m,y_m[,z_m], got {len(rows)} "
                          f"(or none, to align automatically on the storey or spaces given)")
        with self.q._tx():
            row = self.db.execute("SELECT state, request FROM surveys WHERE survey_id=?", (req.survey_id,)).fetchone()
            if row is None:
                return refuse(f"no survey {req.survey_id!r}")
            state = row[0]
            if state in (survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED):
                ended = survey_pb2.SurveyState.Name(state).removeprefix("SURVEY_STATE_").lower()
                return refuse(f"survey {req.survey_id} has {ended}; submit it again with --control-frames")
            alignment = self._alignment(req.survey_id)
            if alignment is not None and alignment.accepted:
                return refuse(f"survey {req.survey_id} is aligned already ({alignment.method})")
            sreq = _parse(survey_pb2.SurveyRequest, row[1])
            if rows:
                sreq.options.control_frames_csv = req.control_frames_csv
            if req.storey:
                sreq.options.storey = req.storey
            if spaces:
                del sreq.options.spaces[:]
                sreq.options.spaces.extend(spaces)
            self.db.execute("UPDATE surveys SET request=?, failure=NULL WHERE survey_id=?",
                            (sreq.SerializeToString(), req.survey_id))
            if state == survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES:
                self.db.execute("UPDATE surveys SET state=? WHERE survey_id=?",
                                (survey_pb2.SURVEY_STATE_RUNNING, req.survey_id))
            given = ([f"control frames ({len(rows)} rows)"] if rows else []) + (
                [f"storey {req.storey!r}"] if req.storey else []) + (
                [f"spaces {', '.join(spaces)}"] if spaces else [])
            self._note(req.survey_id, f"{' and '.join(given)} given; aligning again")
            self.q._insert(self._align_task(req.survey_id))
        return survey_pb2.SubmitReply(accepted=True)

    def _after_bim_writer(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        res = _parse(stages_pb2.BimResult, rec.result)
        submitted = self.db.execute("SELECT submitted FROM surveys WHERE survey_id=?", (sid,)).fetchone()[0]
        outcome = survey_pb2.SurveyOutcome(enriched_ifc=res.enriched_ifc, inventory_json=res.inventory_json,
                                           report_html=res.report_html, changes_json=res.changes_json,
                                           assets=res.assets_written,
                                           wall_seconds=time.time() - submitted)
        self.db.execute("UPDATE surveys SET state=?, outcome=?, finished=? WHERE survey_id=?",
                        (survey_pb2.SURVEY_STATE_SUCCEEDED, outcome.SerializeToString(), time.time(), sid))
        log.info("survey %s succeeded: %d assets", sid, res.assets_written)
        return []
