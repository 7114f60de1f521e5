"""Survey orchestration: which tasks follow from a finished one (the pipeline DAG).

    ingest ─┬─> split (per frame) ─> segment (per face) ─> merge (per frame) ──────────────┐
            └─> reconstruct: features (per frame) ─> matches (per frame) ─> mapping ─┬─────┴─> project ─> cluster ─┐
                                              align (per survey and set of control frames) <─┘                 │
                                                │                                                               │
                                                └────────────────────────────────────────────────────> bim-writer <┘

The DAG is data (`DAG`, at the end): each node names the stages it follows, how many tasks it makes and
what they wait for, and the method that gathers its records and calls the stage's own builder
(`firebim.<stage>.inputs`: pure functions from upstream messages to the stage's input, beside its adapter).
`ON_DONE` says what a finished stage means for its survey first (ingest's checks, a refused alignment, the
finished survey). `follow_up` runs inside the queue's transaction that records a result, so a
crash can never record a result without its follow-up tasks, or the reverse.
Task ids are deterministic (`<stage>:<survey>[:<frame>[:<face>]]`), so
replaying a step enqueues nothing new: duplicates are harmless.
"""
from __future__ import annotations

import dataclasses
import logging
import re
import time
from collections.abc import Callable

from firebim.v1 import common_pb2, stages_pb2, survey_pb2

from firebim.align import inputs as align_inputs
from firebim.bim_writer import inputs as bim_writer_inputs
from firebim.cluster import inputs as cluster_inputs
from firebim.merge import inputs as merge_inputs
from firebim.project import inputs as project_inputs
from firebim.reconstruct import inputs as reconstruct_inputs
from firebim.runtime import keys
from firebim.runtime.queue import DONE, NewTask, TaskQueue, TaskRecord
from firebim.segment import inputs as segment_inputs
from firebim.runtime.store import LocalBlobStore
from firebim.split import inputs as split_inputs
from firebim.stageparams import SplitSection

log = logging.getLogger(__name__)

SURVEY_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")
PIPELINE_STAGES = keys.STAGES   # in order; defined once (runtime.keys, which the bus and the ACLs use too)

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


def _sfm_parts(records: list[TaskRecord]) -> list[stages_pb2.SfmPart]:
    """The SfM parts the reconstruct part tasks `records` made."""
    return [p for r in records for p in _parse(stages_pb2.Reconstruction, r.result).parts]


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
        queue.db.script(_SCHEMA)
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
        with self.q.transaction():
            cur = self.db.execute("INSERT INTO surveys(survey_id, request, state, submitted)"
                                  " VALUES(?,?,?,?) ON CONFLICT DO NOTHING", (req.survey_id, req.SerializeToString(),
                                                       survey_pb2.SURVEY_STATE_QUEUED, time.time()))
            if cur.rowcount:
                self.q.insert([_task("ingest", req.survey_id, ingest)])
                log.info("survey %s accepted (%d frames%s)", req.survey_id, len(req.images),
                         ", video" if req.video.sha256 else "")
        return survey_pb2.SubmitReply(accepted=True)

    def _request(self, survey_id: str) -> survey_pb2.SurveyRequest:
        row = self.db.execute("SELECT request FROM surveys WHERE survey_id=?", (survey_id,)).fetchone()
        return _parse(survey_pb2.SurveyRequest, row[0])

    def status(self, survey_id: str = "") -> survey_pb2.StatusReply:
        with self.q.reading():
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
                    "SELECT stage, COUNT(*), SUM(CASE WHEN state='done' THEN 1 ELSE 0 END),"
                    " SUM(CASE WHEN state='failed' THEN 1 ELSE 0 END), COALESCE(SUM(duration_seconds),0)"
                    " FROM tasks WHERE survey_id=? GROUP BY stage", (sid,)).fetchall()}
                for stage in PIPELINE_STAGES:
                    n, done, failed, busy = stats.get(stage, (0, 0, 0, 0.0))
                    st.stages.add(stage=stage, tasks_total=n, tasks_done=done or 0,
                                  tasks_failed=failed or 0, busy_seconds=busy or 0.0)
        return reply

    def survey_counts(self) -> dict[str, int]:
        with self.q.reading():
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
        self.db.lock_survey(survey_id)
        if self.db.execute("SELECT 1 FROM surveys WHERE survey_id=?", (survey_id,)).fetchone() is None:
            return
        self.db.execute("UPDATE surveys SET state=?, failure=?, finished=? WHERE survey_id=? AND state<>?",
                        (survey_pb2.SURVEY_STATE_FAILED, error.SerializeToString(), time.time(), survey_id,
                         survey_pb2.SURVEY_STATE_FAILED))
        # Drop the survey's queued work: nothing downstream can use it any more.
        self.q.drop_queued(survey_id, "survey failed")
        log.error("survey %s failed: %s (%s)", survey_id, error.message, error.input_name)

    def on_failed(self, rec: TaskRecord, error: common_pb2.Error) -> None:
        with self.q.transaction():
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
        with self.q.transaction():
            for task_id, survey_id, stage in self.q.overdue(now):
                self.q.fail_task(task_id, "deadline exceeded")
                self._fail(survey_id, common_pb2.Error(code=common_pb2.ERROR_CODE_DEADLINE_EXCEEDED,
                                                       message=f"{stage} task passed its deadline", input_name=task_id))

    def _expect(self, survey_id: str, name: str, n: int) -> None:
        self.db.execute("INSERT INTO expectations VALUES(?,?,?) ON CONFLICT(survey_id, name) DO UPDATE"
                        " SET n=excluded.n", (survey_id, name, n))

    def _expected(self, survey_id: str, name: str) -> int | None:
        row = self.db.execute("SELECT n FROM expectations WHERE survey_id=? AND name=?", (survey_id, name)).fetchone()
        return row[0] if row else None

    def follow_up(self, rec: TaskRecord) -> list[NewTask]:
        """Tasks that follow from a finished task (inside the ack transaction): its stage's hook, then every
        node of the DAG that waits on this stage and whose input is now complete."""
        sid = rec.survey_id
        # (TaskQueue.complete holds the survey's lock while this runs: a fan-in sees every other ack of it)
        row = self.db.execute("SELECT state FROM surveys WHERE survey_id=?", (sid,)).fetchone()
        if row is None or row[0] == survey_pb2.SURVEY_STATE_FAILED:
            return []  # raw queue task (tests, operators) or a survey that already failed
        hook = ON_DONE.get(rec.stage)
        if hook is not None and not hook(self, rec):
            return []
        return [t for node in DAG if rec.stage in node.after for t in node.make(self, rec)]

    # --- what a finished stage means for its survey (ON_DONE) -----------------
    def _ingested(self, rec: TaskRecord) -> bool:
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
            return False
        self._set_state(sid, survey_pb2.SURVEY_STATE_RUNNING)
        self._expect(sid, "frames", len(out.frames))
        return True

    def _aligned(self, rec: TaskRecord) -> bool:
        """A refused alignment is a result: the survey keeps its work and waits for control frames."""
        sid = rec.survey_id
        if rec.task_id != f"align:{sid}:{self._expected(sid, 'align')}":
            return False  # an older attempt, superseded by newer control frames
        res = _parse(stages_pb2.AlignResult, rec.result)
        if res.accepted:
            return True
        err = common_pb2.Error(code=common_pb2.ERROR_CODE_INVALID_INPUT, input_name=sid,
                               message=f"{res.method} alignment refused: {res.reason}")
        self.db.execute("UPDATE surveys SET state=?, failure=? WHERE survey_id=? AND state NOT IN (?,?)",
                        (survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES, err.SerializeToString(), sid,
                         survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED))
        self._note(sid, f"needs control frames: {err.message}")
        log.warning("survey %s needs control frames: %s", sid, err.message)
        return False

    def _written(self, rec: TaskRecord) -> bool:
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
        return False

    # --- each node's tasks: its records gathered, its stage's builder called (DAG) ---------------------------
    def _split_tasks(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        split = dict(DEFAULT_SPLIT)
        split.update({k: v for k, v in self.params.get("split", {}).items() if k in split})
        face_res = self._request(sid).options.face_res_px
        if face_res:
            split["face_res_px"] = face_res
        ingest = _parse(stages_pb2.IngestOutput, rec.result)
        return [_task("split", sid, m, m.frame.index)
                for m in split_inputs.inputs(sid, ingest, stages_pb2.SplitParams(**split))]

    def _sfm_setting(self, key: str, default):
        return self.params.get("reconstruct", {}).get(key, default)

    def _reconstruct_task(self, rec: TaskRecord) -> list[NewTask]:
        """The survey's reconstruction in one task, or (per_frame_tasks) its features, a task per few frames
        (`reconstruct:<survey>:features:<index of the first frame>`)."""
        sid = rec.survey_id
        ingest = _parse(stages_pb2.IngestOutput, rec.result)
        if not self._sfm_setting("per_frame_tasks", reconstruct_inputs.PER_FRAME_TASKS):
            return [_task("reconstruct", sid, reconstruct_inputs.input(self._request(sid), ingest))]
        per_part = int(self._sfm_setting("frames_per_part", reconstruct_inputs.FRAMES_PER_PART))
        tasks = reconstruct_inputs.feature_inputs(self._request(sid), ingest, per_part)
        self._expect(sid, "sfm-features", len(tasks))
        return [_task("reconstruct", sid, m, "features", m.frames[0].index) for m in tasks]

    def _reconstruct_parts(self, rec: TaskRecord) -> list[NewTask]:
        """Fan-in, each time once every task of a kind is done: after the features tasks, the matches of a few frames
        each with their partners (`reconstruct:<survey>:matches:<index of the first frame>`); after those, the
        mapping (`reconstruct:<survey>`), or where the revisit pass is shared out (`reconstruct_inputs.
        revisits_as_tasks`) first the survey's first mapping (`reconstruct:<survey>:mapping:0`), then the matches
        of the revisit pairs it chose (`reconstruct:<survey>:revisits:<k>`), then the mapping that closes the loop
        with them."""
        sid = rec.survey_id
        kind = rec.task_id.split(":")[2] if rec.task_id.count(":") >= 3 else ""
        if kind not in ("features", "matches", "mapping", "revisits"):
            return []   # the mapping itself: align and project follow it
        done = []
        if kind in ("matches", "revisits"):
            done = self.q.done_tasks(sid, "reconstruct", f"reconstruct:{sid}:{kind}:")
            if len(done) < (self._expected(sid, f"sfm-{kind}") or 0):
                return []
        features = self.q.done_tasks(sid, "reconstruct", f"reconstruct:{sid}:features:")
        if len(features) < (self._expected(sid, "sfm-features") or 0):
            return []
        feature_parts = _sfm_parts(features)
        req = self._request(sid)
        ingest = _parse(stages_pb2.IngestOutput, self.q.record(f"ingest:{sid}").result)
        if kind == "features":
            match_inputs = reconstruct_inputs.match_inputs(
                req, ingest, feature_parts, int(self._sfm_setting("overlap", reconstruct_inputs.DEFAULT_OVERLAP)),
                int(self._sfm_setting("match_frames_per_part", reconstruct_inputs.MATCH_FRAMES_PER_PART)))
            self._expect(sid, "sfm-matches", len(match_inputs))
            tasks = [_task("reconstruct", sid, m, "matches", m.frames[0].index) for m in match_inputs]
            return tasks or self._sfm_mapping(sid, req, ingest, feature_parts, [])
        if kind == "matches":
            return self._sfm_mapping(sid, req, ingest, feature_parts, _sfm_parts(done))
        first = _parse(stages_pb2.Reconstruction, self.q.record(f"reconstruct:{sid}:mapping:0").result)
        if kind == "mapping":
            revisits = reconstruct_inputs.revisit_inputs(
                req, ingest, feature_parts, [(p.first, p.second) for p in first.revisit_pairs],
                int(self._sfm_setting("revisit_pairs_per_part", reconstruct_inputs.REVISIT_PAIRS_PER_PART)))
            self._expect(sid, "sfm-revisits", len(revisits))
            tasks = [_task("reconstruct", sid, m, "revisits", k) for k, m in enumerate(revisits)]
            if tasks:
                return tasks
        matches = _sfm_parts(self.q.done_tasks(sid, "reconstruct", f"reconstruct:{sid}:matches:"))
        return [_task("reconstruct", sid, reconstruct_inputs.map_input(
            req, ingest, feature_parts, matches, first, _sfm_parts(done)))]

    def _sfm_mapping(self, sid, req, ingest, features, matches) -> list[NewTask]:
        """Once every sequential match is in: the survey's first mapping as a task of its own, or its mapping."""
        if reconstruct_inputs.revisits_as_tasks(self.params.get("reconstruct", {})):
            return [_task("reconstruct", sid, reconstruct_inputs.mapping_input(req, ingest, features, matches),
                          "mapping", 0)]
        return [_task("reconstruct", sid, reconstruct_inputs.map_input(req, ingest, features, matches))]

    def _segment_tasks(self, rec: TaskRecord) -> list[NewTask]:
        sid = rec.survey_id
        frame = _parse(stages_pb2.SplitInput, rec.payload).frame.index
        out = _parse(stages_pb2.SplitOutput, rec.result)
        self._expect(sid, f"faces:{frame}", len(out.faces))
        return [_task("segment", sid, m, frame, m.face.face_index) for m in segment_inputs.inputs(sid, out)]

    def _merge_task(self, rec: TaskRecord) -> list[NewTask]:
        """Fan-in: once every face of the frame is segmented."""
        sid = rec.survey_id
        frame = rec.task_id.split(":")[2]
        expected = self._expected(sid, f"faces:{frame}")
        done = self.q.done_tasks(sid, "segment", f"segment:{sid}:{frame}:")
        if expected is None or len(done) < expected:
            return []
        split = _parse(stages_pb2.SplitInput, self.q.record(f"split:{sid}:{frame}").payload)
        maps = [_parse(stages_pb2.FaceLabelMap, r.result) for r in done]
        return [_task("merge", sid, merge_inputs.input(sid, split, maps), frame)]

    def _align_task(self, rec: TaskRecord | None = None, sid: str = "") -> list[NewTask]:
        """The next alignment attempt (`align:<survey>:<n>`; a new one for each set of control frames), once the
        survey is reconstructed."""
        sid = rec.survey_id if rec is not None else sid
        recon = self.q.record(f"reconstruct:{sid}")
        if recon is None or recon.state != DONE:
            return []
        n = (self._expected(sid, "align") or 0) + 1
        self._expect(sid, "align", n)
        return [_task("align", sid, align_inputs.input(
            self._request(sid), _parse(stages_pb2.Reconstruction, recon.result)), n)]

    def _project_task(self, rec: TaskRecord) -> list[NewTask]:
        """Fan-in: every frame's merged mask and the reconstruction."""
        sid = rec.survey_id
        frames = self._expected(sid, "frames")
        recon = self.q.record(f"reconstruct:{sid}")
        if frames is None or recon is None or recon.state != DONE:   # (cheap first: SfM's parts ack here too)
            return []
        merges = self.q.done_tasks(sid, "merge")
        if len(merges) < frames:
            return []
        masks = [self.store.put(r.result, "application/x-protobuf", r.task_id) for r in merges]
        return [_task("project", sid, project_inputs.input(
            sid, _parse(stages_pb2.Reconstruction, recon.result), masks))]

    def _cluster_task(self, rec: TaskRecord) -> list[NewTask]:
        return [_task("cluster", rec.survey_id, cluster_inputs.input(
            _parse(stages_pb2.LocaliseInput, rec.payload), _parse(stages_pb2.Reconstruction, rec.result)))]

    def _alignment(self, sid: str) -> stages_pb2.AlignResult | None:
        """The latest alignment attempt's result, when it is done."""
        n = self._expected(sid, "align")
        rec = self.q.record(f"align:{sid}:{n}") if n else None
        return _parse(stages_pb2.AlignResult, rec.result) if rec is not None and rec.state == DONE else None

    def _bim_writer_task(self, rec: TaskRecord) -> list[NewTask]:
        """Fan-in: the located assets (cluster) and an accepted alignment."""
        sid = rec.survey_id
        cluster = self.q.record(f"cluster:{sid}")
        alignment = self._alignment(sid)
        if cluster is None or cluster.state != DONE or alignment is None or not alignment.accepted:
            return []
        models = bim_writer_inputs.models_of(_parse(stages_pb2.FaceLabelMap, r.result)
                                             for r in self.q.done_tasks(sid, "segment"))
        if len(models) > 1:
            self._note(sid, f"faces were labelled by {len(models)} different models: "
                            f"{', '.join(m.name + ' ' + m.sha256[:12] for m in models)}")
        self._set_state(sid, survey_pb2.SURVEY_STATE_RUNNING)
        return [_task("bim-writer", sid, bim_writer_inputs.input(
            self._request(sid), _parse(stages_pb2.AssetInventory, cluster.result),
            _parse(stages_pb2.LocaliseInput, cluster.payload),
            _parse(stages_pb2.IngestOutput, self.q.record(f"ingest:{sid}").result), alignment, models))]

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
        with self.q.transaction():
            self.db.lock_survey(req.survey_id)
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
            self.q.insert(self._align_task(sid=req.survey_id))
        return survey_pb2.SubmitReply(accepted=True)


@dataclasses.dataclass(frozen=True)
class Node:
    """A stage in the survey DAG: a finished task of any stage in `after` may complete its input; `make` gathers
    the records (fan-in waits until all are done) and calls the stage's own builder (`firebim.<stage>.inputs`)."""
    stage: str
    after: tuple[str, ...]
    make: Callable[[Pipeline, TaskRecord], list[NewTask]]
    fan: str   # in words: how many tasks, and what they wait for


# The DAG, as data (the picture in this module's docstring). Order matters only for the order tasks are queued in.
DAG: tuple[Node, ...] = (
    Node("split", ("ingest",), Pipeline._split_tasks, "one per frame"),
    Node("reconstruct", ("ingest",), Pipeline._reconstruct_task,
         "one per few frames (their features), or one per survey (per_frame_tasks off)"),
    Node("reconstruct", ("reconstruct",), Pipeline._reconstruct_parts,
         "one per few frames (their matches) once every frame's features are in; then one per survey (the first "
         "mapping) once every frame's matches are in; then one per few revisit pairs (their matches); then one per "
         "survey (the mapping that closes the loop)"),
    Node("segment", ("split",), Pipeline._segment_tasks, "one per face"),
    Node("merge", ("segment",), Pipeline._merge_task, "one per frame, once all its faces are segmented"),
    Node("align", ("reconstruct",), Pipeline._align_task, "one per survey and set of control frames"),
    Node("project", ("merge", "reconstruct"), Pipeline._project_task,
         "one per survey, once every frame is merged and the survey reconstructed"),
    Node("cluster", ("project",), Pipeline._cluster_task, "one per survey"),
    Node("bim-writer", ("cluster", "align"), Pipeline._bim_writer_task,
         "one per survey, once its assets are located and its alignment accepted"),
)
# What a finished stage means for its survey before anything follows (False: nothing follows).
ON_DONE: dict[str, Callable[[Pipeline, TaskRecord], bool]] = {
    "ingest": Pipeline._ingested, "align": Pipeline._aligned, "bim-writer": Pipeline._written}
