"""The portfolio store: buildings with versioned IFC models, uploads, surveys, history and schedules.

Every state change is one transaction, so a crash leaves each upload and survey in a state the
portfolio service resumes from (see service.py). Times are Unix seconds.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import tempfile
import time

from firebim.runtime.ifcfile import IfcFileError, check_complete
from firebim.runtime.ifcmodel import storeys as storeys_by_elevation

from .db import Database

DAY_S = 86400.0
BUILDING_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

# upload states
PENDING, SUBMITTED, REJECTED, DUPLICATE = "pending", "submitted", "rejected", "duplicate"
# survey states
S_SUBMITTED, S_SUCCEEDED, S_FAILED = "submitted", "succeeded", "failed"
IN_FLIGHT = (S_SUBMITTED,)


class PortfolioError(ValueError):
    """A request the portfolio cannot satisfy; the message names the building, survey or file."""


def read_storeys(ifc_bytes: bytes, name: str) -> list[dict]:
    """Storeys (name, elevation in metres) of an IFC model; a model without storeys is refused."""
    import ifcopenshell
    with tempfile.NamedTemporaryFile(suffix=".ifc") as tmp:
        tmp.write(ifc_bytes)
        tmp.flush()
        try:
            check_complete(tmp.name, name)
            f = ifcopenshell.open(tmp.name)
        except IfcFileError as exc:
            raise PortfolioError(str(exc)) from None
        except (OSError, RuntimeError, ifcopenshell.Error) as exc:
            raise PortfolioError(f"{name}: not a readable IFC model ({exc})") from None
        # the elevation the bim-writer places assets at (the storey's placement, else its Elevation attribute)
        storeys = [{"name": s.Name or f"#{s.id()}", "elevation_m": round(z, 4)} for z, s in storeys_by_elevation(f)]
    if not storeys:
        raise PortfolioError(f"{name}: the model has no IfcBuildingStorey; firebim places assets in storeys")
    return sorted(storeys, key=lambda s: s["elevation_m"])


@dataclasses.dataclass
class Building:
    building_id: str
    name: str
    interval_days: float
    created: float


@dataclasses.dataclass
class Survey:
    survey_id: str
    building_id: str
    content_sha256: str
    source_name: str
    state: str
    model_version_in: int
    model_version_out: int | None
    submitted: float | None
    finished: float | None
    failure: str | None
    stage_seconds: dict
    inventory: list
    changes: dict
    notes: list

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


SURVEY_COLS = ("survey_id, building_id, content_sha256, source_name, state, model_version_in, model_version_out, "
               "submitted, finished, failure, stage_seconds, inventory, changes, notes")


UPLOAD_COLS = "building_id, content_sha256, name, path, state, reason, survey_id, arrived"


def _filter(building_id: str | None, state: str | None) -> tuple[str, tuple]:
    """` WHERE ...` for the optional building and state filters, and its arguments."""
    conds = [(c, v) for c, v in (("building_id=?", building_id), ("state=?", state)) if v]
    return (" WHERE " + " AND ".join(c for c, _ in conds) if conds else ""), tuple(v for _, v in conds)


def _survey(row) -> Survey:
    r = list(row)
    for i, empty in ((10, {}), (11, []), (12, {}), (13, [])):
        r[i] = json.loads(r[i]) if r[i] else empty
    return Survey(*r)


class PortfolioStore:
    def __init__(self, url: str, clock=time.time, create: bool = True):
        self.db = Database(url, create)
        self.clock = clock

    def close(self) -> None:
        self.db.close()

    # --- buildings and models ------------------------------------------------
    def add_building(self, building_id: str, name: str, ifc_bytes: bytes, ifc_name: str,
                     interval_days: float = 90.0) -> Building:
        if not BUILDING_ID.match(building_id or ""):
            raise PortfolioError(f"building id {building_id!r}: use 1-64 letters, digits, '.', '_' or '-' "
                                 "(it names the building's inbox folder)")
        if not interval_days > 0:
            raise PortfolioError(f"building {building_id}: survey interval must be > 0 days, got {interval_days}")
        storeys = read_storeys(ifc_bytes, ifc_name)
        now = self.clock()
        with self.db.transaction():
            if self.db.query("SELECT 1 FROM buildings WHERE building_id=?", (building_id,)):
                raise PortfolioError(f"building {building_id} already exists")
            self.db.execute("INSERT INTO buildings VALUES (?, ?, ?, ?)", (building_id, name or building_id,
                                                                          float(interval_days), now))
            self._add_model(building_id, 1, ifc_name, ifc_bytes, storeys, None, now)
        return Building(building_id, name or building_id, float(interval_days), now)

    def _add_model(self, building_id, version, file_name, data, storeys, survey_id, now) -> None:
        self.db.execute("INSERT INTO models VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (building_id, version, file_name, hashlib.sha256(data).hexdigest(), data,
                         json.dumps(storeys), survey_id, now))

    def building(self, building_id: str) -> Building:
        rows = self.db.query("SELECT building_id, name, interval_days, created FROM buildings WHERE building_id=?",
                             (building_id,))
        if not rows:
            raise PortfolioError(f"no building {building_id!r} (add it with `firebim buildings add`)")
        return Building(*rows[0])

    def buildings(self) -> list[Building]:
        return [Building(*r) for r in self.db.query(
            "SELECT building_id, name, interval_days, created FROM buildings ORDER BY building_id")]

    def models(self, building_id: str) -> list[dict]:
        rows = self.db.query("SELECT version, file_name, sha256, storeys, survey_id, created FROM models "
                             "WHERE building_id=? ORDER BY version", (building_id,))
        return [{"version": v, "file_name": fn, "sha256": sha, "storeys": json.loads(st), "survey_id": sid,
                 "created": c} for v, fn, sha, st, sid, c in rows]

    def latest_version(self, building_id: str) -> int:
        """The current model version (without reading the model)."""
        (v,), = self.db.query("SELECT MAX(version) FROM models WHERE building_id=?", (building_id,))
        if v is None:
            raise PortfolioError(f"building {building_id!r}: no model")
        return int(v)

    def latest_model(self, building_id: str) -> tuple[int, str, bytes]:
        """(version, file name, bytes) of the building's current model."""
        return self.model_version(building_id)

    def model_version(self, building_id: str, version: int | None = None) -> tuple[int, str, bytes]:
        """(version, file name, bytes) of one model version (default: the latest)."""
        q = "SELECT version, file_name, data FROM models WHERE building_id=?"
        rows = self.db.query(q + " ORDER BY version DESC LIMIT 1", (building_id,)) if version is None else \
            self.db.query(q + " AND version=?", (building_id, version))
        if not rows:
            raise PortfolioError(f"building {building_id!r}: no model" + (f" version {version}" if version else ""))
        v, fn, data = rows[0]
        return v, fn, bytes(data)

    # --- uploads ------------------------------------------------------------------
    def upload(self, building_id: str, sha: str) -> dict | None:
        rows = self.db.query(f"SELECT {UPLOAD_COLS} FROM uploads WHERE building_id=? AND content_sha256=?",
                             (building_id, sha))
        return dict(zip(UPLOAD_COLS.split(", "), rows[0])) if rows else None

    def record_upload(self, building_id: str, sha: str, name: str, path: str, state: str,
                      reason: str | None = None) -> bool:
        """Record an upload once per (building, content); False if that content was seen before."""
        n = self.db.execute("INSERT INTO uploads VALUES (?, ?, ?, ?, ?, ?, NULL, ?) "
                            "ON CONFLICT (building_id, content_sha256) DO NOTHING",
                            (building_id, sha, name, path, state, reason, self.clock()))
        return n == 1

    def uploads(self, building_id: str | None = None, state: str | None = None) -> list[dict]:
        where, args = _filter(building_id, state)
        return [dict(zip(UPLOAD_COLS.split(", "), r))
                for r in self.db.query(f"SELECT {UPLOAD_COLS} FROM uploads{where} ORDER BY arrived, name", args)]

    # --- surveys -------------------------------------------------------------------
    def start_survey(self, survey_id: str, building_id: str, sha: str, source_name: str, model_version: int) -> None:
        """The upload is submitted as `survey_id` (idempotent: a retry after a crash is a no-op)."""
        with self.db.transaction():
            self.db.execute(f"INSERT INTO surveys ({SURVEY_COLS}) VALUES (?, ?, ?, ?, ?, ?, NULL, ?, NULL, NULL, "
                            "NULL, NULL, NULL, NULL) ON CONFLICT (survey_id) DO NOTHING",
                            (survey_id, building_id, sha, source_name, S_SUBMITTED, model_version, self.clock()))
            self.db.execute("UPDATE uploads SET state=?, survey_id=? WHERE building_id=? AND content_sha256=?",
                            (SUBMITTED, survey_id, building_id, sha))

    def finish_survey(self, survey_id: str, inventory: list, changes: dict, stage_seconds: dict,
                      enriched_ifc: bytes, notes: list[str]) -> int:
        """Record a succeeded survey and make its enriched model the building's current one."""
        with self.db.transaction():
            s = self.survey(survey_id)
            if s.state == S_SUCCEEDED:
                return s.model_version_out
            version = self.latest_version(s.building_id) + 1
            storeys = read_storeys(enriched_ifc, f"survey {survey_id} enriched.ifc")
            self._add_model(s.building_id, version, "enriched.ifc", enriched_ifc, storeys, survey_id, self.clock())
            self.db.execute("UPDATE surveys SET state=?, finished=?, model_version_out=?, inventory=?, changes=?, "
                            "stage_seconds=?, notes=? WHERE survey_id=?",
                            (S_SUCCEEDED, self.clock(), version, json.dumps(inventory), json.dumps(changes),
                             json.dumps(stage_seconds), json.dumps(notes), survey_id))
            return version

    def fail_survey(self, survey_id: str, reason: str, stage_seconds: dict | None = None) -> None:
        self.db.execute("UPDATE surveys SET state=?, finished=?, failure=?, stage_seconds=? WHERE survey_id=?",
                        (S_FAILED, self.clock(), reason, json.dumps(stage_seconds or {}), survey_id))

    def survey(self, survey_id: str) -> Survey:
        rows = self.db.query(f"SELECT {SURVEY_COLS} FROM surveys WHERE survey_id=?", (survey_id,))
        if not rows:
            raise PortfolioError(f"no survey {survey_id!r}")
        return _survey(rows[0])

    def surveys(self, building_id: str | None = None, state: str | None = None) -> list[Survey]:
        where, args = _filter(building_id, state)
        return [_survey(r) for r in self.db.query(
            f"SELECT {SURVEY_COLS} FROM surveys{where} ORDER BY submitted, survey_id", args)]

    def last_success(self, building_id: str) -> Survey | None:
        rows = self.db.query(f"SELECT {SURVEY_COLS} FROM surveys WHERE building_id=? AND state=? "
                             "ORDER BY finished DESC LIMIT 1", (building_id, S_SUCCEEDED))
        return _survey(rows[0]) if rows else None

    # --- schedules -------------------------------------------------------------------
    def schedule(self, now: float | None = None) -> list[dict]:
        """Per building: last successful survey, due date and status: `ok` before the due date, `due`
        once reached, `overdue` after it (a building never surveyed is due from the day it was added
        and overdue one interval later)."""
        now = self.clock() if now is None else now
        out = []
        for b in self.buildings():
            last = self.last_success(b.building_id)
            interval = b.interval_days * DAY_S
            # never surveyed: due from the day it was added, overdue one interval later
            due = last.finished + interval if last else b.created
            late_after = due if last else b.created + interval
            status = "overdue" if now > late_after else ("due" if now >= due else "ok")
            out.append({"building_id": b.building_id, "name": b.name, "interval_days": b.interval_days,
                        "last_survey": last.survey_id if last else None,
                        "last_finished": last.finished if last else None, "due": due, "status": status,
                        "overdue": status == "overdue", "overdue_days": max(0.0, (now - late_after) / DAY_S)})
        return out
