"""Portfolio operations (issue 9): buildings, intake, history, schedules — on SQLite and on PostgreSQL.

The end-to-end test drops three buildings' two surveys each into the inbox at once and runs them
through the real stack (coordinator, ingest, split, merge, reconstruct, project, cluster, bim-writer
and the portfolio service as processes on the bus). Recognition is the benchmark world's ground
truth (services/world/oracle_segment.py) so the change lists measure the portfolio's history, not
the segmentation model's recall: the model's own accuracy is measured by `make eval`.
"""
from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys
import time

import cv2
import ifcopenshell
import ifcopenshell.api.root
import numpy as np
import pytest

from firebim.portfolio.history import change_list, summary
from firebim.portfolio.intake import Intake
from firebim.portfolio.store import PENDING, REJECTED, PortfolioError, PortfolioStore

from .busutil import LocalBus, free_port, metric_value, scrape
from .pgutil import pg_bin

ROOT = pathlib.Path(__file__).resolve().parent.parent
BACKENDS = ["sqlite", pytest.param("postgresql", marks=pytest.mark.skipif(pg_bin() is None,
                                                                           reason="postgresql not installed"))]


@pytest.fixture
def pg(request):
    """The session's throw-away PostgreSQL server (tests/conftest.py), where postgresql is installed."""
    return request.getfixturevalue("pg_server") if pg_bin() is not None else None


@pytest.fixture(params=BACKENDS)
def db_url(request, pg, tmp_path):
    if request.param == "sqlite":
        return str(tmp_path / "portfolio.sqlite")
    return pg.create_db(f"t{time.time_ns()}")


@pytest.fixture(scope="module")
def small_ifc(tmp_path_factory):
    from firebim.world.ifcgen import corridor_loop
    from firebim.world.scene import Generate
    p = tmp_path_factory.mktemp("ifc") / "model.ifc"
    corridor_loop(Generate(length_m=14.0, depth_m=8.0, rooms=2)).write(str(p))
    return p


def _frames(folder: pathlib.Path, n: int, seed: int = 0, size=(256, 128)) -> pathlib.Path:
    folder.mkdir(parents=True)
    rng = np.random.default_rng(seed)
    for i in range(n):
        img = cv2.GaussianBlur(rng.integers(0, 255, (size[1], size[0], 3), np.uint8), (3, 3), 0)
        cv2.imwrite(str(folder / f"frame_{i:04d}.jpg"), img)
    return folder


def _drop(src: pathlib.Path, inbox_dir: pathlib.Path, name: str, mtime: float) -> pathlib.Path:
    """Upload like a well-behaved client: copy beside the inbox, then rename into it (atomic)."""
    staging = inbox_dir.parent / f".staging-{name}"
    shutil.copytree(src, staging) if src.is_dir() else shutil.copyfile(src, staging)
    for p in [staging, *staging.rglob("*")]:
        os.utime(p, (mtime, mtime))
    dst = inbox_dir / name
    os.rename(staging, dst)
    return dst


def test_buildings_models_and_schedule(db_url, small_ifc, tmp_path):
    t = [1_000_000.0]
    store = PortfolioStore(db_url, clock=lambda: t[0])
    data = small_ifc.read_bytes()
    b = store.add_building("hq", "Head office", data, "model.ifc", interval_days=30)
    assert b.interval_days == 30 and store.models("hq")[0]["storeys"][0]["name"]
    with pytest.raises(PortfolioError, match="already exists"):
        store.add_building("hq", "again", data, "model.ifc")
    with pytest.raises(PortfolioError, match="building id 'a b'"):
        store.add_building("a b", "", data, "model.ifc")
    empty = ifcopenshell.file(schema="IFC4")
    ifcopenshell.api.root.create_entity(empty, ifc_class="IfcProject", name="empty")
    empty.write(str(tmp_path / "empty.ifc"))
    with pytest.raises(PortfolioError, match="empty.ifc: the model has no IfcBuildingStorey"):
        store.add_building("depot", "", (tmp_path / "empty.ifc").read_bytes(), "empty.ifc")
    assert [x.building_id for x in store.buildings()] == ["hq"]
    # never surveyed: due now, overdue one interval after it was added
    (row,) = store.schedule()
    assert row["status"] == "due" and not row["overdue"]
    t[0] += 31 * 86400
    assert store.schedule()[0]["status"] == "overdue"
    # a finished survey makes its enriched model the next version and resets the schedule
    assert store.record_upload("hq", "c0ffee", "walk-1", "/x", PENDING)
    assert not store.record_upload("hq", "c0ffee", "walk-1 copy", "/y", PENDING)
    store.start_survey("hq-c0ffee", "hq", "c0ffee", "walk-1", 1)
    store.start_survey("hq-c0ffee", "hq", "c0ffee", "walk-1", 1)  # a retry is a no-op
    v = store.finish_survey("hq-c0ffee", [{"id": "a1", "class": "sprinkler", "position_m": [1, 2, 2.7]}],
                            {"added": [{"class": "sprinkler"}]}, {"segment": 1.5}, data, ["ok"])
    assert v == 2 and store.latest_model("hq")[0] == 2 and store.models("hq")[1]["survey_id"] == "hq-c0ffee"
    assert store.finish_survey("hq-c0ffee", [], {}, {}, data, []) == 2  # idempotent
    row = store.schedule()[0]
    assert row["status"] == "ok" and row["last_survey"] == "hq-c0ffee"
    assert row["due"] == pytest.approx(t[0] + 30 * 86400)
    t[0] += 30 * 86400 + 3600
    assert store.schedule()[0]["overdue"]
    s = store.survey("hq-c0ffee")
    assert s.state == "succeeded" and s.inventory[0]["class"] == "sprinkler" and s.stage_seconds["segment"] == 1.5
    store.close()


def test_intake_duplicates_corrupt_and_unsettled_uploads(db_url, small_ifc, tmp_path):
    store = PortfolioStore(db_url)
    store.add_building("hq", "", small_ifc.read_bytes(), "model.ifc")
    inbox = tmp_path / "inbox"
    intake = Intake(store, inbox, settle_s=30.0)
    intake.ensure_folders()
    src = tmp_path / "src"
    good = _frames(src / "good", 4)
    old = time.time() - 600
    _drop(good, inbox / "hq", "walk-1", old)
    _drop(good, inbox / "hq", "walk-1-again", old + 1)            # same content, other name
    bad = _frames(src / "bad", 3, seed=1)
    for p in bad.iterdir():
        p.write_bytes(p.read_bytes()[:200])                        # truncated JPEGs
    _drop(bad, inbox / "hq", "walk-broken", old + 2)
    (src / "notes.txt").write_text("hello")
    _drop(src / "notes.txt", inbox / "hq", "notes.txt", old + 3)
    (src / "garbage.mp4").write_bytes(b"\x00" * 5000)
    _drop(src / "garbage.mp4", inbox / "hq", "garbage.mp4", old + 4)
    opts = _frames(src / "opts", 4, seed=4)
    (opts / "survey.yaml").write_text("camera_height: 1.6\n")       # misspelt option
    _drop(opts, inbox / "hq", "walk-typo", old + 5)
    _drop(_frames(src / "fresh", 4, seed=2), inbox / "hq", "walk-copying", time.time())  # still being copied
    (inbox / "nobody" / "walk").mkdir(parents=True)                # no such building: left alone

    res = intake.scan()
    assert res.accepted == ["walk-1"]
    assert [n for n, _ in res.duplicates] == ["walk-1-again"]
    rejected = dict(res.rejected)
    assert set(rejected) == {"walk-broken", "notes.txt", "garbage.mp4", "walk-typo"}
    assert "unknown option(s) ['camera_height']" in rejected["walk-typo"]
    assert "only 0 usable frame(s) of 3" in rejected["walk-broken"] and "frame_0000.jpg: unreadable" \
        in rejected["walk-broken"]
    assert "not a readable video" in rejected["garbage.mp4"]
    assert res.unknown_buildings == ["nobody"]
    hq = inbox / "hq"
    assert (hq / "walk-copying").exists(), "an upload still changing must be left alone"
    assert (hq / ".rejected" / "walk-broken.reason.txt").read_text().startswith("walk-broken: only 0 usable")
    assert "same content as walk-1" in (hq / ".duplicates" / "walk-1-again.reason.txt").read_text()
    assert (inbox / "nobody" / "walk").exists()
    (accepted,) = list((hq / ".accepted").iterdir())
    assert accepted.name.endswith("-walk-1") and len(list(accepted.glob("*.jpg"))) == 4
    assert [u["name"] for u in store.uploads("hq", PENDING)] == ["walk-1"]
    assert {u["name"] for u in store.uploads("hq", REJECTED)} == {"walk-broken", "notes.txt", "garbage.mp4", "walk-typo"}

    # the same broken content again is set aside at once, never retried
    _drop(bad, inbox / "hq", "walk-broken-retry", old)
    res = Intake(store, inbox, settle_s=30.0).scan()
    assert not res.accepted and "rejected before" in dict(res.rejected)["walk-broken-retry"]
    # a crash after the move into .accepted/ but before the record: the next scan records it
    _drop(_frames(src / "late", 4, seed=3), hq / ".accepted", "0123456789ab-walk-9", old)
    Intake(store, inbox, settle_s=30.0).scan()
    assert "walk-9" in [u["name"] for u in store.uploads("hq", PENDING)]
    store.close()


def test_a_poisoned_inbox_entry_is_set_aside_and_other_buildings_uploads_are_taken(db_url, small_ifc, tmp_path):
    """#20 item 2: a self-referencing or dangling symlink made every intake scan raise, so no building's
    upload was ever taken again."""
    store = PortfolioStore(db_url)
    for bid in ("hq", "annex"):
        store.add_building(bid, "", small_ifc.read_bytes(), "model.ifc")
    inbox = tmp_path / "inbox"
    intake = Intake(store, inbox, settle_s=30.0)
    intake.ensure_folders()
    old = time.time() - 600
    (inbox / "hq" / "loop").symlink_to("loop")                       # points at itself
    (inbox / "hq" / "gone").symlink_to(tmp_path / "nowhere")         # dangling
    walk = _drop(_frames(tmp_path / "src" / "walk-with-link", 4, seed=5), inbox / "hq", "walk-with-link", old)
    (walk / "frame_0009.jpg").symlink_to("/etc/passwd")              # leads out of the inbox
    os.utime(walk, (old, old))
    _drop(_frames(tmp_path / "src" / "good", 4, seed=6), inbox / "annex", "walk-1", old)
    res = intake.scan()
    assert res.accepted == ["walk-1"]
    rejected = dict(res.rejected)
    assert set(rejected) == {"loop", "gone", "walk-with-link"}, rejected
    assert "symbolic link" in rejected["loop"] and "symbolic link" in rejected["gone"]
    assert "frame_0009.jpg is a symbolic link" in rejected["walk-with-link"]
    assert (inbox / "hq" / ".rejected" / "loop.reason.txt").exists()
    assert not any(p.name in ("loop", "gone", "walk-with-link") for p in (inbox / "hq").iterdir())
    assert intake.scan().rejected == []                              # set aside once, not again every tick
    store.close()


def test_a_typo_or_another_applications_database_is_refused_not_created_or_written(tmp_path):
    import sqlite3
    other = tmp_path / "accounts.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE invoices (n INTEGER)")
    con.commit()
    con.close()
    r = _cli("buildings", "list", "--db", str(other))
    assert r.returncode != 0 and "is not a firebim portfolio database (it holds tables invoices)" in r.stderr
    assert {t for (t,) in sqlite3.connect(other).execute("SELECT name FROM sqlite_master")} == {"invoices"}
    r = _cli("buildings", "list", "--db", str(tmp_path / "portfolo.sqlite"))
    assert r.returncode != 0 and "no portfolio database at" in r.stderr
    assert not (tmp_path / "portfolo.sqlite").exists()


def test_change_list_pairs_reclassifications():
    w = [{"kind": "unchanged", "asset_id": "a1", "class": "sprinkler"},
         {"kind": "removed", "asset_id": "a2", "class": "fire_alarm", "old_position_m": [1, 0.1, 2.3]},
         {"kind": "added", "asset_id": "n7", "class": "fire_call_point", "new_position_m": [1.05, 0.1, 2.25]},
         {"kind": "removed", "asset_id": "a3", "class": "fire_door_sign", "old_position_m": [5, 2.1, 1.7]},
         {"kind": "added", "asset_id": "n8", "class": "fire_blanket", "new_position_m": [9, 0.1, 1.2]},
         {"kind": "moved", "asset_id": "a4", "class": "fire_extinguisher", "distance_m": 1.0}]
    c = change_list(w)
    assert [(r["old_class"], r["class"]) for r in c["reclassified"]] == [("fire_alarm", "fire_call_point")]
    assert [r["asset_id"] for r in c["removed"]] == ["a3"] and [a["asset_id"] for a in c["added"]] == ["n8"]
    assert c["unchanged"] == 1 and len(c["moved"]) == 1
    assert summary(c) == "+1 -1 ~1 ≠1"


# --- end to end --------------------------------------------------------------------------------------

# Three buildings, two surveys each. Expected change lists of the second surveys, from the scene edits.
EDITS = {
    "a": dict(remove=["a006"], move={"a001": [1.0, 0.0, 0.0]}),
    "b": dict(reclassify={"a005": "emergency_door_release"}),
    "c": dict(path_m=[[1.0, 1.0], [8.0, 1.0]]),   # walked again a little to the side, nothing changed
}
EXPECTED = {"a": {"removed": ["fire_door_sign"], "moved": ["fire_extinguisher"], "added": [], "reclassified": []},
            "b": {"removed": [], "moved": [], "added": [], "reclassified": [("fire_call_point", "emergency_door_release")]},
            "c": {"removed": [], "moved": [], "added": [], "reclassified": []}}


@pytest.fixture(scope="module")
def walks(tmp_path_factory):
    """Per building: (first walk, second walk) rendered folders, and an oracle index for both backends."""
    from firebim.demo import control_frames
    from firebim.world.scene import quick_smoke, resurvey
    from firebim.world.synth import synth
    base = tmp_path_factory.mktemp("walks")
    out = {}
    for k, bld in enumerate("abc"):
        sc = quick_smoke(8.0, 0.8)
        sc.seed = 11 + k
        sc.survey.surveyor = False
        pair = []
        for j, scene in enumerate((sc, resurvey(sc, **EDITS[bld]))):
            d = base / f"{bld}{j + 1}"
            synth(scene, d)
            control_frames(d)
            pair.append(d)
        out[bld] = pair
    return out


def _upload_folder(survey: pathlib.Path, prefix: str, dst: pathlib.Path) -> pathlib.Path:
    """A surveyor's upload: frames (renamed so the oracle can tell surveys apart) + control_frames.csv."""
    dst.mkdir(parents=True)
    for p in sorted((survey / "frames").glob("*.jpg")):
        shutil.copyfile(p, dst / f"{prefix}{p.name}")
    lines = (survey / "control_frames.csv").read_text().splitlines()
    (dst / "control_frames.csv").write_text("\n".join([lines[0]] + [prefix + ln for ln in lines[1:]]) + "\n")
    (dst / "survey.yaml").write_text("camera_height_m: 1.6\nface_res_px: 320\n")  # 1024-px frames: 320-px faces
    return dst


@pytest.fixture(scope="module")
def stack(walks, tmp_path_factory):
    from firebim.world.oracle_segment import write_index
    tmp = tmp_path_factory.mktemp("stack")
    index = tmp / "oracle.json"
    # frames are named by walk, not by backend: the second backend's surveys reuse the first one's SfM
    # (the reconstruct cache is keyed by frame names and content); every other stage runs again
    write_index(index, [(d, f"{b}{j + 1}_") for b, pair in walks.items() for j, d in enumerate(pair)])
    bus = LocalBus(tmp, {"FIREBIM_ORACLE_INDEX": str(index)})
    bus.start("coordinator", ["queue.lease_s=30"], name="coordinator")
    for s in ["ingest", "split", "merge", "reconstruct", "align", "project", "cluster", "bim-writer"]:
        bus.start(s, [], name=f"{s}-0")
    bus.start("segment", [], handler="firebim.world.oracle_segment:SPEC", name="segment-0")
    time.sleep(3)
    yield bus
    bus.close()


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "firebim.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.bus
def test_three_buildings_two_surveys_each_dropped_together(backend, stack, walks, pg, tmp_path):
    from firebim.runtime.surveys import status
    url = str(tmp_path / "portfolio.sqlite") if backend == "sqlite" else pg.create_db(f"e2e{time.time_ns()}")
    inbox = tmp_path / "inbox"
    ifc = walks["a"][0] / "model.ifc"
    ids = {b: f"{backend}-{b}" for b in walks}
    for b, bid in ids.items():
        r = _cli("buildings", "add", bid, "--ifc", str(walks[b][0] / "model.ifc"), "--name", f"Building {b.upper()}",
                 "--interval-days", "30", "--db", url)
        assert r.returncode == 0, r.stderr
        assert f"added {bid}" in r.stdout
    r = _cli("buildings", "add", "x", "--ifc", str(tmp_path / "missing.ifc"), "--db", url)
    assert r.returncode == 2 and "missing.ifc does not exist" in r.stderr
    port = free_port()
    portfolio = stack.start("portfolio", [f"portfolio.db={url}", f"portfolio.inbox={inbox}",
                                          f"portfolio.results={tmp_path / 'results'}", "portfolio.settle_s=1.0",
                                          "portfolio.poll_s=0.5"], name=f"portfolio-{backend}", metrics_port=port)
    try:
        # everything lands at once: six walks, a duplicate of one, a corrupt one
        staging = tmp_path / "uploads"
        old = time.time() - 60
        for b, bid in ids.items():
            (inbox / bid).mkdir(parents=True, exist_ok=True)
            for j, d in enumerate(walks[b]):
                up = _upload_folder(d, f"{b}{j + 1}_", staging / f"{bid}-walk-{j + 1}")
                _drop(up, inbox / bid, f"walk-{j + 1}", old + j)
        _drop(staging / f"{ids['a']}-walk-1", inbox / ids["a"], "walk-1-resent", old + 5)
        broken = staging / "broken"
        broken.mkdir()
        (broken / "frame_0000.jpg").write_bytes(b"\xff\xd8\xff\xe0garbage")
        _drop(broken, inbox / ids["b"], "walk-broken", old + 5)

        store = PortfolioStore(url)
        seen_segment, finished_first = {}, None
        deadline = time.time() + 900
        with stack.session() as session:
            while time.time() < deadline:
                surveys = store.surveys()
                for s in surveys:
                    if s.source_name != "walk-1" or s.survey_id in seen_segment:
                        continue
                    st = status(session, s.survey_id).surveys
                    seg = [g for g in st[0].stages if g.stage == "segment"] if st else []
                    if seg and seg[0].tasks_done > 0:
                        seen_segment[s.survey_id] = time.time()
                done = [s for s in surveys if s.state in ("succeeded", "failed")]
                if done and finished_first is None:
                    finished_first = min(s.finished for s in done)
                if len(done) == 6:
                    break
                assert portfolio.alive(), portfolio.output()[-3000:]
                time.sleep(0.3)
        surveys = store.surveys()
        assert [s.state for s in surveys] == ["succeeded"] * 6, \
            ([(s.survey_id, s.state, s.failure) for s in surveys], portfolio.output()[-3000:])
        # fairness: the three first surveys, submitted together, all reached segmentation before any finished
        assert len(seen_segment) == 3 and max(seen_segment.values()) < finished_first, (seen_segment, finished_first)

        for b, bid in ids.items():
            s1, s2 = store.surveys(bid)
            assert (s1.source_name, s2.source_name) == ("walk-1", "walk-2")
            assert s1.changes["previous_survey"] is None and len(s1.changes["added"]) == len(s1.inventory) > 5
            assert s2.changes["previous_survey"] == s1.survey_id and s2.model_version_in == s1.model_version_out
            got = {k: sorted(c["class"] for c in s2.changes[k]) for k in ("removed", "moved", "added")}
            got["reclassified"] = [(c["old_class"], c["class"]) for c in s2.changes["reclassified"]]
            assert got == EXPECTED[b], (bid, s2.changes)
            if b == "a":
                (mv,) = s2.changes["moved"]
                assert abs(mv["distance_m"] - 1.0) < 0.1
            assert s2.changes["unchanged"] == len(s1.inventory) - sum(len(v) for v in got.values())
            assert [m["version"] for m in store.models(bid)] == [1, 2, 3]
            # the building's current model shows the latest survey
            from firebim.bim_writer.writer import inventory as model_inventory
            v, _, data = store.latest_model(bid)
            p = tmp_path / f"{bid}-v{v}.ifc"
            p.write_bytes(data)
            assert sorted(a["class"] for a in model_inventory(ifcopenshell.open(str(p)))) == \
                sorted(a["class"] for a in s2.inventory)
            assert s2.stage_seconds["reconstruct"] > 0 and s2.stage_seconds["wall"] > 0
        ups = {u["name"]: u for u in store.uploads()}
        assert ups["walk-broken"]["state"] == "rejected" and "unreadable" in ups["walk-broken"]["reason"]
        assert (inbox / ids["b"] / ".rejected" / "walk-broken.reason.txt").exists()
        assert (inbox / ids["a"] / ".duplicates" / "walk-1-resent.reason.txt").exists()
        assert len(store.surveys(ids["a"])) == 2, "the duplicate must not become a survey"

        r = _cli("portfolio", "status", "--db", url)
        assert r.returncode == 0, r.stdout + r.stderr
        for bid in ids.values():
            assert bid in r.stdout
        assert "+0 -1 ~1 ≠0" in r.stdout and "+0 -0 ~0 ≠1" in r.stdout
        sid = store.surveys(ids["a"])[1].survey_id
        r = _cli("survey", "show", sid, "--db", url)
        assert r.returncode == 0 and "removed      fire_door_sign" in r.stdout and "moved" in r.stdout, r.stdout
        text = scrape(port)
        assert metric_value(text, "firebim_portfolio_surveys", 'state="succeeded"') == 6
        assert metric_value(text, "firebim_portfolio_buildings") == 3
        assert metric_value(text, "firebim_portfolio_uploads_total", 'outcome="duplicate"') == 1
        assert metric_value(text, "firebim_portfolio_buildings_by_schedule", 'status="ok"') == 3
        store.close()
        assert ifc.exists()
    finally:
        portfolio.stop()


def test_an_upload_can_say_where_the_walk_was(tmp_path):
    """survey.yaml's storey and spaces reach the survey (the automatic alignment's hints); a malformed
    one is set aside with a reason, not submitted."""
    from firebim.portfolio.intake import UploadError, check
    walk = _frames(tmp_path / "walk", 3)
    (walk / "survey.yaml").write_text("storey: Level 1\nspaces: [A1*, ' Kitchen ']\n")
    u = check("hq", walk, "0" * 64, decode=False)
    assert u.storey == "Level 1" and u.spaces == ("A1*", "Kitchen")
    (walk / "survey.yaml").write_text("spaces: A101,A102\n")
    assert check("hq", walk, "0" * 64, decode=False).spaces == ("A101", "A102")
    (walk / "survey.yaml").write_text("spaces: {A101: yes}\n")
    with pytest.raises(UploadError, match="spaces must be a list"):
        check("hq", walk, "0" * 64, decode=False)
