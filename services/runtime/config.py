"""Strict service configuration: a YAML file plus environment overrides.

Every key has a typed default in the dataclasses below. Unknown keys are errors
that name the key path (and the file line), so a typo never silently falls back
to a default. Environment overrides use ``FIREBIM__SECTION__KEY=value`` (the
value parsed as YAML, so lists and numbers work), e.g.
``FIREBIM__BUS__CONNECT='["tcp/10.0.0.5:7447"]'``.
"""
from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import typing
from dataclasses import dataclass, field

import yaml

from .sqldb import is_postgres

ENV_PREFIX = "FIREBIM__"


class ConfigError(ValueError):
    """Invalid configuration; the message names the key and the source."""


@dataclass
class BusConfig:
    # "client" connects to a router (the deployed default); "peer" for in-process tests.
    mode: str = "client"
    # Router endpoints to connect to. Explicit: multicast does not cross Docker networks.
    connect: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    # Endpoints to listen on (routers and peers only).
    listen: list[str] = field(default_factory=list)
    # Largest payload a service accepts; larger ones are rejected and counted
    # (Zenoh itself drops over-size messages silently).
    max_payload_bytes: int = 64 * 1024 * 1024
    # Seconds a request to another service waits for its reply.
    request_timeout_s: float = 10.0
    # Folder of the deployment's certificates (ca.pem, IDENTITY.pem, IDENTITY.key; `firebim certs init`):
    # needed by tls/ endpoints, which are mutual TLS (runtime/security.py).
    certs: str = ""
    # The name this process's certificate carries, which the router's access rules know it by (default: the
    # service's stage, e.g. segment; client commands: submitter).
    identity: str = ""
    # Routers only: enforce the access rules (each identity only its own job) on TLS links.
    acl: bool = True
    # Routers only: stage names beyond the product's whose workers the access rules let pull, renew and
    # acknowledge their own tasks (a custom stage served with --handler; its certificate's name is the stage).
    acl_extra_stages: list[str] = field(default_factory=list)

    @property
    def uses_tls(self) -> bool:
        """Any endpoint is tls/: the session is mutual TLS on this process's identity."""
        return any(str(e).startswith("tls/") for e in (*self.connect, *self.listen))


@dataclass
class QueueConfig:
    # SQLite file of the durable queue and survey state (coordinator only).
    db_path: str = ".firebim/coordinator/queue.sqlite"
    # A postgresql:// URL (libpq syntax) instead: one queue that several coordinators serve at once, any of which
    # may stop or die (their store.root then a volume they share). Empty: the SQLite file at db_path.
    url: str = ""
    # Seconds a leased task stays with a worker before it is redelivered.
    lease_s: float = 10.0
    # Deliveries before a task is failed as poison.
    max_attempts: int = 5
    # Times a task may be handed back unfinished (a worker's RELEASED: shutting down, a bus error) before it fails.
    max_releases: int = 20
    # Seconds between lease-expiry sweeps.
    sweep_interval_s: float = 0.5
    # Seconds between refreshes of the queue gauges (counting the queued tasks is an index scan: ~14 ms at
    # 200,000 queued, so not on every sweep).
    metrics_interval_s: float = 2.0
    # Seconds after a restart before leases of workers with no liveliness token are reclaimed.
    liveliness_grace_s: float = 2.0


@dataclass
class WorkerConfig:
    # Tasks leased per pull (bounded in-flight per worker).
    max_in_flight: int = 1
    # Seconds to sleep when a pull returns nothing.
    idle_poll_s: float = 0.2
    # Seconds SIGTERM waits for the task in hand before handing it back.
    shutdown_grace_s: float = 7.0
    # Seconds a worker keeps retrying an ack before leaving the task to lease expiry.
    ack_retry_s: float = 60.0
    # Seconds one task may run before the worker is judged stuck (a native call that never returns
    # keeps renewing its lease from the loop): it logs every thread's stack and exits with
    # EXIT_STUCK without confirming, so the task is redelivered as a counted attempt and the
    # process's supervisor (compose restart policy, Kubernetes, or the local stack's heal while
    # `firebim run`/`demo`/`wait` poll) starts a fresh one. -1 = the stage's own limit
    # (StageSpec.task_timeout_s: 1 h for a frame's or a face's task, 12 h for a survey's), 0 = none.
    task_timeout_s: float = -1.0


@dataclass
class StoreConfig:
    # Folder of the content-addressed blob store (coordinator) or cache (workers).
    root: str = ".firebim/store"


@dataclass
class PortfolioConfig:
    # Portfolio database: a SQLite file path (embedded, the default) or a postgresql:// URL.
    db: str = ".firebim/portfolio.sqlite"
    # Inbox: one folder per building id; uploads dropped there become surveys.
    inbox: str = ".firebim/inbox"
    # Where each finished survey's files (enriched.ifc, inventory.json, changes.json, report.html) go.
    results: str = ".firebim/portfolio/surveys"
    # Seconds an upload must stay unchanged before it is taken (a copy in progress is left alone).
    settle_s: float = 5.0
    # Seconds between inbox scans and survey polls.
    poll_s: float = 2.0
    # Fewest usable frames an upload must have.
    min_frames: int = 3
    # Hours a survey may run before the portfolio gives up on it and marks it failed.
    survey_timeout_h: float = 12.0


@dataclass
class ServiceConfig:
    # Service (stage) name; set by the launcher.
    name: str = ""
    # Unique worker id; empty = hostname-pid.
    worker_id: str = ""
    # Port of the Prometheus /metrics endpoint; 0 disables it.
    metrics_port: int = 0
    # Log level name.
    log_level: str = "INFO"
    bus: BusConfig = field(default_factory=BusConfig)
    queue: QueueConfig = field(default_factory=QueueConfig)
    worker: WorkerConfig = field(default_factory=WorkerConfig)
    store: StoreConfig = field(default_factory=StoreConfig)
    portfolio: PortfolioConfig = field(default_factory=PortfolioConfig)
    # Stage parameters, validated by each stage's own dataclass.
    stage: dict = field(default_factory=dict)


def _line_of(node_map: dict, path: tuple) -> str:
    line = node_map.get(path)
    return f" (line {line})" if line else ""


def _key_lines(text: str) -> dict:
    """Map key paths to their 1-based line numbers in a YAML document."""
    lines: dict = {}

    def walk(node, prefix):
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                path = prefix + (k.value,)
                lines[path] = k.start_mark.line + 1
                walk(v, path)

    root = yaml.compose(text)
    if root is not None:
        walk(root, ())
    return lines


def _coerce(tp, value, where: str):
    origin = typing.get_origin(tp)
    if tp is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        (inner,) = typing.get_args(tp)
        return [_coerce(inner, v, where) for v in value]
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return value
    if tp in (int, float, str, bool) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {value!r}")
    if tp is int and isinstance(value, bool):
        raise ConfigError(f"{where}: expected int, got {value!r}")
    return value


def build(cls, data: dict, source: str = "config", lines: dict | None = None, prefix: tuple = ()):
    """Build dataclass `cls` from a mapping; unknown keys raise ConfigError."""
    lines = lines or {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: {'.'.join(prefix) or 'top level'} must be a mapping")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        k = unknown[0]
        path = prefix + (k,)
        raise ConfigError(f"{source}{_line_of(lines, path)}: unknown key {'.'.join(path)!r}; "
                          f"known keys here: {', '.join(sorted(names))}")
    kwargs = {}
    for k, v in data.items():
        tp = hints[k]
        path = prefix + (k,)
        where = f"{source}{_line_of(lines, path)}: {'.'.join(path)}"
        if dataclasses.is_dataclass(tp):
            kwargs[k] = build(tp, v, source, lines, path)
        else:
            kwargs[k] = _coerce(tp, v, where)
    return cls(**kwargs)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def env_overrides(environ: typing.Mapping[str, str] | None = None) -> dict:
    """Nested mapping from FIREBIM__A__B=value variables. FIREBIM__A__B_FILE=PATH sets a.b to the file's
    text (stripped), the way container secrets are passed (e.g. the portfolio's database URL with its
    password: FIREBIM__PORTFOLIO__DB_FILE=/run/secrets/portfolio-db-url), so no secret sits in the environment."""
    environ = os.environ if environ is None else environ
    out: dict = {}
    for key, raw in environ.items():
        if not key.startswith(ENV_PREFIX):
            continue
        if key.endswith("_FILE"):
            try:
                raw = pathlib.Path(raw).read_text().strip()
            except OSError as exc:
                raise ConfigError(f"environment {key}: {raw}: {exc.strerror}") from None
            key = key[:-len("_FILE")]
        parts = [p.lower() for p in key[len(ENV_PREFIX):].split("__") if p]
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        try:
            node[parts[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"environment {key}: not valid YAML: {exc}") from None
    return out


def load(path: str | os.PathLike | None = None, overrides: dict | None = None,
         environ: typing.Mapping[str, str] | None = None, cls=ServiceConfig):
    """Load config from an optional YAML file, environment and explicit overrides."""
    data: dict = {}
    lines: dict = {}
    source = "overrides (--set/environment)"
    if path:
        p = pathlib.Path(path)
        try:
            text = p.read_text()
        except OSError as exc:
            raise ConfigError(f"config file {p}: {exc.strerror}") from None
        try:
            data = yaml.safe_load(text) or {}
            lines = _key_lines(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"config file {p}: not valid YAML: {exc}") from None
        source = str(p)
    env = env_overrides(environ)
    if env:
        data = _merge(data, env)
    if overrides:
        data = _merge(data, overrides)
    cfg = build(cls, data, source, lines)
    check_values(cfg, source, lines)
    return cfg


# Values a key must satisfy beyond its type (checked at load, so --validate-config catches what start-up would).
_POSITIVE = {"lease_s", "sweep_interval_s", "metrics_interval_s", "liveliness_grace_s", "idle_poll_s",
             "request_timeout_s", "max_payload_bytes", "max_attempts", "max_releases", "max_in_flight", "poll_s",
             "survey_timeout_h", "ack_retry_s"}
_NON_NEGATIVE = {"shutdown_grace_s", "settle_s", "min_frames"}
_LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
_ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")


def check_values(cfg, source: str = "config", lines: dict | None = None, prefix: tuple = ()) -> None:
    """Ranges a typed key must also satisfy: finite numbers, positive durations and counts, a port, a log
    level, Zenoh endpoints; ConfigError naming the key (and its line)."""
    lines = lines or {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        path = prefix + (f.name,)
        where = f"{source}{_line_of(lines, path)}: {'.'.join(path)}"
        if dataclasses.is_dataclass(v):
            check_values(v, source, lines, path)
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{where}: {v!r} is not a finite number")
        if f.name in _POSITIVE and v <= 0:
            raise ConfigError(f"{where}: must be positive, got {v!r}")
        if f.name in _NON_NEGATIVE and v < 0:
            raise ConfigError(f"{where}: must not be negative, got {v!r}")
        if f.name == "metrics_port" and not 0 <= v <= 65535:
            raise ConfigError(f"{where}: {v} is not a TCP port (0-65535; 0 disables /metrics)")
        if f.name == "log_level" and str(v).upper() not in _LOG_LEVELS:
            raise ConfigError(f"{where}: {v!r} is not a log level ({', '.join(_LOG_LEVELS)})")
        if path == ("queue", "url") and v and not is_postgres(v):
            raise ConfigError(f"{where}: {v!r} is not a postgresql:// URL (leave it empty for the SQLite file at "
                              f"queue.db_path)")
        if f.name in ("connect", "listen"):
            if any(str(e).startswith("tls/") for e in v) and not cfg.certs:
                raise ConfigError(f"{where}: a tls/ endpoint needs bus.certs, the certificates folder "
                                  f"(make one with `firebim certs init FOLDER`)")
            for e in v:
                proto, sep, addr = str(e).partition("/")
                if not sep or not addr or proto not in _ENDPOINT_PROTOCOLS:
                    raise ConfigError(f"{where}: {e!r} is not a Zenoh endpoint (PROTOCOL/ADDRESS, e.g. "
                                      f"tcp/127.0.0.1:7447)")


def as_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)
