"""`firebim run`: one survey end to end, through the local stack or in one process.

In-process mode runs the very same orchestration (`coordinator.pipeline`) and
stage functions (`services.<stage>.service.SPEC.run`) over an in-process queue
and blob store, so both modes give the same inventory.
"""
from __future__ import annotations

import json
import logging
import pathlib
import sys
import tempfile
import time

from firebim.v1 import common_pb2, survey_pb2

from firebim.coordinator.pipeline import PIPELINE_STAGES, Pipeline
from firebim.runtime.bus import BusError
from firebim.runtime.queue import TaskQueue
from firebim import stack
from firebim.stack import StackError
from firebim.runtime.stage import StageContext, StageInputError, stage_spec
from firebim.runtime.store import LocalBlobStore
from firebim.runtime.surveys import (SurveyError, fetch_outcome, list_frames, outcome_files, set_alignment_hints,
                                     submit, wait)
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M

log = logging.getLogger(__name__)


def build_request(store, survey_id: str, frames=None, video=None, ifc=None, camera_height_m=DEFAULT_CAMERA_HEIGHT_M,
                  control_frames=None, sample_fps=3.0, storey=None, spaces=()) -> survey_pb2.SurveyRequest:
    req = survey_pb2.SurveyRequest(survey_id=survey_id, submitted_unix_nano=time.time_ns())
    p = pathlib.Path(ifc)
    req.ifc.CopyFrom(store.put(p.read_bytes(), "application/x-step", p.name))
    if frames:
        for fp in list_frames(frames):
            req.images.add().CopyFrom(store.put(fp.read_bytes(), "image/jpeg", fp.name))
    else:
        vp = pathlib.Path(video)
        req.video.CopyFrom(store.put(vp.read_bytes(), "video/mp4", vp.name))
    req.options.camera_height_m = camera_height_m
    req.options.sample_fps = sample_fps
    set_alignment_hints(req.options, storey, spaces)
    if control_frames:
        req.options.control_frames_csv = pathlib.Path(control_frames).read_bytes()
    return req


def run_in_process(req_builder, out_dir: str, params: dict | None = None, work_dir: str | None = None,
                   progress=None, handlers: dict | None = None) -> survey_pb2.SurveyStatus:
    """Run a survey through the pipeline DAG in this process; returns its final status.
    `handlers` replaces stages' StageSpecs (as `firebim serve --handler` does), e.g. for tests."""
    if work_dir is None:  # a work folder of our own is removed afterwards (they piled up in /tmp: 441 MB)
        with tempfile.TemporaryDirectory(prefix="firebim-run-") as tmp:
            return run_in_process(req_builder, out_dir, params, tmp, progress, handlers)
    work = pathlib.Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    queue = TaskQueue(str(work / "queue.sqlite"))
    store = LocalBlobStore(work / "store")
    pipeline = Pipeline(queue, store, params or {})
    req = req_builder(store)
    reply = pipeline.submit(req)
    if not reply.accepted:
        raise StageInputError(reply.error.message)
    specs = {s: stage_spec(s) for s in PIPELINE_STAGES} | dict(handlers or {})
    timings: dict[str, float] = {}
    while True:
        ran = False
        for stage in PIPELINE_STAGES:
            for task in queue.lease(stage, "in-process", 64, lease_s=1e9):
                spec = specs[stage]
                msg = spec.input_type()
                msg.ParseFromString(task.payload)
                ctx = StageContext(store=store, params=params or {}, log=logging.getLogger(f"stage.{stage}"),
                                   work_dir=str(work / "work" / stage))
                t0 = time.perf_counter()
                try:
                    result = spec.run(msg, ctx)
                except Exception as exc:  # as the worker does: the survey fails with the reason
                    code = (common_pb2.ERROR_CODE_INVALID_INPUT if isinstance(exc, StageInputError)
                            else common_pb2.ERROR_CODE_STAGE_FAILED)
                    text = str(exc) if isinstance(exc, StageInputError) else f"{type(exc).__name__}: {exc}"
                    rec = queue.fail(task.task_id, task.lease_id, text).record
                    pipeline.on_failed(rec, common_pb2.Error(code=code, message=text, input_name=task.task_id))
                    continue
                dt = time.perf_counter() - t0
                timings[stage] = timings.get(stage, 0.0) + dt
                queue.complete(task.task_id, task.lease_id, result.SerializeToString(), result.DESCRIPTOR.full_name,
                               dt, follow_up=pipeline.follow_up)
                ran = True
                if progress:
                    progress(stage, task.task_id)
        if not ran:
            break
    st = pipeline.status(req.survey_id).surveys[0]
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if st.state == survey_pb2.SURVEY_STATE_SUCCEEDED:
        for ref, name in outcome_files(st.outcome):
            (out / name).write_bytes(store.get(ref))
    write_timings(st, out, n_frames=len(req.images))
    queue.close()
    return st


def write_timings(st: survey_pb2.SurveyStatus, out: pathlib.Path, n_frames: int = 0) -> dict:
    doc = {"survey_id": st.survey_id, "state": survey_pb2.SurveyState.Name(st.state),
           "stages": {s.stage: {"tasks": s.tasks_total, "busy_seconds": round(s.busy_seconds, 3)} for s in st.stages},
           "wall_seconds": round(st.outcome.wall_seconds, 3), "notes": list(st.notes)}
    if st.failure.message:
        doc["failure"] = st.failure.message
    (out / "timings.json").write_text(json.dumps(doc, indent=1))
    return doc


def main_cli(a) -> int:
    from firebim.preflight import check_survey, refusal   # local: ifcopenshell and cv2; the CLI imports this module
    sid = a.survey_id or f"run-{time.strftime('%Y%m%d-%H%M%S')}"
    opts = stack.survey_options(a)
    problems = check_survey(frames=a.frames, video=a.video, ifc=a.ifc, out=a.out, **opts)
    if problems:  # in seconds, before any work
        print(refusal("run", problems), file=sys.stderr)
        return 2
    try:
        if a.in_process:
            def builder(store):
                return build_request(store, sid, a.frames, a.video, a.ifc, **opts)

            def progress(stage, task_id):
                print(f"[{sid}] done {task_id}", file=sys.stderr, flush=True)
            params = None
            if a.model:
                from firebim.segment.stage import ModelError, SegmentModel, SegmentParams
                try:  # checked before any work
                    SegmentModel(a.model, SegmentParams())
                except ModelError as exc:
                    print(f"firebim run: --model: {exc}", file=sys.stderr)
                    return 2
                params = {"segment": {"model": str(pathlib.Path(a.model).resolve())}}
            st = run_in_process(builder, a.out, params=params, progress=progress)
            for n in st.notes:  # skipped frames (e.g. a video's), warnings: on the console, not only in timings.json
                print(f"note: {n}", file=sys.stderr)
        else:
            if a.model:
                print("firebim run: --model needs --in-process; the local stack takes its model from its config: "
                      "firebim up --config C.yaml, with stage: {segment: {model: M.onnx}} in C.yaml", file=sys.stderr)
                return 2
            stack.ensure()
            with stack.client_session() as s:
                stack.wait_ready(s)
                submit(s, frames=a.frames, video=a.video, ifc=a.ifc, survey_id=sid, **opts)
                st = wait(s, sid, None, a.timeout_s, on_poll=stack.heal)
                if st is None:
                    return 1
                if st.state == survey_pb2.SURVEY_STATE_SUCCEEDED:
                    fetch_outcome(s, st.outcome, a.out)
            pathlib.Path(a.out).mkdir(parents=True, exist_ok=True)  # a failed survey fetches nothing
            write_timings(st, pathlib.Path(a.out))
    except (SurveyError, StageInputError, FileNotFoundError) as exc:
        print(f"firebim run: {exc}", file=sys.stderr)
        return 2
    except (StackError, BusError) as exc:  # the stack is not there or does not answer: one line, no traceback
        print(f"firebim run: {exc}", file=sys.stderr)
        return 1
    if st.state == survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES and a.in_process:
        print(f"survey {sid} needs control frames: {st.failure.message}. An in-process run keeps nothing: run it "
              f"again with --control-frames CSV (frame,x_m,y_m[,z_m], 3 or more frames)"
              + (" or with --spaces as the reason says" if "--spaces" in st.failure.message else "")
              + ", or through the local stack, where the survey waits for them with its work kept", file=sys.stderr)
        return 1
    if st.state != survey_pb2.SURVEY_STATE_SUCCEEDED:
        if a.in_process:  # through the stack, `wait` has said it already
            why = st.failure.message or (f"it stopped in state {survey_pb2.SurveyState.Name(st.state)} with no "
                                         f"task left to run (a pipeline bug: please report it with timings.json)")
            print(f"survey {sid} failed: {why}", file=sys.stderr)
        return 1
    for n in ("enriched.ifc", "inventory.json", "report.html", "timings.json"):
        print(pathlib.Path(a.out) / n)
    return 0


def register(sub) -> None:
    p = sub.add_parser("run", help="run one survey end to end (local stack, or --in-process)",
                       description="Run a survey through all nine stages and write DIR/enriched.ifc, "
                                   "inventory.json, report.html and timings.json.")
    stack.add_survey_arguments(p)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--in-process", action="store_true", help="run the stage functions in this process")
    p.add_argument("--model", help="segmentation model (ONNX; default: the bundled one). With the local stack, "
                                   "give it in the stack's config instead: stage: {segment: {model: M.onnx}}")
    p.add_argument("--timeout-s", type=float, default=7200)
    p.set_defaults(func=main_cli)
