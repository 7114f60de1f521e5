"""A first run that just works (issue #19): `firebim run` with no stack running starts one, waits until the
coordinator answers and reports the survey's outcome in one line; after the stack's processes were SIGKILLed
(the state file left behind, as after a crash or a reboot) it notices, starts them again and does the same.
Never a traceback, never a hang."""
from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

from .busutil import free_port

pytestmark = pytest.mark.bus


def _run(tmp_path, env) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "firebim.cli", "run", "--frames", str(tmp_path / "frames"),
                        "--ifc", str(tmp_path / "m.ifc"), "--out", str(tmp_path / "out")],
                       env=env, capture_output=True, text=True, timeout=120, cwd=os.getcwd())
    return r, time.monotonic() - t0


def test_run_with_no_stack_and_after_the_stack_was_killed(tmp_path):
    # frames of noise (they pass the checks at submission, and SfM finds nothing in them): the survey fails
    # in its reconstruction, seconds in, so the test is about the stack, not about the pipeline's speed
    import cv2
    import numpy as np

    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import load_scene
    (tmp_path / "frames").mkdir()
    for i in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"f{i}.jpg"),
                    np.random.default_rng(i).integers(0, 255, (256, 512, 3), np.uint8))
    root = pathlib.Path(__file__).resolve().parent.parent
    corridor_loop(load_scene(root / "scenes" / "smoke.yaml").building.generate, 0).write(str(tmp_path / "m.ifc"))
    home = tmp_path / "home"
    env = dict(os.environ, FIREBIM_HOME=str(home), FIREBIM_PORT=str(free_port()))
    try:
        r, took = _run(tmp_path, env)
        assert "starting the local stack" in r.stderr
        assert r.returncode == 1 and took < 60, (took, r.stderr[-2000:])
        assert "Traceback" not in r.stderr and "Errno" not in r.stderr, r.stderr[-2000:]
        assert r.stderr.count("SfM registered 0 of 3 frames") == 1  # the cause, in one line
        assert (tmp_path / "out" / "timings.json").is_file()

        state = json.loads((home / "stack.json").read_text())
        for p in state["procs"]:
            os.kill(p["pid"], signal.SIGKILL)
        time.sleep(0.5)
        r, took = _run(tmp_path, env)
        assert "left over from a crash or a reboot" in r.stderr, r.stderr[-2000:]
        assert r.returncode == 1 and took < 60, (took, r.stderr[-2000:])
        assert "Traceback" not in r.stderr and r.stderr.count("SfM registered 0 of 3 frames") == 1, r.stderr[-2000:]

        # status names the dead stack instead of hanging on its router
        for p in json.loads((home / "stack.json").read_text())["procs"]:
            os.kill(p["pid"], signal.SIGKILL)
        time.sleep(0.5)
        st = subprocess.run([sys.executable, "-m", "firebim.cli", "status"], env=env, capture_output=True,
                            text=True, timeout=30)
        assert st.returncode == 1 and "none of the stack's processes is running" in st.stdout, st.stdout
    finally:
        subprocess.run([sys.executable, "-m", "firebim.cli", "down"], env=env, capture_output=True, timeout=60)


def test_a_request_waits_for_a_service_that_is_starting_and_says_who_did_not_answer():
    import threading

    from firebim.v1 import survey_pb2

    from firebim.runtime import keys
    from firebim.runtime.bus import BusTimeout, Client, Server, open_session
    from firebim.runtime.config import BusConfig
    from firebim.runtime.metrics import ServiceMetrics

    port = free_port()
    with open_session(BusConfig(mode="peer", connect=[], listen=[f"tcp/127.0.0.1:{port}"])) as s:
        c = Client(s, keys.SURVEY_STATUS, survey_pb2.StatusReply, 1.5)
        t0 = time.monotonic()
        try:
            c.call(survey_pb2.StatusRequest())
            raise AssertionError("answered with nobody serving")
        except BusTimeout as exc:
            took = time.monotonic() - t0
            # it waited for the deadline (the old client gave up at once and said "no reply within 1.5s")
            assert 1.2 < took < 3.0, took
            assert "the coordinator is not answering" in str(exc) and keys.SURVEY_STATUS in str(exc)
        # a service that comes up while the client waits is answered, not reported as a timeout
        metrics = ServiceMetrics("test")
        threading.Timer(0.5, lambda: Server(s, keys.SURVEY_STATUS, survey_pb2.StatusRequest,
                                            lambda k, r: survey_pb2.StatusReply(), metrics, 1 << 20)).start()
        t0 = time.monotonic()
        assert isinstance(Client(s, keys.SURVEY_STATUS, survey_pb2.StatusReply, 5.0).call(
            survey_pb2.StatusRequest()), survey_pb2.StatusReply)
        assert 0.4 < time.monotonic() - t0 < 4.0
