"""Helpers for tests that run real Zenoh on loopback: a router, services as processes."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    def __init__(self, name: str, args: list[str], log_path: str, env: dict):
        self.name = name
        self.log_path = log_path
        self.log = open(log_path, "ab")
        self.p = subprocess.Popen(args, stdout=self.log, stderr=subprocess.STDOUT, env=env, cwd=ROOT)
        self.restart_args: tuple | None = None   # (stage, sets, handler, name, metrics_port) for LocalBus
        self.restarted = False                   # LocalBus.restart_stuck started a successor
        self.replaces: "Proc | None" = None      # the stuck process this one succeeded

    def signal(self, sig) -> None:
        self.p.send_signal(sig)

    def wait(self, timeout: float) -> int:
        return self.p.wait(timeout)

    def alive(self) -> bool:
        return self.p.poll() is None

    def output(self) -> str:
        self.log.flush()
        with open(self.log_path, "rb") as f:
            return f.read().decode(errors="replace")

    def stop(self) -> None:
        if self.alive():
            try:
                self.p.send_signal(signal.SIGCONT)
            except ProcessLookupError:
                pass
            self.p.terminate()
            try:
                self.p.wait(15)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self.log.close()


class LocalBus:
    """A router plus services on 127.0.0.1 with their own ports and folders; secure as deployed (mutual TLS,
    one identity per service, the router's access rules), unless `secure=False`. `stages`: test stages
    beyond the product's (e.g. "echo"), given worker identities and rules."""

    def __init__(self, tmp_path, extra_env: dict | None = None, secure: bool = True, stages: tuple = (),
                 router_metrics_port: int = 0):
        from firebim.runtime import security
        self.tmp = tmp_path
        self.port = free_port()
        self.secure = secure
        self.endpoint = f"tls/localhost:{self.port}" if secure else f"tcp/127.0.0.1:{self.port}"
        self.certs = tmp_path / "certs"
        if secure:
            security.make_certs(self.certs, security.IDENTITIES + tuple(stages))
        self.procs: list[Proc] = []
        self.env = dict(os.environ)
        self.env["PYTHONPATH"] = ROOT + os.pathsep + self.env.get("PYTHONPATH", "")
        self.env.update(extra_env or {})
        self.router = self.start("router", [f"bus.listen=[\"{self.endpoint}\"]"] +
                                 ([f"bus.acl_extra_stages={list(stages)}"] if stages else []),
                                 metrics_port=router_metrics_port)
        self._wait_port()

    def _wait_port(self) -> None:
        deadline = time.time() + 15
        while time.time() < deadline:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", self.port)) == 0:
                    return
            time.sleep(0.05)
        raise RuntimeError("router did not start:\n" + self.router.output())

    def common_sets(self) -> list[str]:
        return [f"bus.connect=[\"{self.endpoint}\"]",
                f"queue.db_path={self.tmp}/coordinator/queue.sqlite",
                f"store.root={self.tmp}/store"]

    def start(self, stage: str, sets: list[str] | None = None, handler: str | None = None,
              name: str | None = None, metrics_port: int = 0) -> Proc:
        name = name or f"{stage}-{len(self.procs)}"
        args = [sys.executable, "-m", "firebim.cli", "serve", stage]
        all_sets = ([f"bus.certs={self.certs}"] if self.secure else []) + list(sets or [])
        if stage != "router":
            all_sets = self.common_sets() + all_sets
            if stage != "coordinator":
                all_sets.append(f"store.root={self.tmp}/cache-{name}")
                all_sets.append(f"worker_id={name}")
        if metrics_port:
            all_sets.append(f"metrics_port={metrics_port}")
        for s in all_sets:
            args += ["--set", s]
        if handler:
            args += ["--handler", handler]
        proc = Proc(name, args, str(self.tmp / f"{name}.log"), self.env)
        proc.restart_args = (stage, sets, handler, name, metrics_port)
        self.procs.append(proc)
        return proc

    def restart_stuck(self) -> list[Proc]:
        """Start again (same stage, settings and port; log name + "-r") every process that exited
        because it was stuck in a task (worker.EXIT_STUCK): the restart policy of the deployment.
        Any other exit is left alone: tests that kill a service restart it themselves."""
        from firebim.runtime.worker import EXIT_STUCK
        out = []
        for proc in list(self.procs):
            if not proc.alive() and proc.p.returncode == EXIT_STUCK and not proc.restarted:
                proc.restarted = True
                stage, sets, handler, name, port = proc.restart_args
                out.append(self.start(stage, sets, handler, f"{name}-r", port))
                out[-1].replaces = proc
        return out

    def session(self, identity: str = "operator"):
        """A client session of the test itself, on `identity` (default operator: a submitter that may also
        enqueue raw tasks and read task results)."""
        from firebim.runtime.bus import open_session
        from firebim.runtime.config import BusConfig
        return open_session(BusConfig(mode="client", connect=[self.endpoint], certs=str(self.certs),
                                      identity=identity))

    def close(self) -> None:
        for p in reversed(self.procs):
            p.stop()


def scrape(port: int) -> str:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as r:
        return r.read().decode()


def metric_value(text: str, name: str, labels: str = "") -> float:
    """The value of one sample of a Prometheus text exposition (0 when absent); `labels` as `k="v",...`."""
    from prometheus_client.parser import text_string_to_metric_families
    want = dict(kv.split("=", 1) for kv in labels.split(",")) if labels else {}
    want = {k: v.strip('"') for k, v in want.items()}
    for fam in text_string_to_metric_families(text):
        for smp in fam.samples:
            if smp.name == name and (labels or not smp.labels) and all(smp.labels.get(k) == v for k, v in want.items()):
                return float(smp.value)
    return 0.0


def wait_coordinator(session, timeout_s: float = 30.0) -> None:
    """Block until the coordinator answers (a Zenoh get with no queryable returns at once)."""
    from firebim.v1 import survey_pb2
    from firebim.runtime import keys
    from firebim.runtime.bus import BusError, Client
    client = Client(session, keys.SURVEY_STATUS, survey_pb2.StatusReply, 2.0)
    deadline = time.time() + timeout_s
    while True:
        try:
            client.call(survey_pb2.StatusRequest(survey_id="-"))
            return
        except BusError:
            if time.time() > deadline:
                raise
            time.sleep(0.2)


class Hosts:
    """Separate network namespaces joined to a router namespace by veth links, one /30 each: several hosts
    on one machine (`ip netns`, root). `hosts[name]` is the address the router has on that host's link; the
    test process itself stays in the root namespace, linked like any other host ("client")."""

    def __init__(self, names: list[str], tag: str | None = None):
        self.tag = tag or f"fb{os.getpid() % 10000}"
        self.router_ns = f"{self.tag}-router"
        self.names = list(names)
        self.made: list[str] = []
        self.router_ip: dict[str, str] = {}
        self.host_ip: dict[str, str] = {}
        net = 200 + os.getpid() % 50
        try:
            self._ns(self.router_ns)
            for k, name in enumerate(["client"] + self.names):
                a, b = f"10.{net}.{k}.1", f"10.{net}.{k}.2"   # router side, host side
                ra, hb = f"{self.tag}r{k}", f"{self.tag}h{k}"
                self._ip("link", "add", ra, "type", "veth", "peer", "name", hb)
                self._ip("link", "set", ra, "netns", self.router_ns)
                self._ip("-n", self.router_ns, "addr", "add", f"{a}/30", "dev", ra)
                self._ip("-n", self.router_ns, "link", "set", ra, "up")
                if name != "client":
                    self._ns(self.ns(name))
                    self._ip("link", "set", hb, "netns", self.ns(name))
                    self._ip("-n", self.ns(name), "addr", "add", f"{b}/30", "dev", hb)
                    self._ip("-n", self.ns(name), "link", "set", hb, "up")
                else:
                    self._ip("addr", "add", f"{b}/30", "dev", hb)
                    self._ip("link", "set", hb, "up")
                self.router_ip[name], self.host_ip[name] = a, b
        except Exception:
            self.close()
            raise

    def ns(self, name: str) -> str:
        return f"{self.tag}-{name}"

    def _ns(self, name: str) -> None:
        self._ip("netns", "add", name)
        self.made.append(name)
        self._ip("-n", name, "link", "set", "lo", "up")

    @staticmethod
    def _ip(*args: str) -> None:
        out = subprocess.run(["ip", *args], capture_output=True, text=True)
        if out.returncode != 0:
            raise OSError(f"ip {' '.join(args)}: {out.stderr.strip()}")

    def prefix(self, name: str) -> list[str]:
        """Command prefix that runs a program on host `name` (the router's: "router")."""
        return ["ip", "netns", "exec", self.router_ns if name == "router" else self.ns(name)]

    def close(self) -> None:
        for name in reversed(self.made):   # deleting a namespace deletes its veth ends, and their peers
            subprocess.run(["ip", "netns", "del", name], capture_output=True)
        self.made.clear()
        subprocess.run(["ip", "link", "del", f"{self.tag}h0"], capture_output=True)
