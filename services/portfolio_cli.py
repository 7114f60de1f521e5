"""`firebim buildings`, `firebim portfolio`, `firebim survey show`: the portfolio from the command line.

They open the portfolio database directly (the `portfolio.db` of --config / FIREBIM__PORTFOLIO__DB, or
--db), so they work whether or not the stack runs; a PostgreSQL URL makes them work from any host.
"""
from __future__ import annotations

import datetime as dt
import json
import pathlib
import sys
from collections import Counter

from firebim.runtime.config import ConfigError, PortfolioConfig, load
from firebim.stack import home, register_add_control

# Every `firebim` process imports this module to build its command line: the store (ifcopenshell) and the change
# history (scipy.optimize, 0.4 s) are imported by the subcommands that use them.


def _store(a, create: bool = False):
    """The portfolio store; only `buildings add` (create=True) may create the database."""
    from firebim.portfolio.db import DatabaseError
    from firebim.portfolio.store import PortfolioStore
    try:
        cfg = load(a.config)
    except ConfigError as exc:
        raise SystemExit(f"firebim: invalid configuration: {exc}")
    # unconfigured paths follow the local stack's home ($FIREBIM_HOME), as `firebim up --portfolio` does
    default = PortfolioConfig()
    if cfg.portfolio.db == default.db:
        cfg.portfolio.db = str(home() / "portfolio.sqlite")
    if cfg.portfolio.inbox == default.inbox:
        cfg.portfolio.inbox = str(home() / "inbox")
    try:
        return PortfolioStore(a.db or cfg.portfolio.db, create=create), cfg
    except DatabaseError as exc:
        raise SystemExit(f"firebim: {exc}")


def _date(t) -> str:
    return dt.datetime.fromtimestamp(t, dt.timezone.utc).strftime("%Y-%m-%d %H:%M") if t else "-"


def _common(p) -> None:
    p.add_argument("--db", help="portfolio database: SQLite file or postgresql:// URL (default: config portfolio.db)")
    p.add_argument("--config", help="YAML config file")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def register(sub) -> None:
    b = sub.add_parser("buildings", help="the buildings of the portfolio (add, list, show)",
                       description="Buildings: id (also the name of its inbox folder), name, IFC model "
                                   "(versioned: each survey's enriched model becomes the next version), "
                                   "survey interval.")
    bs = b.add_subparsers(dest="action", metavar="ACTION", required=True)
    p = bs.add_parser("add", help="add a building with its IFC model")
    p.add_argument("building_id", help="id: letters, digits, '.', '_', '-' (names the inbox folder)")
    p.add_argument("--ifc", required=True, help="the building's IFC model (must have storeys)")
    p.add_argument("--name", default="", help="display name (default: the id)")
    p.add_argument("--interval-days", type=float, default=90.0, help="days between surveys (default 90)")
    _common(p)
    p.set_defaults(func=_guard(_add))
    p = bs.add_parser("list", help="list the buildings")
    _common(p)
    p.set_defaults(func=_guard(_list))
    p = bs.add_parser("show", help="one building: models, surveys, schedule")
    p.add_argument("building_id")
    _common(p)
    p.set_defaults(func=_guard(_show))

    p = sub.add_parser("portfolio", help="portfolio status (per building: last survey, assets, changes, due date)",
                       description="`firebim portfolio status`: per building the last survey, its assets by class, "
                                   "its changes against the survey before (+added -removed ~moved ≠reclassified) "
                                   "and the due date; `firebim portfolio run` runs the intake loop in the "
                                   "foreground (as `firebim serve portfolio`).")
    ps = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = ps.add_parser("status", help="per-building table; exit 1 when a building is overdue")
    _common(q)
    q.set_defaults(func=_guard(_status))

    q = ps.add_parser("run", help="run the portfolio service in the foreground (= firebim serve portfolio)")
    q.add_argument("--config", help="YAML config file")
    q.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one config key")
    q.set_defaults(func=lambda a: __import__("firebim.serve", fromlist=["main"]).main(
        "portfolio", a.config, a.set))

    p = sub.add_parser("survey", help="surveys (show; add-control for one waiting for control frames)")
    ss = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    register_add_control(ss)
    q = ss.add_parser("show", help="one survey: state, timings, assets by class, change list")
    q.add_argument("survey_id")
    _common(q)
    q.set_defaults(func=_guard(_survey_show))


def _fail(exc) -> int:
    print(f"firebim: {exc}", file=sys.stderr)
    return 2


def _guard(fn):
    """Run a command; a PortfolioError (unknown building or survey, bad model) is exit 2 with its message."""
    def run(a) -> int:
        from firebim.portfolio.store import PortfolioError
        try:
            return fn(a)
        except PortfolioError as exc:
            return _fail(exc)
    return run


def _add(a) -> int:
    store, cfg = _store(a, create=True)
    path = pathlib.Path(a.ifc)
    if not path.is_file():
        return _fail(f"IFC model {path} does not exist")
    bld = store.add_building(a.building_id, a.name, path.read_bytes(), path.name, a.interval_days)
    inbox = pathlib.Path(cfg.portfolio.inbox) / bld.building_id
    inbox.mkdir(parents=True, exist_ok=True)
    storeys = store.models(bld.building_id)[0]["storeys"]
    print(f"added {bld.building_id} ({bld.name}): model v1 {path.name}, {len(storeys)} storey(s), "
          f"survey every {bld.interval_days:g} days; drop walks into {inbox}/")
    return 0


def _list(a) -> int:
    store, _ = _store(a)
    sched = {r["building_id"]: r for r in store.schedule()}
    rows = [{"building_id": b.building_id, "name": b.name, "interval_days": b.interval_days,
             "models": len(store.models(b.building_id)), "surveys": len(store.surveys(b.building_id)),
             "status": sched[b.building_id]["status"]} for b in store.buildings()]
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{'building':<16} {'name':<28} {'every':>6} {'models':>6} {'surveys':>7}  status")
    for r in rows:
        print(f"{r['building_id']:<16} {r['name'][:28]:<28} {r['interval_days']:>5g}d {r['models']:>6} "
              f"{r['surveys']:>7}  {r['status']}")
    return 0


def _show(a) -> int:
    from firebim.portfolio.history import summary
    store, _ = _store(a)
    b = store.building(a.building_id)
    sched = next(r for r in store.schedule() if r["building_id"] == b.building_id)
    surveys = store.surveys(b.building_id)
    doc = {"building": b.__dict__, "schedule": sched, "models": store.models(b.building_id),
           "surveys": [{k: v for k, v in s.as_dict().items() if k != "inventory"} for s in surveys],
           "uploads": store.uploads(b.building_id)}
    if a.json:
        print(json.dumps(doc, indent=1))
        return 0
    print(f"{b.building_id}: {b.name}, survey every {b.interval_days:g} days, {sched['status']} "
          f"(due {_date(sched['due'])})")
    for m in doc["models"]:
        src = f"from survey {m['survey_id']}" if m["survey_id"] else "as added"
        print(f"  model v{m['version']}: {m['file_name']} {src}, {_date(m['created'])}, "
              f"storeys {', '.join(s['name'] for s in m['storeys'])}")
    for s in surveys:
        print(f"  survey {s.survey_id}: {s.state}, {s.source_name}, finished {_date(s.finished)}, "
              f"{len(s.inventory)} assets, changes {summary(s.changes)}" + (f", {s.failure}" if s.failure else ""))
    for u in doc["uploads"]:
        if u["state"] in ("rejected",):
            print(f"  upload {u['name']}: rejected: {u['reason']}")
    return 0


def _status(a) -> int:
    from firebim.portfolio.history import summary
    store, _ = _store(a)
    rows = []
    for r in store.schedule():
        last = store.last_success(r["building_id"])
        running = [s.survey_id for s in store.surveys(r["building_id"], "submitted")]
        rows.append(r | {"assets_by_class": dict(Counter(x["class"] for x in last.inventory)) if last else {},
                         "changes": last.changes if last else {}, "running": running})
    if a.json:
        print(json.dumps(rows, indent=1))
    else:
        print(f"{'building':<14} {'last survey':<26} {'finished':<17} {'assets':>6}  {'changes':<14} "
              f"{'due':<17} status")
        for r in rows:
            n = sum(r["assets_by_class"].values())
            print(f"{r['building_id']:<14} {(r['last_survey'] or '-'):<26} {_date(r['last_finished']):<17} {n:>6}  "
                  f"{summary(r['changes']):<14} {_date(r['due']):<17} {r['status']}"
                  + (f" (running: {', '.join(r['running'])})" if r["running"] else ""))
            if r["assets_by_class"]:
                print("  " + ", ".join(f"{k} {v}" for k, v in sorted(r["assets_by_class"].items())))
    return 1 if any(r["overdue"] for r in rows) else 0


def _survey_show(a) -> int:
    from firebim.portfolio.history import summary
    store, _ = _store(a)
    s = store.survey(a.survey_id)
    if a.json:
        print(json.dumps(s.as_dict(), indent=1))
        return 0
    print(f"survey {s.survey_id} of {s.building_id}: {s.state}  (upload {s.source_name}, "
          f"content {s.content_sha256[:12]})")
    print(f"  submitted {_date(s.submitted)}, finished {_date(s.finished)}, model v{s.model_version_in} -> "
          f"{('v' + str(s.model_version_out)) if s.model_version_out else '-'}")
    if s.failure:
        print(f"  failed: {s.failure}")
    if s.stage_seconds:
        print("  busy seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in s.stage_seconds.items()))
    by = Counter(x["class"] for x in s.inventory)
    print(f"  {len(s.inventory)} assets: " + ", ".join(f"{k} {v}" for k, v in sorted(by.items())))
    if s.changes:
        prev = s.changes.get("previous_survey")
        print(f"  changes against {prev or 'the model as added'}: {summary(s.changes)}, "
              f"{s.changes.get('unchanged', 0)} unchanged")
        for kind in ("added", "removed", "moved"):
            for c in s.changes.get(kind, []):
                d = f" by {c['distance_m']:.2f} m" if kind == "moved" else ""
                print(f"    {kind:<12} {c['class']:<24} {c['asset_id']}{d}")
        for c in s.changes.get("reclassified", []):
            print(f"    {'reclassified':<12} {c['old_class']} -> {c['class']} ({c['asset_id']})")
    for n in s.notes:
        print(f"  note: {n}")
    return 0
