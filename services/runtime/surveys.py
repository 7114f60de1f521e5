"""Client side of surveys: upload, submit, status, wait with progress, fetch results."""
from __future__ import annotations

import math
import pathlib
import sys
import time
import uuid

from firebim.v1 import survey_pb2

from . import keys
from .bus import BusError, Client
from .store import BusBlobStore
from .panorama import DEFAULT_CAMERA_HEIGHT_M

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png"}


class SurveyError(RuntimeError):
    """A survey could not be submitted; the message names the input."""


def list_frames(folder: str | pathlib.Path) -> list[pathlib.Path]:
    d = pathlib.Path(folder)
    if not d.is_dir():
        raise SurveyError(f"frames folder {d} does not exist")
    frames = sorted(p for p in d.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not frames:
        raise SurveyError(f"frames folder {d} holds no .jpg/.png images")
    return frames


CAMERA_HEIGHT_RANGE_M = (0.3, 3.0)
SAMPLE_FPS_RANGE = (0.05, 60.0)


def option_problems(camera_height_m: float | None = None, sample_fps: float | None = None) -> list[str]:
    """What is wrong with a survey's options (empty: nothing). NaN, infinities and out-of-range values
    are refused up front: a NaN camera height gave NaN poses, sample_fps -1 sampled a video forever."""
    out = []
    lo, hi = CAMERA_HEIGHT_RANGE_M
    if camera_height_m is not None and not (math.isfinite(camera_height_m) and lo <= camera_height_m <= hi):
        out.append(f"camera height {camera_height_m!r} m is not a hand-held height ({lo}-{hi} m)")
    lo, hi = SAMPLE_FPS_RANGE
    if sample_fps is not None and not (math.isfinite(sample_fps) and lo <= sample_fps <= hi):
        out.append(f"sample_fps {sample_fps!r} is outside {lo}-{hi:g} frames per second of video")
    return out


def set_alignment_hints(options: survey_pb2.SurveyOptions, storey=None, spaces=()) -> None:
    """The storey and spaces walked, for the automatic alignment (SurveyOptions.storey, .spaces)."""
    if storey:
        options.storey = storey
    options.spaces.extend(p for p in (spaces or ()) if p.strip())


def submit(session, *, frames=None, video=None, ifc, survey_id=None, camera_height_m=DEFAULT_CAMERA_HEIGHT_M,
           control_frames=None, sample_fps=3.0, face_res_px=0, building_id="", cache_root=None,
           storey=None, spaces=()) -> str:
    """Upload the survey's artefacts to the stack's store and queue the survey."""
    problems = option_problems(camera_height_m, sample_fps)
    if problems:
        raise SurveyError("; ".join(problems))
    store = BusBlobStore(session, cache_root or pathlib.Path(".firebim/cache/client"), 60.0)
    ifc_path = pathlib.Path(ifc)
    if not ifc_path.is_file():
        raise SurveyError(f"IFC model {ifc_path} does not exist")
    req = survey_pb2.SurveyRequest(survey_id=survey_id or f"s-{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:4]}",
                                   building_id=building_id, submitted_unix_nano=time.time_ns())
    req.ifc.CopyFrom(store.put(ifc_path.read_bytes(), "application/x-step", ifc_path.name))
    if frames:
        for p in list_frames(frames):
            media = "image/png" if p.suffix.lower() == ".png" else "image/jpeg"
            req.images.add().CopyFrom(store.put(p.read_bytes(), media, p.name))
    elif video:
        vp = pathlib.Path(video)
        if not vp.is_file():
            raise SurveyError(f"video {vp} does not exist")
        req.video.CopyFrom(store.put(vp.read_bytes(), "video/mp4", vp.name))
    else:
        raise SurveyError("a survey needs --frames or --video")
    req.options.camera_height_m = camera_height_m
    req.options.sample_fps = sample_fps
    req.options.face_res_px = face_res_px
    set_alignment_hints(req.options, storey, spaces)
    if control_frames:
        req.options.control_frames_csv = pathlib.Path(control_frames).read_bytes()
    reply = Client(session, keys.SURVEY_SUBMIT, survey_pb2.SubmitReply, 30.0).call(req)
    if not reply.accepted:
        raise SurveyError(f"survey refused: {reply.error.message} ({reply.error.input_name})")
    return req.survey_id


def status(session, survey_id: str = "", timeout_s: float = 10.0) -> survey_pb2.StatusReply:
    return Client(session, keys.SURVEY_STATUS, survey_pb2.StatusReply, timeout_s).call(
        survey_pb2.StatusRequest(survey_id=survey_id))


def add_control(session, survey_id: str, csv_path=None, storey=None, spaces=()) -> None:
    """Give control frames, or the storey or spaces walked, to a survey that waits for its alignment (its work
    is kept; the alignment runs again)."""
    req = survey_pb2.AddControlRequest(survey_id=survey_id, storey=storey or "",
                                       spaces=[p for p in (spaces or ()) if p.strip()])
    if csv_path is not None:
        path = pathlib.Path(csv_path)
        if not path.is_file():
            raise SurveyError(f"control frames file {path} does not exist")
        req.control_frames_csv = path.read_bytes()
    elif not (req.storey or req.spaces):
        raise SurveyError("give control frames (CSV), or the storey or spaces walked (--storey, --spaces)")
    reply = Client(session, keys.SURVEY_ADD_CONTROL, survey_pb2.SubmitReply, 30.0).call(req)
    if not reply.accepted:
        raise SurveyError(f"refused: {reply.error.message}")


def needs_control_line(st: survey_pb2.SurveyStatus) -> str:
    return (f"survey {st.survey_id} NEEDS CONTROL FRAMES: {st.failure.message}. Its work is kept and goes on; "
            f"give 3 or more frames with known positions (CSV frame,x_m,y_m[,z_m]) and it completes: "
            f"firebim survey add-control {st.survey_id} CSV"
            + (f" (or, as the reason says, name the spaces walked: firebim survey add-control {st.survey_id} "
               f"--spaces PATTERNS)" if "--spaces" in st.failure.message else ""))


def _print_notes(st: survey_pb2.SurveyStatus, stream, skip: str | None = None) -> None:
    for n in st.notes:
        if not (skip and n.startswith(skip)):
            print(f"note: {n}", file=stream)


def progress_line(st: survey_pb2.SurveyStatus) -> str:
    parts = [f"{s.stage} {s.tasks_done}/{s.tasks_total}" for s in st.stages if s.tasks_total]
    return " | ".join(parts) or "queued"


def outcome_files(outcome: survey_pb2.SurveyOutcome) -> list:
    """(blob ref, file name) of each artefact a finished survey has."""
    refs = ((outcome.enriched_ifc, "enriched.ifc"), (outcome.inventory_json, "inventory.json"),
            (outcome.report_html, "report.html"), (outcome.changes_json, "changes.json"))
    return [(ref, name) for ref, name in refs if ref.sha256]


def fetch_outcome(session, outcome: survey_pb2.SurveyOutcome, out: str | pathlib.Path,
                  cache_root=None) -> list[pathlib.Path]:
    store = BusBlobStore(session, pathlib.Path(cache_root or ".firebim/cache/client"), 60.0)
    d = pathlib.Path(out)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for ref, name in outcome_files(outcome):
        (d / name).write_bytes(store.get(ref))
        written.append(d / name)
    return written


def wait(session, survey_id: str, out=None, timeout_s: float = 3600, stream=None, on_poll=None,
         until_done: bool = False):
    """Poll the survey until it ends, printing progress. Returns its final status (None on timeout).
    A survey that needs control frames ends the wait too (one line saying how to give them), unless
    `until_done` (then it waits on, e.g. for control frames given from elsewhere).
    `on_poll()` runs before each poll (the local stack's `heal`); `stream` defaults to sys.stderr at the call."""
    stream = stream or sys.stderr
    deadline = time.time() + timeout_s
    last, last_t, last_done = "", 0.0, None
    while time.time() < deadline:
        if on_poll is not None:
            on_poll()
        try:
            reply = status(session, survey_id)
        except BusError as exc:
            print(f"waiting for the coordinator: {exc}", file=stream)
            time.sleep(1.0)
            continue
        if not reply.surveys:
            raise SurveyError(f"no survey {survey_id!r}")
        st = reply.surveys[0]
        line = progress_line(st)
        done = [s.tasks_done == s.tasks_total and s.tasks_total > 0 for s in st.stages]
        # at most every 5 s, and whenever a stage completes
        if line != last and (time.time() - last_t > 5 or done != last_done):
            print(f"[{survey_id}] {line}", file=stream, flush=True)
            last, last_t, last_done = line, time.time(), done
        if st.state == survey_pb2.SURVEY_STATE_SUCCEEDED:
            _print_notes(st, stream)
            if out:
                for p in fetch_outcome(session, st.outcome, out):
                    print(f"wrote {p}", file=stream)
            return st
        if st.state == survey_pb2.SURVEY_STATE_FAILED:
            _print_notes(st, stream)  # skipped frames and warnings explain many failures
            print(f"survey {survey_id} FAILED: {st.failure.message} (input: {st.failure.input_name})", file=stream)
            return st
        if st.state == survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES and not until_done:
            _print_notes(st, stream, skip="needs control frames")  # that one is said next, in full
            print(needs_control_line(st), file=stream)
            return st
        time.sleep(0.5)
    print(f"survey {survey_id}: still running after {timeout_s:.0f}s", file=stream)
    return None
