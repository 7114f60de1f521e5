"""A survey through all nine services on the bus: results, faults (SIGKILL mid-survey), metrics, Prometheus."""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
import urllib.parse
import urllib.request

import numpy as np
import pytest

from firebim.segment.service import DEFAULT_MODEL

from .busutil import Hosts, LocalBus, Proc, free_port, metric_value, scrape
from .pgutil import pg_bin

ROOT = pathlib.Path(__file__).resolve().parent.parent
STAGES = ["ingest", "split", "segment", "merge", "reconstruct", "align", "project", "cluster", "bim-writer"]
pytestmark = [pytest.mark.bus, pytest.mark.skipif(not pathlib.Path(DEFAULT_MODEL).exists(), reason="no bundled model")]
# A task here takes seconds (SfM of 11 frames ~30 s): a worker still in one after 240 s is stuck;
# it exits and is restarted (LocalBus.restart_stuck, the deployments' restart policy), and the
# survey must still finish with the same inventory. A restart is printed, never hidden.
STUCK_AFTER = "worker.task_timeout_s=240"


@pytest.fixture(scope="module")
def survey(tmp_path_factory):
    from firebim.demo import control_frames
    from firebim.world.scene import quick_smoke
    from firebim.world.synth import synth
    d = tmp_path_factory.mktemp("survey")
    synth(quick_smoke(), d)
    control_frames(d)
    return d


@pytest.fixture(scope="module")
def reference(survey, tmp_path_factory):
    from firebim.runner import build_request, run_in_process
    out = tmp_path_factory.mktemp("ref")
    st = run_in_process(lambda store: build_request(store, "ref", survey / "frames", None, survey / "model.ifc", 1.6,
                                                    survey / "control_frames.csv"), str(out))
    assert st.outcome.inventory_json.sha256, st.failure.message
    return json.loads((out / "inventory.json").read_text())["assets"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory, request):
    """The stages as deployed: with PostgreSQL at hand, two coordinators serving one queue on it (and one store
    folder, as a shared volume), the shape of deploy/; without, one coordinator on its SQLite file."""
    bus = LocalBus(tmp_path_factory.mktemp("bus"))
    pg = request.getfixturevalue("pg_server") if pg_bin() is not None else None   # tests/conftest.py
    shared = [f"queue.url={pg.create_db(f'bus{time.time_ns()}')}"] if pg else []
    ports = {"coordinator": free_port(), **({"coordinator-b": free_port()} if pg else {})}
    bus.coordinator = bus.start("coordinator", ["queue.lease_s=20", "queue.liveliness_grace_s=2", *shared],
                                name="coordinator", metrics_port=ports["coordinator"])
    bus.coordinators = [bus.coordinator]
    if pg:
        bus.coordinators.append(bus.start("coordinator", ["queue.lease_s=20", "queue.liveliness_grace_s=2", *shared],
                                          name="coordinator-b", metrics_port=ports["coordinator-b"]))
    procs = {}
    for s in STAGES:
        ports[s] = free_port()
        procs[s] = bus.start(s, [STUCK_AFTER], name=f"{s}-0", metrics_port=ports[s])
    # a second reconstruct worker: SfM's per-frame parts are shared between the two (#17)
    ports["reconstruct-b"] = free_port()
    procs["reconstruct-b"] = bus.start("reconstruct", [STUCK_AFTER], name="reconstruct-b",
                                       metrics_port=ports["reconstruct-b"])
    bus.ports, bus.stage_procs = ports, procs
    time.sleep(4)
    yield bus
    bus.close()


def st_frames(st) -> int:
    """The frames a survey's status says it has (one split task each)."""
    return next(p.tasks_total for p in st.stages if p.stage == "split")


def sfm_tasks(frames: int) -> int:
    """SfM's tasks for a survey of `frames` frames: features of `frames_per_part` frames each, matches of
    `match_frames_per_part` frames each with their partners (the last frame has no partner ahead), one
    mapping (stage.reconstruct's defaults; with the revisit pass shared out, `revisits_as_tasks`, the first mapping
    and the one that closes the loop, and no revisit pairs to match between them: this walk's 11 frames are each
    within 3 verified sequential pairs of every other, revisit_min_hops 4)."""
    from firebim.reconstruct.inputs import FRAMES_PER_PART as per_part, MATCH_FRAMES_PER_PART as match_per_part
    from firebim.reconstruct.inputs import revisits_as_tasks
    return -(-frames // per_part) + -(-(frames - 1) // match_per_part) + (2 if revisits_as_tasks({}) else 1)


def same_inventory(a, b, tol_m=0.03):
    """Same classes, each asset within tol_m of one of its class in the other; two empty ones are not the same
    (a reference that found nothing proves nothing)."""
    if not a or not b:
        return False
    if sorted(x["class"] for x in a) != sorted(x["class"] for x in b):
        return False
    for x in a:
        cands = [y for y in b if y["class"] == x["class"]]
        if min(np.linalg.norm(np.subtract(x["position_m"], y["position_m"])) for y in cands) > tol_m:
            return False
    return True


def run_survey(bus, survey, sid, out, during=None, timeout=600):
    from firebim.v1 import survey_pb2
    from firebim.runtime.surveys import fetch_outcome, status, submit
    with bus.session() as s:
        submit(s, frames=survey / "frames", ifc=survey / "model.ifc", survey_id=sid, camera_height_m=1.6,
               control_frames=survey / "control_frames.csv", cache_root=bus.tmp / "client")
        deadline = time.time() + timeout
        fired = False
        while time.time() < deadline:
            st = status(s, sid).surveys[0]
            if during and not fired and during(st):
                fired = True
            for new in bus.restart_stuck():
                stage = next((k for k, v in bus.stage_procs.items() if v is new.replaces), None)
                if stage:
                    bus.stage_procs[stage] = new
                print(f"WARNING: {new.replaces.name} was stuck in a task and exited; restarted as {new.name}:\n"
                      f"{new.replaces.output()[-4000:]}")
            if st.state in (survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED):
                break
            time.sleep(0.5)
        assert st.state == survey_pb2.SURVEY_STATE_SUCCEEDED, diagnose(bus, st)
        fetch_outcome(s, st.outcome, out)
    return json.loads((out / "inventory.json").read_text())["assets"], st


def diagnose(bus, st) -> str:
    """Why a survey did not succeed: its failure, and for each stage that has not finished its tasks,
    whether the service is alive and (SIGUSR1: every thread's stack) the end of its log."""
    lines = [f"survey {st.survey_id} state {st.state}: {st.failure.message!r}"]
    stuck = [p.stage for p in st.stages if p.tasks_done < p.tasks_total]
    for stage in stuck:
        proc = bus.stage_procs.get(stage)
        if proc is None:
            continue
        if proc.alive():
            proc.signal(signal.SIGUSR1)
            time.sleep(1.0)
        lines.append(f"--- {stage} ({proc.name}) {'alive' if proc.alive() else f'exited {proc.p.returncode}'}:")
        lines.append(proc.output()[-6000:])
    for c in getattr(bus, "coordinators", [bus.coordinator]):
        lines.append(f"--- {c.name}:\n" + c.output()[-3000:])
    return "\n".join(lines)


def test_survey_through_eight_services_matches_in_process(stack, survey, reference, tmp_path):
    inv, st = run_survey(stack, survey, "bus-1", tmp_path)
    assert reference and same_inventory(inv, reference)
    assert (tmp_path / "enriched.ifc").stat().st_size > 10_000 and (tmp_path / "report.html").exists()
    # per frame, the report says whether SfM registered it and how well (#17)
    import re
    report = (tmp_path / "report.html").read_text()
    m = re.search(r"(\d+) of (\d+) frames registered", report)
    assert m and m.group(1) == m.group(2) and int(m.group(2)) >= 10, m
    assert re.search(r"<tr><td>[^<]+\.jpg</td><td>yes</td><td>\d{3,}</td>", report)
    # the recognition model's identity travels with the survey into every deliverable
    import hashlib
    import ifcopenshell
    import ifcopenshell.util.element
    from firebim import resources
    from firebim.segment.service import DEFAULT_MODEL
    sha = hashlib.sha256(pathlib.Path(DEFAULT_MODEL).read_bytes()).hexdigest()
    doc = json.loads((tmp_path / "inventory.json").read_text())
    assert [(m["name"], m["sha256"]) for m in doc["models"]] == [("firebim-yolov8n-seg.onnx", sha)]
    assert "sprinkler" in doc["models"][0]["classes"] and sha in (tmp_path / "report.html").read_text()
    f = ifcopenshell.open(str(tmp_path / "enriched.ifc"))
    psets = [ifcopenshell.util.element.get_pset(e, "Pset_FirebimDetection") for e in f.by_type("IfcElement")]
    vsha = hashlib.sha256(resources.default_verifier().read_bytes()).hexdigest()
    assert doc["models"][0]["verifier"] == {"name": "firebim-verifier.onnx", "sha256": vsha}
    assert {p["Model"] for p in psets if p} == {f"firebim-yolov8n-seg.onnx sha256:{sha} + verifier "
                                                 f"firebim-verifier.onnx sha256:{vsha}"}
    procs = {**{c.name: c for c in stack.coordinators}, **stack.stage_procs}
    for name, port in stack.ports.items():
        try:
            text = scrape(port)
        except OSError as exc:   # a service that died beside a survey that still finished: say which, and why
            proc = procs[name]
            pytest.fail(f"{name}'s metrics on port {port} do not answer ({exc}); the process "
                        f"{'is alive' if proc.alive() else f'exited {proc.p.returncode}'}:\n{proc.output()[-3000:]}")
        assert "firebim_" in text, name
        peak = [ln for ln in text.splitlines() if "_peak_rss_bytes " in ln and not ln.startswith("#")]
        assert peak and float(peak[0].rsplit(" ", 1)[1]) > 20e6, (name, peak)  # every service reports its memory
    assert "firebim_segment_task_duration_seconds_count" in scrape(stack.ports["segment"])
    # both reconstruct workers took part of SfM: its per-frame work scales out like segmentation (#17)
    shares = [metric_value(scrape(stack.ports[w]), "firebim_reconstruct_task_duration_seconds_count")
              for w in ("reconstruct", "reconstruct-b")]
    assert min(shares) >= 1 and sum(shares) == sfm_tasks(st_frames(st)), shares


def test_a_refused_alignment_waits_with_its_work_kept_and_control_frames_complete_it(stack, survey, reference,
                                                                                     tmp_path):
    """#22: the alignment is decided right after SfM, beside segmentation; a refusal parks the survey in
    needs_control_frames (within a minute of its reconstruction) while the rest of its work goes on, and
    control frames given afterwards complete it with nothing but the alignment and the writer run again."""
    import io

    from firebim.v1 import survey_pb2
    from firebim.runtime.surveys import add_control, fetch_outcome, status, submit, wait
    waiting = survey_pb2.SURVEY_STATE_NEEDS_CONTROL_FRAMES
    # an align worker stricter than any fit can be, so that this survey's automatic alignment is refused
    stack.stage_procs["align"].stop()
    stack.stage_procs["align"] = stack.start("align", [STUCK_AFTER, "stage.align.min_fitness=0.999"],
                                             name="align-strict", metrics_port=stack.ports["align"])
    sid = "bus-align"
    try:
        with stack.session() as s:
            submit(s, frames=survey / "frames", ifc=survey / "model.ifc", survey_id=sid, camera_height_m=1.6,
                   cache_root=stack.tmp / "client")   # no control frames
            reconstructed = None
            deadline = time.time() + 600
            while time.time() < deadline:
                st = status(s, sid).surveys[0]
                stages = {p.stage: p for p in st.stages}
                recon = stages["reconstruct"]   # its per-frame parts, then the mapping: done when all are
                if reconstructed is None and recon.tasks_total and recon.tasks_done == recon.tasks_total:
                    reconstructed = time.time()
                if st.state != survey_pb2.SURVEY_STATE_RUNNING and st.state != survey_pb2.SURVEY_STATE_QUEUED:
                    break
                time.sleep(0.5)
            assert st.state == waiting, diagnose(stack, st)
            assert time.time() - reconstructed < 60
            assert "automatic alignment refused" in st.failure.message and "< 0.999" in st.failure.message
            buf = io.StringIO()
            assert wait(s, sid, stream=buf).state == waiting     # `firebim run`/`wait` end with one line
            assert buf.getvalue().count(f"firebim survey add-control {sid} CSV") == 1, buf.getvalue()
            # the work goes on while it waits: every frame segmented, merged, projected and clustered
            while time.time() < deadline:
                st = status(s, sid).surveys[0]
                stages = {p.stage: p for p in st.stages}
                if stages["cluster"].tasks_done == 1:
                    break
                time.sleep(0.5)
            before = {p.stage: (p.tasks_total, p.tasks_done) for p in st.stages}
            assert st.state == waiting and before["bim-writer"] == (0, 0) and before["segment"][1] > 100, before
            add_control(s, sid, survey / "control_frames.csv")
            while time.time() < deadline:
                st = status(s, sid).surveys[0]
                if st.state in (survey_pb2.SURVEY_STATE_SUCCEEDED, survey_pb2.SURVEY_STATE_FAILED):
                    break
                time.sleep(0.5)
            assert st.state == survey_pb2.SURVEY_STATE_SUCCEEDED, diagnose(stack, st)
            after = {p.stage: (p.tasks_total, p.tasks_done) for p in st.stages}
            # nothing redone but the alignment (a second attempt, with the control frames) and the writer
            for stage in ("ingest", "split", "segment", "merge", "reconstruct", "project", "cluster"):
                assert after[stage] == before[stage], (stage, before[stage], after[stage])
            assert after["align"] == (2, 2) and after["bim-writer"] == (1, 1)
            fetch_outcome(s, st.outcome, tmp_path)
        inv = json.loads((tmp_path / "inventory.json").read_text())["assets"]
        assert reference and same_inventory(inv, reference)
        # the writer used the align stage's answer, evidence included
        assert "Placed in the model by 4 control frames" in (tmp_path / "report.html").read_text()
    finally:
        stack.stage_procs["align"].stop()
        stack.stage_procs["align"] = stack.start("align", [STUCK_AFTER], name="align-1",
                                                 metrics_port=stack.ports["align"])


def test_sigkill_segment_reconstruct_and_a_coordinator_mid_survey_same_inventory(stack, survey, reference, tmp_path):
    """Workers and (with two coordinators on PostgreSQL, #21) a coordinator die mid-survey: the other coordinator
    carries on with the same queue, and the survey ends with the same inventory, every task done once."""
    killed = {}

    def chaos(st):
        stages = {p.stage: p for p in st.stages}
        seg = stages["segment"]
        if "segment" not in killed and seg.tasks_done > 20:
            stack.stage_procs["segment"].signal(signal.SIGKILL)
            killed["segment"] = time.time()
            stack.stage_procs["segment"] = stack.start("segment", [STUCK_AFTER], name="segment-1",
                                                       metrics_port=stack.ports["segment"])
            rec = stack.stage_procs["reconstruct"]
            rec.signal(signal.SIGKILL)
            killed["reconstruct"] = time.time()
            stack.stage_procs["reconstruct"] = stack.start("reconstruct", [STUCK_AFTER], name="reconstruct-1",
                                                           metrics_port=stack.ports["reconstruct"])
            if len(stack.coordinators) > 1:
                stack.coordinators[0].signal(signal.SIGKILL)
                killed["coordinator"] = time.time()
            return True
        return False

    try:
        inv, st = run_survey(stack, survey, "bus-2", tmp_path, during=chaos)
    finally:
        if "coordinator" in killed:   # the module's other tests expect both again
            dead = stack.coordinators[0]
            stack.coordinator = stack.coordinators[0] = stack.start(
                "coordinator", list(dead.restart_args[1]), name="coordinator-r", metrics_port=stack.ports["coordinator"])
    assert killed, "the survey finished before the faults could be injected"
    assert same_inventory(inv, reference)
    # each task once: the stages' task counts are the DAG's, all done, none failed
    by_stage = {p.stage: p for p in st.stages}
    assert by_stage["segment"].tasks_total == 18 * by_stage["split"].tasks_total
    assert by_stage["reconstruct"].tasks_total == sfm_tasks(by_stage["split"].tasks_total)
    assert all(p.tasks_done == p.tasks_total and not p.tasks_failed for p in st.stages), st.stages


@pytest.mark.skipif(shutil.which("prometheus") is None, reason="prometheus not installed")
def test_real_prometheus_scrapes_the_stack(stack, tmp_path):
    port = free_port()
    targets = [f"127.0.0.1:{p}" for p in stack.ports.values()]
    cfg = tmp_path / "prometheus.yml"
    cfg.write_text(json.dumps({"global": {"scrape_interval": "1s"},
                               "scrape_configs": [{"job_name": "firebim", "static_configs": [{"targets": targets}]}]}))
    proc = subprocess.Popen(["prometheus", f"--config.file={cfg}", f"--storage.tsdb.path={tmp_path / 'tsdb'}",
                             f"--web.listen-address=127.0.0.1:{port}"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        def query(q):
            url = f"http://127.0.0.1:{port}/api/v1/query?query={urllib.parse.quote(q)}"
            with urllib.request.urlopen(url, timeout=5) as r:
                return json.loads(r.read())["data"]["result"]
        deadline = time.time() + 30
        depth = lat = []
        while time.time() < deadline:
            try:
                depth = query('firebim_coordinator_queue_depth_tasks{stage="segment"}')
                lat = query("firebim_segment_task_duration_seconds_count")
                if depth and lat:
                    break
            except OSError:
                pass
            time.sleep(1)
        assert depth and lat
        # what Prometheus stored is what the worker exports
        from .busutil import metric_value
        direct = metric_value(scrape(stack.ports["segment"]), "firebim_segment_task_duration_seconds_count")
        assert abs(float(lat[0]["value"][1]) - direct) <= 2
    finally:
        proc.terminate()
        proc.wait(10)


@pytest.mark.slow   # ~40 s: `make test-all` (the default run stays under 15 minutes; video ingest itself: test_ingest_segment)
def test_video_and_frames_give_the_same_inventory(survey, tmp_path, monkeypatch):
    """The same walk as video.mp4 and as its frames: same assets, positions within 5 cm. Recognition is
    the ground truth here (services/world/oracle_segment.py): with the bundled weak model, detections
    near its score threshold flip between the JPEG frames and their H.264-decoded copies, which would
    test the model, not ingest; every other stage is the real one."""
    from firebim.runner import build_request, run_in_process
    from firebim.world import oracle_segment
    from firebim.world.synth import write_video
    frames = sorted((survey / "frames").glob("*.jpg"))
    index = {}
    for k, p in enumerate(frames):   # ingest names sampled video frames frame_00000.jpg, ...
        entry = [str(survey / "instances" / (p.stem + ".png")), str(survey / "gt.json")]
        index[p.name] = index[f"frame_{k:05d}.jpg"] = entry
    (tmp_path / "oracle.json").write_text(json.dumps(index))
    monkeypatch.setenv("FIREBIM_ORACLE_INDEX", str(tmp_path / "oracle.json"))
    oracle = {"segment": oracle_segment.SPEC}
    video = tmp_path / "walk.mp4"
    write_video(survey / "frames", video, fps=3.0)
    invs = {}
    for name, src, ctl in (("frames", dict(frames=survey / "frames"), survey / "control_frames.csv"),
                           ("video", dict(video=video), _renamed_control(survey, tmp_path))):
        st = run_in_process(lambda store: build_request(store, name, src.get("frames"), src.get("video"),
                                                        survey / "model.ifc", 1.6, ctl),
                            str(tmp_path / name), handlers=oracle)
        assert st.outcome.inventory_json.sha256, st.failure.message
        invs[name] = json.loads((tmp_path / name / "inventory.json").read_text())["assets"]
    assert len(invs["frames"]) >= 6
    assert same_inventory(invs["video"], invs["frames"], tol_m=0.05), invs


def _renamed_control(survey, tmp_path):
    """Video frames are named frame_00000.jpg... by ingest: the same control frames under those names."""
    lines = (survey / "control_frames.csv").read_text().splitlines()
    out = [lines[0]] + [f"frame_{int(l.split(',')[0][6:10]):05d}.jpg," + l.split(",", 1)[1] for l in lines[1:]]
    p = tmp_path / "control_video.csv"
    p.write_text("\n".join(out) + "\n")
    return p


def test_person_suppression_removes_detections_on_the_surveyor(survey):
    """Asset detections overlapping the rendered surveyor, before and after the person masks are applied
    (a low score threshold makes the model's confusions on the surveyor visible; a better model makes fewer,
    so their number is not asserted, only that suppression never adds any and at least halves them where
    there are enough to judge (the session-8 model makes 2), and that with the production defaults, the nadir
    cone included, none is left; the suppression itself is tested with a stub model in test_ingest_segment)."""
    import cv2
    from firebim.segment.stage import SegmentModel, SegmentParams, segment_face
    from firebim.split.stage import Layout, faces, forward_maps
    model = SegmentModel(DEFAULT_MODEL, SegmentParams(score_threshold=0.05, nadir_cone_deg=0))
    production = SegmentModel(DEFAULT_MODEL, SegmentParams(score_threshold=0.05))
    before = after = left = covered = surveyor = 0
    for fp in sorted((survey / "frames").glob("*.jpg"))[:6]:
        img = cv2.imread(str(fp))
        inst = cv2.imread(str(survey / "instances" / fp.name.replace(".jpg", ".png")), cv2.IMREAD_UNCHANGED)
        h, w = inst.shape
        for f in faces(Layout()):
            mx, my = forward_maps(w, h, f)
            person = cv2.remap(inst, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_WRAP) == 65535
            if person.sum() < 500:
                continue
            face = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            r = segment_face(model, face, f.pitch_deg, f.yaw_deg)
            before += sum(int((d.mask & person).sum() > 20) for d in r.raw if d.class_name != "person")
            after += sum(int((d.mask & person).sum() > 20) for d in r.detections)
            masks = [d.mask for d in r.raw if d.class_name == "person" and d.score > model.params.person_threshold]
            covered += int((np.logical_or.reduce(masks) & person).sum()) if masks else 0
            surveyor += int(person.sum())
            left += sum(int((d.mask & person).sum() > 20)
                        for d in segment_face(production, face, f.pitch_deg, f.yaw_deg).detections)
    print(f"surveyor pixels under the model's person masks: {covered / max(surveyor, 1):.0%}; asset detections "
          f"on the surveyor: {before} before, {after} after person suppression, {left} with the nadir cone too")
    assert surveyor > 0
    assert after <= before and (before < 6 or after <= before // 2) and left == 0


class HostsBus:
    """The services on separate hosts (Hosts: network namespaces), for run_survey: the test's own session is a
    submitter on the client host's link."""

    def __init__(self, tmp: pathlib.Path, hosts: Hosts, certs: pathlib.Path, port: int):
        self.tmp, self.hosts, self.certs, self.port = tmp, hosts, certs, port
        self.stage_procs: dict[str, Proc] = {}
        self.procs: list[Proc] = []

    def start(self, host: str, stage: str, sets: list[str], name: str) -> Proc:
        link = "0.0.0.0" if host == "router" else self.hosts.router_ip[host]
        endpoint = f"tls/{link}:{self.port}"
        bus_sets = [f'bus.listen=["{endpoint}"]'] if host == "router" else [f'bus.connect=["{endpoint}"]']
        args = self.hosts.prefix(host) + [sys.executable, "-m", "firebim.cli", "serve", stage]
        for x in bus_sets + [f"bus.certs={self.certs}"] + sets:
            args += ["--set", x]
        proc = Proc(name, args, str(self.tmp / f"{name}.log"), dict(os.environ, PYTHONPATH=str(ROOT)))
        self.procs.append(proc)
        return proc

    def session(self, identity: str = "submitter"):
        from firebim.runtime.bus import open_session
        from firebim.runtime.config import BusConfig
        return open_session(BusConfig(mode="client", connect=[f"tls/{self.hosts.router_ip['client']}:{self.port}"],
                                      certs=str(self.certs), identity=identity))

    def restart_stuck(self) -> list:
        return []

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


@pytest.mark.slow   # ~2-3 min: `make test-all` or `make test-hosts` (the default run stays under 15 minutes)
def test_a_survey_across_three_hosts_each_service_on_its_own_identity(survey, reference, tmp_path):
    """#19: the router, the coordinator and the nine stage workers on three hosts (network namespaces joined by
    veth links, made here), every link mutual TLS, every service on its own certificate, the router's access
    rules on: the smoke survey gives the in-process inventory."""
    from firebim.runtime import security
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    try:
        hosts = Hosts(["coordinator", "workers"])
    except OSError as exc:
        pytest.skip(f"network namespaces are not available here: {exc}")
    bus = None
    try:
        certs = tmp_path / "certs"
        security.make_certs(certs, hosts=security.DEFAULT_HOSTS + tuple(hosts.router_ip.values()))
        bus = HostsBus(tmp_path, hosts, certs, 7447)
        bus.start("router", "router", [], "router")
        bus.start("coordinator", "coordinator", [f"queue.db_path={tmp_path}/coordinator/queue.sqlite",
                                                 f"store.root={tmp_path}/store", "queue.lease_s=20"], "coordinator")
        for s in STAGES:
            bus.stage_procs[s] = bus.start("workers", s, [STUCK_AFTER, f"store.root={tmp_path}/cache-{s}",
                                                          f"worker_id={s}-0"], f"{s}-0")
        # separate hosts indeed: the coordinator's host has no route to the workers' host, only to the router
        probe = ("import socket, sys\ntry:\n    socket.create_connection((sys.argv[1], 7447), 2)\n"
                 "except OSError as e:\n    print(e.errno)")
        reach = subprocess.run(hosts.prefix("coordinator") + [sys.executable, "-c", probe, hosts.host_ip["workers"]],
                               capture_output=True, text=True)
        import errno
        assert reach.stdout.strip() == str(errno.ENETUNREACH), (reach.stdout, reach.stderr)
        (tmp_path / "out").mkdir()
        inv, st = run_survey(bus, survey, "hosts-1", tmp_path / "out", timeout=900)
        assert reference and same_inventory(inv, reference)
        assert "mutual TLS, access rules on" in bus.procs[0].output()
    finally:
        if bus is not None:
            bus.close()
        hosts.close()
