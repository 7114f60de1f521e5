"""Run one service process: the router, the coordinator, the portfolio service or a stage worker.

    firebim serve STAGE [--config FILE] [--set KEY=VALUE ...] [--validate-config]

Start-up order: config (strict), logs, signal handlers, metrics endpoint, bus
session, service. Shutdown is the reverse, and the process exits 0 after
SIGTERM/SIGINT once the task in hand is finished or handed back.
"""
from __future__ import annotations

import logging
import sys
import time

import yaml

from firebim.runtime import config as config_mod
from firebim.runtime import lifecycle, logs
from firebim.runtime.metrics import ServiceMetrics
from firebim.runtime.stage import stage_spec

log = logging.getLogger(__name__)


def parse_sets(sets: list[str]) -> dict:
    """`a.b=value` pairs (value parsed as YAML) into a nested mapping."""
    out: dict = {}
    for item in sets or []:
        key, sep, raw = item.partition("=")
        if not sep:
            raise config_mod.ConfigError(f"--set {item!r}: expected KEY=VALUE")
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return out


# Each role imports what it runs (function-local on purpose): a split worker does not load the cluster stage's open3d
# or the portfolio's IFC and database code.


def run_router(cfg) -> int:
    from prometheus_client import Counter

    from firebim.runtime import security
    from firebim.runtime.bus import enable_zenoh_log, open_router
    from firebim.runtime.config import BusConfig

    stop = lifecycle.install_stop_event()
    bus = BusConfig(mode="router", connect=[], listen=cfg.bus.listen or ["tcp/127.0.0.1:7447"], certs=cfg.bus.certs,
                    identity=cfg.bus.identity or "router", acl=cfg.bus.acl, acl_extra_stages=cfg.bus.acl_extra_stages)
    metrics = ServiceMetrics("router")
    secure = bus.uses_tls
    if secure and bus.acl:
        denied = Counter("firebim_router_denied_messages_total", "Messages the access rules refused, by the "
                         "sender's identity and the message kind", ["identity", "message"], registry=metrics.registry)
        security.DenialCounter(denied).start()
        enable_zenoh_log(security.ACL_LOG_FILTER)
    session = open_router(bus)
    log.info("router listening on %s%s", ", ".join(bus.listen),
             (" (mutual TLS, access rules " + ("on" if bus.acl else "OFF") + ")") if secure else
             " (plain TCP: no authentication, anyone who reaches it may do anything)")
    metrics.serve(cfg.metrics_port)
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def main(stage: str, config_path: str | None, sets: list[str], validate_only: bool = False,
         handler: str | None = None) -> int:
    try:
        overrides = parse_sets(sets)
        overrides.setdefault("name", stage)
        cfg = config_mod.load(config_path, overrides)
        if handler is None:  # a custom handler (--handler) owns its stage parameters
            from firebim.stageparams import validate as validate_stage
            validate_stage(cfg.stage, config_path)
        spec = stage_spec(stage, handler) if stage not in ("router", "coordinator", "portfolio") else None
    except (config_mod.ConfigError, ImportError, AttributeError) as exc:
        print(f"firebim serve {stage}: invalid configuration: {exc}", file=sys.stderr)
        return 2
    if validate_only:
        print(f"configuration for {stage} is valid")
        return 0
    logs.setup(stage, cfg.log_level)
    if not cfg.bus.identity:
        cfg.bus.identity = stage
    from firebim.runtime.security import SecurityError
    try:
        if stage == "router":
            return run_router(cfg)
        return _serve(stage, cfg, spec)
    except SecurityError as exc:
        log.error("%s cannot start: %s", stage, exc)
        return 2


def _serve(stage: str, cfg, spec) -> int:
    from firebim.runtime.bus import open_session

    stop = lifecycle.install_stop_event()
    if stage == "coordinator":
        from firebim.coordinator.service import Coordinator, CoordinatorMetrics
        metrics = CoordinatorMetrics()
    elif stage == "portfolio":
        from firebim.portfolio.service import Portfolio, PortfolioMetrics
        metrics = PortfolioMetrics()
    else:
        metrics = ServiceMetrics(stage)
    metrics.serve(cfg.metrics_port)
    session = open_session(cfg.bus, stop)
    if session is None:
        return 0
    t0 = time.monotonic()
    try:
        if stage == "coordinator":
            coord = Coordinator(cfg, session, metrics)
            try:
                coord.run(stop)
            finally:
                coord.close()
        elif stage == "portfolio":
            from firebim.portfolio.store import PortfolioError
            try:
                svc = Portfolio(cfg, session, metrics=metrics)
            except (PortfolioError, RuntimeError) as exc:
                log.error("portfolio cannot start: %s", exc)
                return 2
            try:
                svc.run(stop)
            finally:
                svc.close()
        else:
            from firebim.runtime.store import BusBlobStore
            from firebim.runtime.worker import Worker
            store = BusBlobStore(session, cfg.store.root, cfg.bus.request_timeout_s * 3)
            Worker(cfg, spec, session, metrics, store).run(stop)
    finally:
        session.close()
        log.info("%s exited cleanly after %.1fs", stage, time.monotonic() - t0)
    return 0
