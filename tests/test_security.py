"""The bus lets in only its own services, each for its own job (runtime/security.py): mutual TLS with one
certificate per service, the router's access rules, denials counted."""
from __future__ import annotations

import datetime
import json
import os
import shutil
import stat
import subprocess
import sys
import time

import pytest
import zenoh
from cryptography import x509

from firebim.v1 import queue_pb2, survey_pb2
from firebim.runtime import keys, security
from firebim.runtime.bus import BusTimeout, Client, RemoteError

from .busutil import ROOT, LocalBus, free_port, metric_value, scrape, wait_coordinator

pytestmark = pytest.mark.bus


def _cn(path) -> str:
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    return cert.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)[0].value


def test_certs_init_makes_a_ca_and_one_identity_per_service(tmp_path):
    d = tmp_path / "certs"
    run = [sys.executable, "-m", "firebim.cli", "certs", "init", str(d)]
    out = subprocess.run(run, capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr
    for ident in ("router", "coordinator", "submitter", "portfolio", *keys.STAGES):
        assert _cn(d / f"{ident}.pem") == ident
        assert stat.S_IMODE(os.stat(d / f"{ident}.key").st_mode) == 0o600   # keys readable by the owner only
    assert stat.S_IMODE(os.stat(d / "ca.key").st_mode) == 0o600
    router = x509.load_pem_x509_certificate((d / "router.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "localhost" in names.get_values_for_type(x509.DNSName)
    before = (d / "segment.pem").read_bytes(), (d / "split.pem").read_bytes()
    again = subprocess.run(run + ["--renew", "segment"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert again.returncode == 0 and "issued segment)" in again.stdout, again.stdout
    assert (d / "segment.pem").read_bytes() != before[0] and (d / "split.pem").read_bytes() == before[1]
    # a router reached by another name: every certificate is issued again for it
    moved = subprocess.run(run + ["--hosts", "localhost,127.0.0.1,zenoh,10.9.8.7"], capture_output=True, text=True,
                           cwd=ROOT, timeout=60)
    assert moved.returncode == 0 and "issued router," in moved.stdout, moved.stdout
    router = x509.load_pem_x509_certificate((d / "router.pem").read_bytes())
    names = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "10.9.8.7" in [str(ip) for ip in names.get_values_for_type(x509.IPAddress)]
    bad = subprocess.run(run + ["--renew", "sgement"], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert bad.returncode == 2 and "unknown identity sgement" in bad.stderr
    # a service whose certificate is missing says so at start, naming the file and the command
    (d / "merge.pem").unlink()
    with pytest.raises(security.SecurityError, match="merge.pem: no such file.*firebim certs init"):
        security.check_certs(d, "merge")


def _zenoh_client(endpoint: str, tls: dict | None) -> zenoh.Session:
    conf = {"mode": "client", "connect": {"endpoints": [endpoint], "timeout_ms": 3000},
            "scouting": {"multicast": {"enabled": False}}}
    if tls is not None:
        conf["transport"] = {"link": {"tls": tls}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_clients_without_a_valid_certificate_are_refused_at_connect(tmp_path):
    bus = LocalBus(tmp_path)
    try:
        bus._wait_port()
        ca = str(bus.certs / "ca.pem")
        # the deployment's own certificate is let in (the control case)
        with _zenoh_client(bus.endpoint, security.tls_link(bus.certs, "submitter")):
            pass
        # no certificate at all: TLS without a client certificate, and plain TCP to the TLS port
        with pytest.raises(zenoh.ZError):
            _zenoh_client(bus.endpoint, {"root_ca_certificate": ca, "verify_name_on_connect": True})
        with pytest.raises(zenoh.ZError):
            _zenoh_client(f"tcp/127.0.0.1:{bus.port}", None)
        # a certificate from another CA (with the name of a real service)
        other = tmp_path / "other"
        security.make_certs(other, ("segment",))
        foreign = dict(security.tls_link(other, "segment"), root_ca_certificate=ca)
        with pytest.raises(zenoh.ZError):
            _zenoh_client(bus.endpoint, foreign)
        # an expired certificate from the right CA
        old = tmp_path / "old"
        old.mkdir()
        for f in ("ca.pem", "ca.key"):
            shutil.copy(bus.certs / f, old / f)
        security.issue(old, "segment", days=1,
                       not_before=datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(days=10))
        with pytest.raises(security.SecurityError, match="expired"):
            security.check_certs(old, "segment")
        with pytest.raises(zenoh.ZError):
            _zenoh_client(bus.endpoint, security.tls_link(old, "segment"))
        assert bus.router.alive()
    finally:
        bus.close()


def test_a_segment_identity_may_do_only_a_segment_workers_job(tmp_path):
    router_port, coord_port = free_port(), free_port()
    bus = LocalBus(tmp_path, router_metrics_port=router_port)
    try:
        bus.start("coordinator", ["queue.lease_s=5"], metrics_port=coord_port)
        with bus.session("submitter") as sub, bus.session("segment") as seg, bus.session("reconstruct") as rec:
            wait_coordinator(sub)
            # its own job: pull (and renew, acknowledge) segment tasks, read blobs
            reply = Client(seg, keys.queue_pull("segment"), queue_pb2.PullReply, 5).call(
                queue_pb2.PullRequest(worker_id="seg-1", stage="segment", max_tasks=1))
            assert len(reply.tasks) == 0
            ref = Client(sub, keys.BLOB_PUT, survey_pb2.BlobPutReply, 5).call_raw(b"frame bytes")
            digest = survey_pb2.BlobPutReply.FromString(ref).ref.sha256
            assert Client(seg, keys.blob_get(digest), survey_pb2.BlobPutReply, 5).call_raw(b"") == b"frame bytes"
            # not another stage's tasks, not submitting, not survey status, not raw tasks
            refused = [
                (keys.queue_ack("reconstruct"), queue_pb2.AckRequest(worker_id="seg-1", task_id="t", lease_id="l",
                                                                      outcome=queue_pb2.TASK_OUTCOME_SUCCEEDED)),
                (keys.queue_pull("reconstruct"), queue_pb2.PullRequest(worker_id="seg-1", stage="reconstruct")),
                (keys.SURVEY_SUBMIT, survey_pb2.SurveyRequest(survey_id="intruder")),
                (keys.SURVEY_STATUS, survey_pb2.StatusRequest()),
                (keys.queue_enqueue("segment"), queue_pb2.Task()),
            ]
            for key, msg in refused:
                with pytest.raises(BusTimeout, match="not answering"):
                    Client(seg, key, queue_pb2.AckReply, 1.0).call(msg)
            # a reconstruct worker cannot take segment tasks either, and a submitter cannot act as a worker
            with pytest.raises(BusTimeout):
                Client(rec, keys.queue_pull("segment"), queue_pb2.PullReply, 1.0).call(
                    queue_pb2.PullRequest(worker_id="r", stage="segment"))
            with pytest.raises(BusTimeout):
                Client(sub, keys.queue_pull("segment"), queue_pb2.PullReply, 1.0).call(
                    queue_pb2.PullRequest(worker_id="s", stage="segment"))
            # the survey the intruder tried to submit does not exist; the submitter's own calls work
            st = Client(sub, keys.SURVEY_STATUS, survey_pb2.StatusReply, 5).call(survey_pb2.StatusRequest())
            assert "intruder" not in [x.survey_id for x in st.surveys]
        # behind the router, the coordinator holds each key to its stage: an ack of another stage's task on a
        # stage's own key is refused by name (a raw task enqueued by an operator)
        with bus.session() as op:
            Client(op, keys.queue_enqueue("reconstruct"), queue_pb2.AckReply, 5).call(
                queue_pb2.Task(envelope={"task_id": "r1", "survey_id": "raw", "stage": "reconstruct"}))
        with bus.session("segment") as seg:
            with pytest.raises(RemoteError, match="a reconstruct task: refused"):
                Client(seg, keys.queue_ack("segment"), queue_pb2.AckReply, 5).call(queue_pb2.AckRequest(
                    worker_id="seg-1", task_id="r1", lease_id="guess", outcome=queue_pb2.TASK_OUTCOME_SUCCEEDED))
        deadline = time.time() + 10
        while True:  # the router counts what it refused, by identity and message kind
            text = scrape(router_port)
            n_seg = metric_value(text, "firebim_router_denied_messages_total", 'identity="segment",message="query_ingress"')
            n_sub = metric_value(text, "firebim_router_denied_messages_total",
                                 'identity="submitter",message="query_ingress"')
            if (n_seg >= len(refused) and n_sub >= 1) or time.time() > deadline:
                break
            time.sleep(0.2)
        assert n_seg >= len(refused) and n_sub >= 1, text
        assert "denied: segment may not send query on firebim/v1/survey/submit" in bus.router.output()
        # what the coordinator never saw it cannot have counted as a malformed or rejected message
        assert metric_value(scrape(coord_port), "firebim_coordinator_rejected_messages_total", 'reason="malformed"') == 0
    finally:
        bus.close()
