"""Contracts, config and the queue's semantics without the bus."""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

from firebim.runtime import config
from firebim.runtime.queue import NewTask, TaskQueue


def test_proto_lint_clean():
    sys.path.insert(0, "tools")
    import gen_proto
    assert gen_proto.lint() == []


def test_config_rejects_unknown_key_with_line(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("bus:\n  mode: client\n  conect: [tcp/1.2.3.4:7447]\n")
    with pytest.raises(config.ConfigError, match=r"line 3.*unknown key 'bus.conect'"):
        config.load(f, environ={})


def test_config_env_override_and_types(tmp_path):
    cfg = config.load(None, environ={"FIREBIM__BUS__CONNECT": '["tcp/10.0.0.5:7447"]',
                                     "FIREBIM__QUEUE__LEASE_S": "4"})
    assert cfg.bus.connect == ["tcp/10.0.0.5:7447"] and cfg.queue.lease_s == 4.0
    with pytest.raises(config.ConfigError, match="queue.lease_s: expected float"):
        config.load(None, environ={"FIREBIM__QUEUE__LEASE_S": "soon"})


def test_validate_config_cli(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("worker:\n  max_in_flght: 2\n")
    r = subprocess.run([sys.executable, "-m", "firebim.cli", "serve", "coordinator", "--config", str(bad),
                        "--validate-config"], capture_output=True, text=True)
    assert r.returncode == 2 and "worker.max_in_flght" in r.stderr


def _task(i, survey="s1"):
    return NewTask(f"t{i}", survey, "echo", b"p%d" % i, "x")


def test_queue_idempotent_enqueue_and_duplicate_ack(queue_url):
    q = TaskQueue(queue_url())
    assert q.enqueue([_task(1), _task(2)]) == 2
    assert q.enqueue([_task(1)]) == 0
    (a,) = q.lease("echo", "w1", 1)
    assert q.complete(a.task_id, a.lease_id, b"r1", "x").first
    dup = q.complete(a.task_id, a.lease_id, b"other", "x")
    assert dup.duplicate and q.get(a.task_id).result == b"r1"


def test_queue_lease_expiry_and_poison(queue_url):
    q = TaskQueue(queue_url(), lease_s=1.0, max_attempts=2)
    q.enqueue([_task(1)])
    now = time.time()
    q.lease("echo", "w1", 1, now=now)
    assert q.expire(now + 5) == ["t1"]
    q.lease("echo", "w2", 1, now=now)
    q.expire(now + 5)
    assert q.get("t1").state == "failed" and "gave up after 2" in q.get("t1").error


def test_queue_round_robin_across_surveys(queue_url):
    q = TaskQueue(queue_url())
    q.enqueue([_task(i, "big") for i in range(50)])
    q.enqueue([NewTask("small0", "small", "echo", b"", "x")])
    leased = q.lease("echo", "w", 2)
    assert {t.survey_id for t in leased} == {"big", "small"}


def test_queue_single_task_pulls_alternate_between_surveys(queue_url):
    """Workers pull one task at a time: a survey that arrives behind 50 queued tasks of another
    must get every other task, not wait for the first to drain."""
    q = TaskQueue(queue_url())
    q.enqueue([_task(i, "big") for i in range(50)])
    q.enqueue([NewTask(f"late{i}", "late", "echo", b"", "x") for i in range(5)])
    order = [q.lease("echo", "w", 1)[0].survey_id for _ in range(10)]
    assert order.count("late") == 5 and order[:4] in (["late", "big"] * 2, ["big", "late"] * 2), order


def test_queue_survives_reopen(queue_url):
    path = queue_url()
    q = TaskQueue(path)
    q.enqueue([_task(i) for i in range(5)])
    (a,) = q.lease("echo", "w1", 1)
    q.close()
    q2 = TaskQueue(path)
    assert q2.depth() == {("echo", "queued"): 4, ("echo", "leased"): 1}
    assert q2.release_workers_not_in(set()) == [a.task_id]


def test_sources_have_no_unused_or_undefined_names():
    import pyflakes.api
    import pyflakes.reporter
    import io
    out = io.StringIO()
    import pathlib
    root = pathlib.Path(__file__).resolve().parent.parent
    generated = root / "services" / "v1"   # protoc's output (firebim.v1), made at build time: not ours to lint
    files = [str(f) for d in ("services", "tools", "tests") for f in sorted((root / d).rglob("*.py"))
             if generated not in f.parents]
    assert len(files) > 100
    n = pyflakes.api.checkRecursive(files, pyflakes.reporter.Reporter(out, out))
    assert n == 0, out.getvalue()


def test_validate_config_checks_what_start_up_checks(tmp_path, capsys):
    """#20 item 7, #18: `--validate-config` said "valid" to any stage.* key and to values start-up refuses."""
    from firebim.cli import main
    cfg = tmp_path / "c.yaml"
    cfg.write_text("log_level: INFO\nstage:\n  split:\n    bogus: 1\n")
    assert main(["serve", "split", "--config", str(cfg), "--validate-config"]) == 2
    assert "c.yaml (line 4): unknown key 'stage.split.bogus'" in capsys.readouterr().err
    for bad, says in [("stage.segment.score_threshold=high", "stage.segment.score_threshold: expected float"),
                      ("stage.sprinkle=1", "unknown key 'stage.sprinkle'"),
                      ("metrics_port=99999", "99999 is not a TCP port"), ("log_level=LOUD", "'LOUD' is not a log level"),
                      ("queue.lease_s=-1", "queue.lease_s: must be positive"),
                      ('bus.connect=["garbage"]', "'garbage' is not a Zenoh endpoint"),
                      ("worker.idle_poll_s=.nan", "worker.idle_poll_s: nan is not a finite number")]:
        assert main(["serve", "coordinator", "--set", bad, "--validate-config"]) == 2, bad
        assert says in capsys.readouterr().err, bad
    assert main(["serve", "split", "--set", "stage.split.face_res_px=512", "--set", "stage.align.min_fitness=0.5",
                 "--validate-config"]) == 0
