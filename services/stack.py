"""The local stack: a Zenoh router, the coordinator and every stage as processes on 127.0.0.1.

State lives in $FIREBIM_HOME (default ./.firebim): stack.json (pids, ports),
logs/, the coordinator's queue and store, certs/ (made on first `firebim up`: every link is mutual TLS
and each process has its own identity, as deployed; runtime/security.py). A stack a client command starts
listens on $FIREBIM_PORT (default 7447).

Every `firebim` process, each service included, imports this module to build its command line, so what only
one subcommand needs (preflight's IFC and image checks, the Prometheus parser) is imported where it is used.
"""
from __future__ import annotations

import contextlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
import urllib.request
import uuid

import psutil

from firebim.runtime import keys, security
from firebim.runtime.bus import BusError, open_session
from firebim.runtime.config import BusConfig
from firebim.runtime.panorama import DEFAULT_CAMERA_HEIGHT_M
from firebim.runtime.surveys import SurveyError, add_control, status, submit, wait
from firebim.v1 import survey_pb2

STAGES = keys.STAGES
ROUTER_PORT = 7447
METRICS_BASE = 9460


def home() -> pathlib.Path:
    return pathlib.Path(os.environ.get("FIREBIM_HOME", ".firebim")).resolve()


def _state_path() -> pathlib.Path:
    return home() / "stack.json"


def save_state(state: dict) -> None:
    _state_path().write_text(json.dumps(state, indent=1))


def load_state() -> dict | None:
    try:
        return json.loads(_state_path().read_text())
    except FileNotFoundError:
        return None


def _alive(proc: dict) -> bool:
    """The stack's process runs: a zombie child of ours that has not been reaped counts as gone, and so does
    another program that got the pid after a reboot. The process is known by its pid and its start time,
    recorded at spawn (its command line is the parent's until it has exec'd, so it cannot tell); a state
    file written before start times were recorded falls back to the command line (`firebim.cli serve`)."""
    try:
        ps = psutil.Process(proc["pid"])
        if ps.status() == psutil.STATUS_ZOMBIE:
            return False
        if proc.get("started") is not None:
            return abs(ps.create_time() - proc["started"]) < 1.0
        cmd = ps.cmdline()
        return "firebim.cli" in cmd and "serve" in cmd
    except psutil.NoSuchProcess:
        return False
    except psutil.AccessDenied:
        return True


def _entry(name: str, stage: str, pr: subprocess.Popen, metrics_port: int) -> dict:
    """A process's line in the stack's state: pid, start time (see _alive), metrics port."""
    try:
        started = psutil.Process(pr.pid).create_time()
    except psutil.Error:
        started = None
    return {"name": name, "stage": stage, "pid": pr.pid, "started": started, "metrics_port": metrics_port}


def parse_workers(items: list[str]) -> dict[str, int]:
    counts = {s: 1 for s in STAGES}
    for item in items or []:
        stage, sep, n = item.partition("=")
        if not sep or stage not in counts or not n.isdigit():
            raise SystemExit(f"--workers {item!r}: expected STAGE=N with STAGE one of {', '.join(STAGES)}")
        counts[stage] = int(n)
    return counts


def _spawn(name: str, stage: str, sets: list[str], logdir: pathlib.Path, config: str | None) -> subprocess.Popen:
    args = [sys.executable, "-m", "firebim.cli", "serve", stage]
    if config:
        args += ["--config", config]
    for s in sets:
        args += ["--set", s]
    log = open(logdir / f"{name}.log", "ab")
    env = dict(os.environ)
    return subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True)


def up(workers: dict[str, int], port: int = ROUTER_PORT, config: str | None = None, portfolio: bool = False) -> dict:
    """Start (or extend) the local stack. Idempotent: running processes are kept."""
    h = home()
    (h / "logs").mkdir(parents=True, exist_ok=True)
    state = load_state() or {"port": port, "procs": []}
    state["procs"] = [p for p in state["procs"] if _alive(p)]
    if not state["procs"]:  # a fresh stack is a secure one (a stack.json of an older, plain one is replaced)
        state["endpoint"] = f"tls/localhost:{state['port']}"
    endpoint = _endpoint_of(state)
    certs = certs_dir()
    if endpoint.startswith("tls/"):
        security.make_certs(certs)  # the first time, or an identity's certificate has expired
    common = [f"bus.connect=[\"{endpoint}\"]", f"bus.certs={certs}", f"queue.db_path={h}/coordinator/queue.sqlite"]
    used_ports = {p["metrics_port"] for p in state["procs"]}

    def next_port() -> int:
        p = METRICS_BASE
        while p in used_ports:
            p += 1
        used_ports.add(p)
        return p

    def have(stage: str) -> list[dict]:
        return [p for p in state["procs"] if p["stage"] == stage]

    if not have("router"):
        mp = next_port()
        pr = _spawn("router", "router", [f"bus.listen=[\"{endpoint}\"]", f"bus.certs={certs}", f"metrics_port={mp}"],
                    h / "logs", config)
        state["procs"].append(_entry("router", "router", pr, mp))
        time.sleep(0.5)
    if not have("coordinator"):
        mp = next_port()
        pr = _spawn("coordinator", "coordinator", common + [f"store.root={h}/store", f"metrics_port={mp}"],
                    h / "logs", config)
        state["procs"].append(_entry("coordinator", "coordinator", pr, mp))
    for stage in STAGES:
        running = have(stage)
        want = workers.get(stage, 1)
        for extra in running[want:]:
            os.kill(extra["pid"], signal.SIGTERM)
            state["procs"].remove(extra)
        for _ in range(want - len(running)):
            name = f"{stage}-{uuid.uuid4().hex[:6]}"
            mp = next_port()
            pr = _spawn(name, stage, common + [f"store.root={h}/cache/{name}", f"worker_id={name}",
                                               f"metrics_port={mp}"], h / "logs", config)
            state["procs"].append(_entry(name, stage, pr, mp))
    if portfolio and not have("portfolio"):
        mp = next_port()
        pr = _spawn("portfolio", "portfolio", common + [f"store.root={h}/cache/portfolio", f"metrics_port={mp}",
                                                        f"portfolio.results={h}/portfolio/surveys"]
                    + ([] if os.environ.get("FIREBIM__PORTFOLIO__DB") else [f"portfolio.db={h}/portfolio.sqlite"])
                    + ([] if os.environ.get("FIREBIM__PORTFOLIO__INBOX") else [f"portfolio.inbox={h}/inbox"]),
                    h / "logs", config)
        state["procs"].append(_entry("portfolio", "portfolio", pr, mp))
    state.update(workers=workers, config=config, portfolio=bool(portfolio or state.get("portfolio")))
    save_state(state)
    return state


def heal(stream=None) -> list[str]:
    """Start again every process of the local stack that has exited (the restart policy compose and
    Kubernetes give the deployed services; a worker stuck in a task exits on purpose, see
    worker.task_timeout_s). Returns the names restarted. Called while `firebim run`/`demo`/`wait` poll.
    `stream` defaults to sys.stderr as it is at the call (not at import: a captured stream may be closed since)."""
    stream = stream or sys.stderr
    state = load_state()
    if not state:
        return []
    dead = [p for p in state["procs"] if not _alive(p)]
    if not dead:
        return []
    # a process that exits as soon as it starts (a port taken, a bad setting) is not restarted forever:
    # after CRASH_LOOP restarts of a stage within CRASH_LOOP_S seconds the caller gets its last log line
    now = time.time()
    restarts = {k: [t for t in v if now - t < CRASH_LOOP_S] for k, v in (state.get("restarts") or {}).items()}
    for p in dead:
        restarts.setdefault(p["stage"], []).append(now)
        if len(restarts[p["stage"]]) > CRASH_LOOP:
            raise StackError(f"the local stack's {p['stage']} exited {len(restarts[p['stage']])} times in "
                             f"{CRASH_LOOP_S:g} s; its log ends: {_last_line(home() / 'logs' / (p['name'] + '.log'))}"
                             f" (firebim down, mend it, and start again)")
    workers = state.get("workers") or {s: sum(p["stage"] == s for p in state["procs"]) for s in STAGES}
    state = up(workers, state["port"], state.get("config"), state.get("portfolio", False))
    state["restarts"] = restarts
    save_state(state)
    names = [p["name"] for p in dead]
    print(f"local stack: restarted {', '.join(names)} (exited; logs in {home() / 'logs'})", file=stream, flush=True)
    return names


CRASH_LOOP, CRASH_LOOP_S = 3, 60.0


def _last_line(log: pathlib.Path) -> str:
    try:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return f"(no log at {log})"
    return lines[-1][-300:] if lines else "(empty)"


def down(timeout_s: float = 15.0) -> int:
    state = load_state()
    if not state:
        return 0
    # Reverse start order: workers, then coordinator, then router.
    order = sorted(state["procs"], key=lambda p: {"router": 2, "coordinator": 1}.get(p["stage"], 0))
    for group in (0, 1, 2):
        procs = [p for p in order if {"router": 2, "coordinator": 1}.get(p["stage"], 0) == group]
        for p in procs:
            if _alive(p):
                os.kill(p["pid"], signal.SIGTERM)
        deadline = time.time() + timeout_s
        for p in procs:
            while _alive(p) and time.time() < deadline:
                time.sleep(0.05)
            if _alive(p):
                os.kill(p["pid"], signal.SIGKILL)
    _state_path().unlink(missing_ok=True)
    return len(order)


def certs_dir() -> pathlib.Path:
    return home() / "certs"


def _endpoint_of(state: dict) -> str:
    # a state file without an endpoint is a plain-TCP stack of an older firebim
    return state.get("endpoint") or f"tcp/127.0.0.1:{state['port']}"


def endpoint() -> str:
    state = load_state()
    return _endpoint_of(state) if state else f"tls/localhost:{ROUTER_PORT}"


def _metrics_ok(port: int) -> bool:
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=1) as r:
            return b"firebim_" in r.read()
    except OSError:
        return False


def peak_memory() -> dict[str, float]:
    """Peak resident memory (MiB) of each running process of the local stack, from its /metrics."""
    state = load_state() or {"procs": []}
    out = {}
    for p in state["procs"]:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{p['metrics_port']}/metrics", timeout=2) as r:
                text = r.read().decode()
        except OSError:
            continue
        from prometheus_client.parser import text_string_to_metric_families   # (local: see the module's note)
        for fam in text_string_to_metric_families(text):
            if fam.name.endswith("_peak_rss_bytes") and fam.samples:
                out[p["name"]] = round(fam.samples[0].value / 2 ** 20, 1)
    return out


def register(sub) -> None:
    p = sub.add_parser("up", help="start the local stack (router, coordinator, one worker per stage)",
                       description="Start the local stack on 127.0.0.1, or change its worker counts "
                                   "while it runs (workers added or stopped; the queue redistributes).")
    p.add_argument("--workers", nargs="*", default=[], metavar="STAGE=N",
                   help="workers per stage, e.g. --workers segment=2 (default 1 each)")
    p.add_argument("--port", type=int, default=ROUTER_PORT, help="router TCP port (default 7447)")
    p.add_argument("--config", help="YAML config file passed to every service")
    p.add_argument("--portfolio", action="store_true",
                   help="also run the portfolio service (inbox intake, history, schedules; see firebim buildings)")
    p.set_defaults(func=_cmd_up)

    p = sub.add_parser("down", help="stop the local stack (SIGTERM, reverse start order)")
    p.set_defaults(func=lambda a: print(f"stopped {down()} process(es)") or 0)

    p = sub.add_parser("status", help="show the local stack's processes and surveys")
    p.set_defaults(func=_cmd_status)

    p = sub.add_parser("submit", help="submit a survey to the running stack",
                       description="Upload a survey's frames (or video) and IFC model to the stack's store "
                                   "and queue it. Prints the survey id.")
    add_survey_arguments(p)
    p.set_defaults(func=_cmd_submit)

    p = sub.add_parser("wait", help="wait for a survey, showing progress; fetch its results",
                       description="Show per-stage progress until the survey ends; exit 0 on success.")
    p.add_argument("survey_id")
    p.add_argument("--out", help="folder to write enriched.ifc, inventory.json, report.html into")
    p.add_argument("--timeout-s", type=float, default=3600)
    p.set_defaults(func=_cmd_wait)


def _cmd_up(a) -> int:
    state = up(parse_workers(a.workers), a.port, a.config, a.portfolio)
    time.sleep(1.0)
    for p in state["procs"]:
        print(f"{p['name']:<28} pid {p['pid']:<8} metrics :{p['metrics_port']}")
    print(f"stack on {_endpoint_of(state)} (mutual TLS, one identity per process; certificates in {certs_dir()}); "
          f"logs in {home() / 'logs'}")
    return 0


class StackError(RuntimeError):
    """The local stack is not there or does not answer (the message says which part and what to do)."""


def client_session(timeout_s: float = 60.0):
    """A client session on the local stack's router; waits for the router up to timeout_s (a client session
    otherwise waits without limit, which after a crash looks like a hang)."""

    stop = threading.Event()
    timer = threading.Timer(timeout_s, stop.set)
    timer.daemon = True
    timer.start()
    try:
        session = open_session(BusConfig(mode="client", connect=[endpoint()], certs=str(certs_dir()),
                                         identity=security.SUBMITTER), stop, report_every_s=1e9)
    except security.SecurityError as exc:
        raise StackError(f"the local stack's certificates: {exc}") from None
    finally:
        timer.cancel()
    if session is None:
        raise StackError(f"the local stack's router at {endpoint()} did not accept a connection for {timeout_s:.0f}s"
                         f" (log: {home() / 'logs' / 'router.log'}; firebim down, then firebim up, starts it afresh)")
    return session


def ensure(workers: dict[str, int] | None = None, stream=None) -> bool:
    """Make sure the local stack's processes run: start it if there is none, and start again what is gone
    when the state file outlived them (a crash, SIGKILL, a reboot). True if this started the stack."""
    stream = stream or sys.stderr
    state = load_state()
    if state is None:
        print("starting the local stack (router, coordinator, one worker per stage)", file=stream, flush=True)
        up(workers or parse_workers([]), int(os.environ.get("FIREBIM_PORT", ROUTER_PORT)))
        return True
    dead = [p["name"] for p in state["procs"] if not _alive(p)]
    if dead:
        what = "none of its processes is" if len(dead) == len(state["procs"]) else f"{', '.join(dead)} not"
        print(f"local stack: {what} running (left over from a crash or a reboot?); starting them again",
              file=stream, flush=True)
        up(state.get("workers") or workers or parse_workers([]), state["port"], state.get("config"),
           state.get("portfolio", False))
    return False


def wait_ready(session, timeout_s: float = 60.0, stream=None) -> None:
    """Wait until the coordinator answers (it opens its queue and store, then serves); StackError after
    timeout_s naming it and its log."""
    stream = stream or sys.stderr
    t0 = time.monotonic()
    try:
        status(session, "-", timeout_s=timeout_s)  # a survey id that cannot exist: the cheapest answer
    except BusError as exc:
        raise StackError(f"the coordinator did not answer within {time.monotonic() - t0:.0f}s ({exc}); "
                         f"log: {home() / 'logs' / 'coordinator.log'}") from None
    if time.monotonic() - t0 > 2:
        print(f"local stack ready after {time.monotonic() - t0:.0f}s", file=stream, flush=True)


def _expected_errors(name: str):
    """Wrap a client command: an expected condition (no stack, a service not answering, a refused survey)
    is one line on stderr and exit status 1, not a traceback."""
    def wrap(fn):
        def run(a) -> int:
            try:
                return fn(a)
            except (StackError, BusError, SurveyError) as exc:
                print(f"firebim {name}: {exc}", file=sys.stderr)
                return 1
        return run
    return wrap


@_expected_errors("status")
def _cmd_status(a) -> int:
    state = load_state()
    if not state:
        print("no local stack (firebim up starts one)")
        return 1
    alive = {p["name"]: _alive(p) for p in state["procs"]}
    for p in state["procs"]:
        m = "metrics ok" if alive[p["name"]] and _metrics_ok(p["metrics_port"]) else "-"
        print(f"{p['name']:<28} pid {p['pid']:<8} {'running' if alive[p['name']] else 'DEAD':<8} {m}")
    if not any(alive.values()):
        print("none of the stack's processes is running (left over from a crash or a reboot?): firebim up starts "
              "it again")
        return 1
    with client_session(timeout_s=10) as s:
        for st in status(s).surveys:
            print(f"survey {st.survey_id}: {_state_name(st.state)}")
    return 0


def _state_name(state: int) -> str:
    return survey_pb2.SurveyState.Name(state).removeprefix("SURVEY_STATE_").lower()


@_expected_errors("submit")
def _cmd_submit(a) -> int:
    from firebim.preflight import check_survey, refusal   # local: ifcopenshell and cv2 (see the module's note)
    opts = survey_options(a)
    problems = check_survey(frames=a.frames, video=a.video, ifc=a.ifc, **opts)
    if problems:
        print(refusal("submit", problems), file=sys.stderr)
        return 2
    ensure()
    with client_session() as s:
        wait_ready(s)
        sid = submit(s, frames=a.frames, video=a.video, ifc=a.ifc, survey_id=a.survey_id, **opts)
    print(sid)
    return 0


@_expected_errors("wait")
def _cmd_wait(a) -> int:
    with running_stack("no local stack (firebim up starts one; firebim submit starts it too)") as s:
        st = wait(s, a.survey_id, a.out, a.timeout_s, on_poll=heal)
    return 0 if st is not None and _state_name(st.state) == "succeeded" else 1


def add_survey_arguments(p) -> None:
    """The arguments that describe a survey (`firebim submit`, `firebim run`)."""
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--frames", help="folder of equirectangular JPEG/PNG frames (walk order = name order)")
    src.add_argument("--video", help="360° video file (mp4/mov)")
    p.add_argument("--ifc", required=True, help="the building's IFC model (never modified)")
    p.add_argument("--survey-id", help="survey id (default: generated)")
    p.add_argument("--camera-height-m", type=float, default=DEFAULT_CAMERA_HEIGHT_M,
                   help="camera height above the floor (m; default %(default)s): it sets the reconstruction's scale; the "
                        "automatic alignment corrects up to about 6 %% (10 cm at 1.6 m) and the report says when it did")
    p.add_argument("--control-frames", help="CSV frame,x_m,y_m[,z_m]: where the camera stood at >= 3 frames "
                                            "(default: automatic alignment to the model's walls)")
    p.add_argument("--sample-fps", type=float, default=3.0, help="video sampling rate (default 3, as the paper)")
    p.add_argument("--storey", help="the storey walked (its IFC Name; default: the automatic alignment tries each)")
    p.add_argument("--spaces", help="the spaces walked, comma-separated glob patterns of IfcSpace names or long "
                                    "names (e.g. 'A1*' or 'Kitchen,Foyer'): the automatic alignment keeps the "
                                    "walk inside them (needed where flats mirror each other)")


def survey_options(a) -> dict:
    """The options of a survey parsed by add_survey_arguments, as check_survey, submit and build_request
    take them."""
    from firebim.runtime.ifcmodel import parse_spaces   # local: ifcopenshell (see the module's note)
    return {"camera_height_m": a.camera_height_m, "control_frames": a.control_frames, "sample_fps": a.sample_fps,
            "storey": a.storey or None, "spaces": parse_spaces(a.spaces)}


@contextlib.contextmanager
def running_stack(missing: str):
    """A ready session to the local stack that must exist already (`missing` says what to do if not)."""
    if load_state() is None:
        raise StackError(missing)
    ensure()
    with client_session() as s:
        wait_ready(s)
        yield s


def register_add_control(ssub) -> None:
    """`firebim survey add-control` (the `survey` group is the portfolio CLI's)."""
    q = ssub.add_parser("add-control", help="give control frames to a survey whose automatic alignment was refused",
                        description="A survey whose automatic alignment was refused waits in state "
                                    "needs_control_frames with its work kept. This gives it control frames (CSV "
                                    "frame,x_m,y_m[,z_m]: frames whose camera position in the model is known, at "
                                    "least 3, not on one line), or says where the walk was (--storey, --spaces: "
                                    "the refusal names the spaces each candidate placement puts it in): the "
                                    "alignment runs again and the survey completes; segmentation, reconstruction "
                                    "and projection are not redone.")
    q.add_argument("survey_id")
    q.add_argument("csv", nargs="?", help="control frames CSV (optional with --storey or --spaces)")
    q.add_argument("--storey", help="the storey walked (its IFC Name)")
    q.add_argument("--spaces", help="the spaces walked: comma-separated glob patterns of IfcSpace names ('A1*')")
    q.add_argument("--wait", action="store_true", help="then wait for the survey to finish, showing progress")
    q.add_argument("--out", help="with --wait: folder for enriched.ifc, inventory.json, report.html")
    q.add_argument("--timeout-s", type=float, default=3600)
    q.set_defaults(func=_cmd_add_control)


@_expected_errors("survey add-control")
def _cmd_add_control(a) -> int:
    from firebim.runtime.ifcmodel import parse_spaces
    with running_stack("no local stack: the survey's work lives in it (firebim up starts it again)") as s:
        add_control(s, a.survey_id, a.csv, a.storey, parse_spaces(a.spaces))
        what = "control frames" if a.csv else "where the walk was"
        print(f"survey {a.survey_id}: {what} accepted; aligning again")
        if not a.wait:
            return 0
        st = wait(s, a.survey_id, a.out, a.timeout_s, on_poll=heal)
    return 0 if st is not None and _state_name(st.state) == "succeeded" else 1
