"""`make bench-tls`: what mutual TLS and the router's access rules cost, against plain TCP, in the same run.

Starts a router and a coordinator as processes (`firebim serve`) twice on loopback: plain TCP with no
access control, then mutual TLS with the access rules on (as every deployment runs), and times from a
client process:
  - 4 MB blob puts (distinct content, so each is stored): MB/s, median of --puts;
  - small requests (survey status, ~50 bytes each way): round-trip ms, median of --requests;
  - with --survey, one smoke survey (the bus tests' small version: 11 frames of 1024x512, the bundled model,
    control frames) through the nine stage workers as processes: wall seconds from submission to success.
The two configurations alternate --repeat times so that machine noise hits both alike; the table gives the
median of the per-repeat medians and the TLS / plain ratio. Writes build/bench_tls.json.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import socket
import statistics
import subprocess
import sys
import tempfile
import time

from firebim.v1 import survey_pb2
from firebim.runtime import keys, security
from firebim.runtime.bus import BusError, Client, open_session
from firebim.runtime.config import BusConfig

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(stage: str, sets: list[str], log: pathlib.Path) -> subprocess.Popen:
    args = [sys.executable, "-m", "firebim.cli", "serve", stage]
    for s in sets:
        args += ["--set", s]
    return subprocess.Popen(args, stdout=open(log, "ab"), stderr=subprocess.STDOUT, cwd=ROOT)


def smoke_survey(tmp: pathlib.Path) -> pathlib.Path:
    from firebim.demo import control_frames
    from firebim.world.scene import quick_smoke
    from firebim.world.synth import synth
    d = tmp / "smoke"
    synth(quick_smoke(), d)
    control_frames(d)
    return d


def survey_seconds(session, survey: pathlib.Path, sid: str, cache: pathlib.Path, timeout_s: float = 1800) -> float:
    from firebim.runtime.surveys import status, submit
    t0 = time.perf_counter()
    submit(session, frames=survey / "frames", ifc=survey / "model.ifc", survey_id=sid, camera_height_m=1.6,
           control_frames=survey / "control_frames.csv", cache_root=cache)
    while time.perf_counter() - t0 < timeout_s:
        st = status(session, sid).surveys[0]
        if st.state == survey_pb2.SURVEY_STATE_SUCCEEDED:
            return time.perf_counter() - t0
        if st.state == survey_pb2.SURVEY_STATE_FAILED:
            raise BusError(f"survey {sid} failed: {st.failure.message}")
        time.sleep(0.5)
    raise BusError(f"survey {sid} did not finish in {timeout_s:.0f} s")


def run_once(tmp: pathlib.Path, secure: bool, puts: int, requests: int, blob_mb: int,
             survey: pathlib.Path | None = None) -> dict:
    port = _port()
    endpoint = f"tls/localhost:{port}" if secure else f"tcp/127.0.0.1:{port}"
    certs = tmp / "certs"
    common = [f"bus.certs={certs}"] if secure else []
    work = tmp / ("tls" if secure else "tcp") / str(time.time_ns())
    work.mkdir(parents=True)
    procs = [_serve("router", common + [f'bus.listen=["{endpoint}"]'], work / "router.log")]
    procs.append(_serve("coordinator", common + [f'bus.connect=["{endpoint}"]', f"queue.db_path={work}/q.sqlite",
                                                 f"store.root={work}/store"], work / "coordinator.log"))
    if survey is not None:
        for stage in keys.STAGES:
            procs.append(_serve(stage, common + [f'bus.connect=["{endpoint}"]', f"store.root={work}/cache-{stage}",
                                                 f"worker_id={stage}-0"], work / f"{stage}.log"))
    try:
        cfg = BusConfig(mode="client", connect=[endpoint], certs=str(certs) if secure else "",
                        identity=security.SUBMITTER if secure else "")
        with open_session(cfg) as s:
            status = Client(s, keys.SURVEY_STATUS, survey_pb2.StatusReply, 60.0)
            status.call(survey_pb2.StatusRequest(survey_id="-"))   # waits until the coordinator answers
            put = Client(s, keys.BLOB_PUT, survey_pb2.BlobPutReply, 60.0)
            rates = []
            for i in range(puts):
                data = os.urandom(16) + bytes(blob_mb * 2 ** 20 - 16)
                t0 = time.perf_counter()
                put.call_raw(data)
                rates.append(blob_mb / (time.perf_counter() - t0))
            rtts = []
            for i in range(requests):
                t0 = time.perf_counter()
                status.call(survey_pb2.StatusRequest(survey_id="-"))
                rtts.append(1000 * (time.perf_counter() - t0))
            out = {"put_mb_s": statistics.median(rates), "request_ms": statistics.median(rtts)}
            if survey is not None:
                out["survey_s"] = survey_seconds(s, survey, f"bench-{work.name}", work / "client")
        return out
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--puts", type=int, default=20, help="4 MB puts per run (default 20)")
    ap.add_argument("--requests", type=int, default=200, help="small requests per run (default 200)")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each configuration, alternated (default 3)")
    ap.add_argument("--blob-mb", type=int, default=4)
    ap.add_argument("--survey", action="store_true", help="also time one smoke survey per run (~2-4 min each)")
    ap.add_argument("--json", default=str(ROOT / "build" / "bench_tls.json"))
    a = ap.parse_args(argv)
    if min(a.puts, a.requests, a.repeat, a.blob_mb) < 1:
        print("bench_tls: --puts, --requests, --repeat and --blob-mb must be at least 1", file=sys.stderr)
        return 2
    runs: dict[str, list[dict]] = {"tcp": [], "tls": []}
    with tempfile.TemporaryDirectory(prefix="firebim-bench-tls-") as tmp:
        tmp = pathlib.Path(tmp)
        security.make_certs(tmp / "certs")
        survey = smoke_survey(tmp) if a.survey else None
        try:
            for r in range(a.repeat):
                for kind in ("tcp", "tls"):
                    runs[kind].append(run_once(tmp, kind == "tls", a.puts, a.requests, a.blob_mb, survey))
                    last = runs[kind][-1]
                    print(f"  run {r + 1}/{a.repeat} {kind}: {last['put_mb_s']:.0f} MB/s, {last['request_ms']:.2f} ms"
                          + (f", survey {last['survey_s']:.1f} s" if survey else ""), flush=True)
        except BusError as exc:
            print(f"bench_tls: {exc}", file=sys.stderr)
            return 1
    metrics = ("put_mb_s", "request_ms") + (("survey_s",) if a.survey else ())
    med = {k: {m: statistics.median(x[m] for x in v) for m in metrics} for k, v in runs.items()}
    print(f"\n{'':28s}{'plain TCP':>12s}{'mutual TLS + ACL':>18s}{'TLS / plain':>13s}")
    print(f"{f'{a.blob_mb} MB blob put, MB/s':28s}{med['tcp']['put_mb_s']:12.0f}{med['tls']['put_mb_s']:18.0f}"
          f"{med['tls']['put_mb_s'] / med['tcp']['put_mb_s']:13.2f}")
    print(f"{'status request, ms':28s}{med['tcp']['request_ms']:12.2f}{med['tls']['request_ms']:18.2f}"
          f"{med['tls']['request_ms'] / med['tcp']['request_ms']:13.2f}")
    if a.survey:
        print(f"{'smoke survey, s':28s}{med['tcp']['survey_s']:12.1f}{med['tls']['survey_s']:18.1f}"
              f"{med['tls']['survey_s'] / med['tcp']['survey_s']:13.2f}")
    pathlib.Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    pathlib.Path(a.json).write_text(json.dumps({"runs": runs, "median": med, "args": vars(a)}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
