"""Zenoh session and typed endpoints: the only module that touches Zenoh.

Facts this design rests on (DESIGN §4, measured with eclipse-zenoh 1.10.2):
callbacks run on one 256-slot thread, so every queryable here is read from a
FIFO channel by a thread of our own, never in a callback; `put` defaults to
congestion control DROP, so data goes with BLOCK; a message over the transport's
`max_message_size` is dropped silently, so every endpoint checks the payload
size itself and rejects it with an error the sender sees.
"""
from __future__ import annotations

import json
import logging
import threading
import time
from typing import Callable

import zenoh
from google.protobuf.message import DecodeError, Message

from . import keys, security
from .config import BusConfig
from .metrics import ServiceMetrics

log = logging.getLogger(__name__)


class BusError(RuntimeError):
    """A request over the bus failed."""


class BusTimeout(BusError):
    """No reply arrived in time (service down or overloaded)."""


class RemoteError(BusError):
    """The remote side answered with an error."""


class RejectedMessage(ValueError):
    """A received message was rejected (malformed or too large)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def session_config(cfg: BusConfig) -> zenoh.Config:
    """Zenoh config from ours: explicit endpoints, multicast scouting off; with tls/ endpoints mutual TLS on
    this process's identity (and, for a router, the access rules: runtime/security.py)."""
    conf = {
        "mode": cfg.mode,
        "connect": {"endpoints": list(cfg.connect)},
        "listen": {"endpoints": list(cfg.listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": True}},
        "transport": {"link": {"tx": {"batch_size": 65535}}},
    }
    if cfg.mode == "client":
        conf["connect"]["timeout_ms"] = -1
    if cfg.uses_tls:
        if not cfg.identity:
            raise BusError("a TLS session needs an identity (bus.identity)")
        security.check_certs(cfg.certs, cfg.identity)
        conf["transport"]["link"]["tls"] = security.tls_link(cfg.certs, cfg.identity)
        if cfg.mode == "router" and cfg.acl:
            conf["access_control"] = security.acl_config(cfg.acl_extra_stages)
    return zenoh.Config.from_json5(json.dumps(conf))


def open_session(cfg: BusConfig, stop: threading.Event | None = None,
                 report_every_s: float = 10.0) -> zenoh.Session | None:
    """Open a Zenoh session; always close it (a process with an open session never exits).

    A client waits for its router without limit (services may start before it), so with `stop` the
    wait runs in a helper thread: it is logged every `report_every_s`, and a stop request (SIGTERM)
    ends it; then None is returned."""
    conf = session_config(cfg)
    if stop is None:
        return zenoh.open(conf)
    box: dict = {}

    def connect():
        try:
            box["session"] = zenoh.open(conf)
        except Exception as exc:  # zenoh raises its own ZError
            box["error"] = exc

    t = threading.Thread(target=connect, daemon=True, name="zenoh-open")
    t.start()
    t0 = time.monotonic()
    last = t0
    while t.is_alive():
        t.join(0.2)
        if stop.is_set() and t.is_alive():
            log.warning("stopped while waiting for the Zenoh router at %s", ", ".join(cfg.connect))
            return None
        if t.is_alive() and time.monotonic() - last >= report_every_s:
            last = time.monotonic()
            log.warning("waiting for the Zenoh router at %s (%.0f s)", ", ".join(cfg.connect), last - t0)
    if "error" in box:
        raise BusError(f"cannot open a Zenoh session ({cfg.mode}, {', '.join(cfg.connect or cfg.listen)}): "
                       f"{box['error']}")
    return box["session"]


def enable_zenoh_log(spec: str) -> None:
    """Zenoh's own (Rust) log to stdout with this filter, e.g. security.ACL_LOG_FILTER (a RUST_LOG set in the
    environment wins)."""
    zenoh.init_log_from_env_or(spec)


def open_router(cfg: BusConfig) -> zenoh.Session:
    """The router's own session (mode router, listening on cfg.listen): it waits for nobody."""
    return zenoh.open(session_config(cfg))


class LivelinessWatch:
    """Liveliness tokens under a key expression appearing and going (those already there first):
    `recv()` blocks for the next change and returns (key, alive); it raises once the session is closed."""

    def __init__(self, session: zenoh.Session, key_expr: str, capacity: int = 1024):
        self._sub = session.liveliness().declare_subscriber(key_expr, zenoh.handlers.FifoChannel(capacity),
                                                            history=True)

    def recv(self) -> tuple[str, bool]:
        sample = self._sub.recv()
        return str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT

    def undeclare(self) -> None:
        self._sub.undeclare()


def decode(msg_type: type[Message], payload: bytes, max_bytes: int, what: str) -> Message:
    """Parse `payload` as `msg_type`, refusing oversized or malformed input."""
    if len(payload) > max_bytes:
        raise RejectedMessage("too_large", f"{what}: payload of {len(payload)} bytes exceeds "
                                           f"max_payload_bytes={max_bytes}")
    msg = msg_type()
    try:
        msg.ParseFromString(payload)
    except DecodeError as exc:
        raise RejectedMessage("malformed", f"{what}: not a valid {msg_type.DESCRIPTOR.full_name}: {exc}") from None
    return msg


class Client:
    """Typed request/reply client for one key expression."""

    def __init__(self, session: zenoh.Session, key: str, reply_type: type[Message],
                 timeout_s: float = 10.0, wait_for_server: bool = True):
        self.session = session
        self.key = key
        self.reply_type = reply_type
        self.timeout_s = timeout_s
        # False for callers with a retry loop of their own that must stay responsive (a worker's pull: it
        # checks for SIGTERM between tries)
        self.wait_for_server = wait_for_server

    def call_raw(self, payload: bytes, timeout_s: float | None = None) -> bytes:
        """Send a request and return the first reply. A query that no queryable matches returns at once with
        no reply (the service is starting, restarting or not running): it is sent again until the deadline,
        so a client started beside its services just waits for them. Requests are idempotent by design
        (content-addressed blobs, deterministic task and survey ids), so a repeat does no harm."""
        timeout = timeout_s or self.timeout_s
        t0 = time.monotonic()
        deadline = t0 + timeout
        reached = False  # a query lasted its whole timeout: something got it and did not answer
        while True:
            left = max(deadline - time.monotonic(), 0.05)
            ts = time.monotonic()
            replies = self.session.get(self.key, payload=payload, timeout=left,
                                       congestion_control=zenoh.CongestionControl.BLOCK,
                                       consolidation=zenoh.ConsolidationMode.NONE)
            # Consolidation NONE: the default (LATEST) holds every reply back until the
            # query is finalised, which turns each call into a full timeout.
            for reply in replies:
                if reply.ok is not None:
                    return reply.ok.payload.to_bytes()
                raise RemoteError(f"{self.key}: {reply.err.payload.to_bytes().decode(errors='replace')}")
            reached = reached or time.monotonic() - ts >= 0.9 * left
            if not self.wait_for_server or time.monotonic() + 0.2 >= deadline:
                break
            time.sleep(0.2)
        who = keys.server_of(self.key)
        if reached:
            raise BusTimeout(f"{self.key}: {who} did not reply within {timeout:.1f}s (overloaded or stuck?)")
        raise BusTimeout(f"{self.key}: {who} is not answering (nothing served this key for "
                         f"{time.monotonic() - t0:.1f}s: not running, still starting, or not reachable)")

    def call(self, request: Message | bytes, timeout_s: float | None = None) -> Message:
        payload = request if isinstance(request, bytes) else request.SerializeToString()
        data = self.call_raw(payload, timeout_s)
        reply = self.reply_type()
        reply.ParseFromString(data)
        return reply


class Server:
    """A queryable read from a FIFO channel by its own thread.

    `handler(key, request) -> reply message | bytes`. Malformed or oversized
    requests are answered with an error, logged and counted; the server keeps
    serving.
    """

    def __init__(self, session: zenoh.Session, key: str, request_type: type[Message] | None,
                 handler: Callable, metrics: ServiceMetrics, max_bytes: int,
                 name: str = ""):
        self.key = key
        self.request_type = request_type
        self.handler = handler
        self.metrics = metrics
        self.max_bytes = max_bytes
        self.name = name or key
        self.queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(1024), complete=True)
        self.thread = threading.Thread(target=self._run, name=f"srv:{self.name}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            try:
                query = self.queryable.recv()
            except zenoh.ZError:
                return
            except Exception:  # channel closed on undeclare
                return
            try:
                self._answer(query)
            finally:
                # Finalise the query now: the caller's get() ends only when the Query is dropped.
                query.drop()

    def _answer(self, query) -> None:
        key = str(query.key_expr)
        payload = query.payload.to_bytes() if query.payload is not None else b""
        self.metrics.payload_bytes.inc(len(payload))
        try:
            if self.request_type is None:
                if len(payload) > self.max_bytes:
                    raise RejectedMessage("too_large", f"{key}: payload of {len(payload)} bytes exceeds "
                                                       f"max_payload_bytes={self.max_bytes}")
                request = payload
            else:
                request = decode(self.request_type, payload, self.max_bytes, key)
        except RejectedMessage as exc:
            self.metrics.rejected.labels(exc.reason).inc()
            log.error("rejected message on %s: %s", key, exc)
            query.reply_err(str(exc).encode())
            return
        try:
            reply = self.handler(key, request)
        except Exception as exc:  # answer the caller with the reason, keep serving
            log.exception("handler for %s failed", key)
            query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            return
        if reply is None:
            query.reply_err(b"not found")
            return
        data = reply if isinstance(reply, bytes) else reply.SerializeToString()
        query.reply(query.key_expr, data, congestion_control=zenoh.CongestionControl.BLOCK)

    def close(self) -> None:
        # undeclare() while our thread blocks in recv() raises "Already borrowed";
        # closing the session ends the channel and the thread instead.
        pass


class Publisher:
    """Typed publisher on one key with congestion control BLOCK (DROP loses data)."""

    def __init__(self, session: zenoh.Session, key: str):
        self.pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)

    def put(self, msg: Message) -> None:
        self.pub.put(msg.SerializeToString())


def wait_for(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return predicate()
