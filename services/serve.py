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


def run_router(cfg) -> int:
    from firebim.runtime.bus import open_router
    from firebim.runtime.config import BusConfig

    stop = lifecycle.install_stop_event()
    bus = BusConfig(mode="router", connect=[], listen=cfg.bus.listen or ["tcp/127.0.0.1:7447"])
    session = open_router(bus)
    log.info("router listening on %s", ", ".join(bus.listen))
    metrics = ServiceMetrics("router")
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
        if stage not in ("router", "coordinator", "portfolio"):
            spec = stage_spec(stage, handler)
    except (config_mod.ConfigError, ImportError, AttributeError) as exc:
        print(f"firebim serve {stage}: invalid configuration: {exc}", file=sys.stderr)
        return 2
    if validate_only:
        print(f"configuration for {stage} is valid")
        return 0
    logs.setup(stage, cfg.log_level)
    if stage == "router":
        return run_router(cfg)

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
