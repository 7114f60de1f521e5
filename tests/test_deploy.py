"""deploy/: files parse, dashboard queries name exported metrics, entrypoints are the tested commands."""
from __future__ import annotations

import json
import pathlib
import re

import yaml

from firebim.coordinator.service import CoordinatorMetrics
from firebim.portfolio.service import PortfolioMetrics
from firebim.runtime import keys
from firebim.runtime.metrics import ServiceMetrics

ROOT = pathlib.Path(__file__).resolve().parent.parent
DEPLOY = ROOT / "deploy"


def exported_metric_names() -> set[str]:
    names = set()
    for reg in [CoordinatorMetrics().registry, PortfolioMetrics().registry] + [ServiceMetrics(s).registry for s in keys.STAGES]:
        for fam in reg.collect():
            for sample in fam.samples:
                names.add(sample.name)
            names.add(fam.name)
            if fam.type == "counter":  # labelled counters have no samples until first used
                names.add(fam.name + "_total")
            if fam.type == "histogram":
                names |= {fam.name + sfx for sfx in ("_bucket", "_sum", "_count")}
    return names


def test_every_dashboard_query_names_an_exported_metric():
    exported = exported_metric_names()
    dash = json.loads((DEPLOY / "grafana" / "dashboards" / "firebim.json").read_text())
    queried = set()
    for panel in dash["panels"]:
        for t in panel["targets"]:
            queried |= set(re.findall(r"firebim_[a-z0-9_]+", t["expr"]))
    assert queried and queried <= exported, queried - exported
    keda = [d for d in yaml.safe_load_all((DEPLOY / "k8s" / "firebim.yaml").read_text()) if d["kind"] == "ScaledObject"]
    q = keda[0]["spec"]["triggers"][0]["metadata"]["query"]
    assert set(re.findall(r"firebim_[a-z0-9_]+", q)) <= exported


def test_compose_runs_every_service_with_the_tested_entrypoint_on_its_own_identity():
    compose = yaml.safe_load((DEPLOY / "docker-compose.yml").read_text())
    svcs = compose["services"]
    commands = {name: s["command"] for name, s in svcs.items() if s.get("image") == "firebim:latest"}
    assert set(commands) == set(keys.STAGES) | {"coordinator", "portfolio", "zenoh"}
    assert commands.pop("zenoh") == ["serve", "router"]   # firebim's router: the access rules the tests run
    for name, cmd in commands.items():
        assert cmd == ["serve", name]          # with ENTRYPOINT firebim: `firebim serve <name>`, as the tests run
    docker = (DEPLOY / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["firebim"]' in docker and "USER 10001" in docker
    prom = yaml.safe_load((DEPLOY / "prometheus" / "prometheus.yml").read_text())
    names = prom["scrape_configs"][0]["dns_sd_configs"][0]["names"]
    assert set(names) == set(commands)
    # mutual TLS everywhere, and each service holds only its own key (plus the CA)
    assert svcs["zenoh"]["environment"]["FIREBIM__BUS__LISTEN"] == '["tls/0.0.0.0:7447"]'
    for name, svc in svcs.items():
        if svc.get("image") != "firebim:latest":
            continue
        ident = "router" if name == "zenoh" else name
        env = svc["environment"]
        assert name == "zenoh" or env["FIREBIM__BUS__CONNECT"] == '["tls/zenoh:7447"]', name
        mounted = {x["source"]: x["target"] for x in svc["secrets"] if isinstance(x, dict)}
        assert {x for x in svc["secrets"] if not isinstance(x, dict)} <= {"portfolio-db-url", "queue-db-url"}, name
        assert mounted == {"ca": "ca.pem", f"{ident}-cert": f"{ident}.pem", f"{ident}-key": f"{ident}.key"}, name
        assert env["FIREBIM__BUS__CERTS"] == "/run/secrets"
        assert not any("PASSWORD" in k or "postgresql://" in str(v) for k, v in env.items()), name
    assert "portfolio-db-url" in svcs["portfolio"]["secrets"]
    assert svcs["portfolio"]["environment"]["FIREBIM__PORTFOLIO__DB_FILE"] == "/run/secrets/portfolio-db-url"
    assert svcs["postgres"]["environment"]["POSTGRES_PASSWORD_FILE"] == "/run/secrets/postgres-password"
    # two coordinators on one PostgreSQL queue (#21), in a database of its own (the portfolio's has a surveys table
    # too), made by the server's init script, and one store volume both mount
    coord = svcs["coordinator"]
    assert coord["deploy"]["replicas"] == 2 and "queue-db-url" in coord["secrets"]
    assert coord["environment"]["FIREBIM__QUEUE__URL_FILE"] == "/run/secrets/queue-db-url"
    assert "FIREBIM__QUEUE__DB_PATH" not in coord["environment"] and "postgres" in coord["depends_on"]
    init = [v.split(":")[0] for v in svcs["postgres"]["volumes"] if v.endswith("/docker-entrypoint-initdb.d:ro")]
    assert init and "CREATE DATABASE firebim_queue OWNER firebim" in "".join(
        f.read_text() for f in (DEPLOY / init[0]).glob("*.sql"))
    for sec in compose["secrets"].values():
        assert sec["file"].startswith("./certs/")       # made by `firebim certs init deploy/certs`, not in git


def test_kubernetes_manifests_have_probes_limits_and_run_as_non_root():
    docs = list(yaml.safe_load_all((DEPLOY / "k8s" / "firebim.yaml").read_text()))
    workloads = [d for d in docs if d["kind"] in ("Deployment", "StatefulSet")]
    names = {d["metadata"]["name"] for d in workloads}
    assert names == set(keys.STAGES) | {"coordinator", "zenoh", "portfolio"}
    for d in workloads:
        env = [e["name"] for c in d["spec"]["template"]["spec"]["containers"] for e in c.get("env", [])]
        assert len(env) == len(set(env)), (d["metadata"]["name"], env)
    for d in workloads:
        for c in d["spec"]["template"]["spec"]["containers"]:
            assert "livenessProbe" in c and c["resources"]["limits"] and c["resources"]["requests"]
            assert c["securityContext"]["runAsNonRoot"] is True
            name = d["metadata"]["name"]
            assert c["args"] == ["serve", "router" if name == "zenoh" else name]
            assert name == "zenoh" or "readinessProbe" in c
            env = {e["name"]: e.get("value") for e in c.get("env", [])}
            assert env.get("FIREBIM__BUS__CONNECT", '["tls/zenoh:7447"]') == '["tls/zenoh:7447"]', name
            assert env["FIREBIM__BUS__CERTS"] == "/etc/firebim/certs"
            secrets = [v["secret"]["secretName"] for v in d["spec"]["template"]["spec"]["volumes"] if "secret" in v]
            assert f"firebim-certs-{'router' if name == 'zenoh' else name}" in secrets, name
    coord = next(d for d in workloads if d["metadata"]["name"] == "coordinator")
    assert coord["spec"]["replicas"] == 2
    env = {e["name"]: e for e in coord["spec"]["template"]["spec"]["containers"][0]["env"]}
    assert env["FIREBIM__QUEUE__URL"]["valueFrom"]["secretKeyRef"] == {"name": "firebim-queue", "key": "db-url"}
    claim = next(v["persistentVolumeClaim"]["claimName"] for v in coord["spec"]["template"]["spec"]["volumes"]
                 if v["name"] == "state")
    pvc = next(d for d in docs if d["kind"] == "PersistentVolumeClaim" and d["metadata"]["name"] == claim)
    assert pvc["spec"]["accessModes"] == ["ReadWriteMany"]   # one store both coordinators write
    kust = yaml.safe_load((DEPLOY / "k8s" / "kustomization.yaml").read_text())
    assert kust["resources"] == ["firebim.yaml"]
    for p in (DEPLOY / "grafana" / "provisioning").rglob("*.yml"):
        assert yaml.safe_load(p.read_text())["apiVersion"] == 1
