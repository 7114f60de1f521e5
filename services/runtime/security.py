"""Who may do what on the bus: certificates (one identity per service) and the router's access rules.

Every link is mutual TLS (Zenoh's `tls/` endpoints with `enable_mtls`): the router and every process
present a certificate signed by the deployment's CA, and the certificate's common name is the identity the
router's access control knows it by. The rules (`access_control`) are Zenoh's own, enforced at the router
with `default_permission: deny`, so a process may only do its own job:

- the coordinator serves the queue, the store and the survey endpoints (everything under firebim/v1);
- a stage's workers (identity = the stage's name) may pull, renew and acknowledge *their stage's* tasks,
  read and write content-addressed blobs (their inputs and their large outputs: frames, point chunks, the
  enriched model), and hold a liveliness token under their stage; nothing else (no submitting, no other
  stage's queue, no survey status);
- a submitter (the CLI, `firebim run`/`submit`/`wait`/`status`) and the portfolio service may submit
  surveys, add control frames, read survey status and events, and move blobs;
- an operator (tests, maintenance tools) may also enqueue raw tasks and read task results.

Why the router and not each service: a denied message never reaches the coordinator, so a compromised or
misconfigured worker cannot even probe it; and Zenoh's ACL matches the certificate the TLS handshake
verified, which no payload field could be trusted to say. A denied message is counted by the router
(`firebim_router_denied_messages_total{identity,message}`, from Zenoh's access-control log; see
`DenialCounter`). The portfolio's own data (buildings, models, history) is not on the bus at all: it lives
in its database, whose password comes from a secret in the deployments.

`make_certs` writes the CA and the identities' certificates (`firebim certs init`); the local stack makes
its own in $FIREBIM_HOME/certs on first `firebim up`.
"""
from __future__ import annotations

import datetime
import ipaddress
import logging
import os
import pathlib
import re
import secrets
import sys
import threading

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec

from . import keys

log = logging.getLogger(__name__)

R = keys.ROOT
SUBMITTER, OPERATOR = "submitter", "operator"
IDENTITIES: tuple[str, ...] = ("router", "coordinator", "portfolio", SUBMITTER, OPERATOR) + keys.STAGES
# hosts every certificate names (the router's is the one a client checks): the local stack and compose/k8s
DEFAULT_HOSTS: tuple[str, ...] = ("localhost", "127.0.0.1", "zenoh")
CA_CERT, CA_KEY = "ca.pem", "ca.key"

_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]


class SecurityError(ValueError):
    """Certificates missing, unreadable or not usable; the message names the file and what to do."""


def cert_paths(folder: str | os.PathLike, identity: str) -> tuple[pathlib.Path, pathlib.Path, pathlib.Path]:
    """(CA certificate, identity's certificate, identity's private key) in a certificates folder."""
    d = pathlib.Path(folder)
    return d / CA_CERT, d / f"{identity}.pem", d / f"{identity}.key"


def check_certs(folder: str | os.PathLike, identity: str):
    """The identity's certificate (x509); SecurityError unless `folder` holds the CA and a current certificate
    for `identity`."""
    ca, cert, key = cert_paths(folder, identity)
    for p in (ca, cert, key):
        if not p.is_file():
            raise SecurityError(f"{p}: no such file; make the certificates with `firebim certs init {folder}`")
    try:
        c = x509.load_pem_x509_certificate(cert.read_bytes())
    except ValueError as exc:
        raise SecurityError(f"{cert}: not a PEM certificate ({exc})") from None
    now = datetime.datetime.now(datetime.timezone.utc)
    if c.not_valid_after_utc < now:
        raise SecurityError(f"{cert}: expired on {c.not_valid_after_utc:%Y-%m-%d}; make a new one with "
                            f"`firebim certs init {folder} --renew {identity}`")
    cn = c.subject.get_attributes_for_oid(x509.NameOID.COMMON_NAME)
    if not cn or cn[0].value != identity:
        raise SecurityError(f"{cert}: its common name is {cn[0].value if cn else None!r}, not {identity!r}")
    return c


def _name(cn: str):
    return x509.Name([x509.NameAttribute(x509.NameOID.COMMON_NAME, cn)])


def _write_key(path: pathlib.Path, key) -> None:
    data = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())
    tmp = path.with_suffix(path.suffix + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _write_cert(path: pathlib.Path, cert) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    os.replace(tmp, path)


def _load_ca(folder: pathlib.Path):
    return (serialization.load_pem_private_key((folder / CA_KEY).read_bytes(), None),
            x509.load_pem_x509_certificate((folder / CA_CERT).read_bytes()))


def make_ca(folder: pathlib.Path, days: int = 3650, name: str = "firebim CA") -> None:
    now = datetime.datetime.now(datetime.timezone.utc)
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name(name)).issuer_name(_name(name))
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                         content_commitment=False, key_encipherment=False, data_encipherment=False,
                                         key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
            .sign(key, hashes.SHA256()))
    _write_key(folder / CA_KEY, key)
    _write_cert(folder / CA_CERT, cert)


def issue(folder: str | os.PathLike, identity: str, hosts=DEFAULT_HOSTS, days: int = 825,
          not_before: datetime.datetime | None = None) -> pathlib.Path:
    """A certificate for `identity` (common name) signed by the folder's CA, valid for `hosts` (DNS names or
    IP addresses: the router's is checked against the address a client connects to). Returns its path."""
    d = pathlib.Path(folder)
    ca_key, ca = _load_ca(d)
    start = not_before or datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    sans = []
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    key = ec.generate_private_key(ec.SECP256R1())
    cert = (x509.CertificateBuilder().subject_name(_name(identity)).issuer_name(ca.subject)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(start).not_valid_after(start + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.ExtendedKeyUsage([x509.ExtendedKeyUsageOID.SERVER_AUTH,
                                                  x509.ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .sign(ca_key, hashes.SHA256()))
    _, cert_path, key_path = cert_paths(d, identity)
    _write_key(key_path, key)
    _write_cert(cert_path, cert)
    return cert_path


def make_certs(folder: str | os.PathLike, identities=IDENTITIES, hosts=DEFAULT_HOSTS, days: int = 825,
               renew: tuple[str, ...] = ()) -> list[str]:
    """The CA (made once) and a certificate per identity in `folder`; existing ones are kept unless named in
    `renew`, expired, or missing one of `hosts`. Returns the identities it (re)issued."""
    d = pathlib.Path(folder)
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    if not (d / CA_CERT).is_file() or not (d / CA_KEY).is_file():
        make_ca(d)
    made = []
    for ident in identities:
        keys._seg(ident)  # an identity is a file name and a key segment: no slashes or wildcards
        if ident in renew or not _current(d, ident, hosts):
            issue(d, ident, hosts, days)
            made.append(ident)
    return made


def _current(folder: pathlib.Path, identity: str, hosts) -> bool:
    """The identity's certificate is there, valid, its own, and names every host asked for."""
    try:
        cert = check_certs(folder, identity)
    except SecurityError:
        return False
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    except x509.ExtensionNotFound:
        return False
    named = {str(v) for v in sans.get_values_for_type(x509.DNSName)}
    named |= {str(v) for v in sans.get_values_for_type(x509.IPAddress)}
    return set(hosts) <= named


def make_db_secret(folder: str | os.PathLike, host: str = "postgres", user: str = "firebim",
                   db: str = "firebim", queue_db: str = "firebim_queue") -> bool:
    """The database password (`postgres-password`, for PostgreSQL's POSTGRES_PASSWORD_FILE) and the URLs the
    services read it by: the portfolio's (`portfolio-db-url`, for FIREBIM__PORTFOLIO__DB_FILE) and the
    coordinators' shared queue (`queue-db-url`, for FIREBIM__QUEUE__URL_FILE; a database of its own on the same
    server), made once, 0600. True if anything was made now."""
    d = pathlib.Path(folder)
    pw, url, qurl = d / "postgres-password", d / "portfolio-db-url", d / "queue-db-url"
    if pw.is_file() and url.is_file() and qurl.is_file():
        return False
    # a folder made before the queue's URL existed keeps its password; only the missing files are written
    token = pw.read_text().strip() if pw.is_file() else secrets.token_urlsafe(24)
    for path, text in ((pw, token), (url, f"postgresql://{user}:{token}@{host}/{db}"),
                       (qurl, f"postgresql://{user}:{token}@{host}/{queue_db}")):
        if path.is_file():
            continue
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(text + "\n")
    return True


def tls_link(folder: str | os.PathLike, identity: str) -> dict:
    """Zenoh's transport.link.tls section for `identity` (on the links it opens and those it accepts): mutual
    TLS, the other side's certificate checked against the CA and, on connect, against the host name."""
    ca, cert, key = cert_paths(folder, identity)
    return {"root_ca_certificate": str(ca), "listen_certificate": str(cert), "listen_private_key": str(key),
            "connect_certificate": str(cert), "connect_private_key": str(key),
            "enable_mtls": True, "verify_name_on_connect": True}


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "messages": messages, "flows": flows, "key_exprs": key_exprs}


def _asks(rid: str, key_exprs: list[str]) -> list[dict]:
    """A client may send queries on these keys (into the router) and receive their replies (out of it)."""
    return [_rule(f"{rid}-query", ["query"], ["ingress"], key_exprs),
            _rule(f"{rid}-reply", ["reply"], ["egress"], key_exprs)]


BLOBS = [f"{R}/store/blob/*", f"{R}/store/put"]
SURVEYS = [keys.SURVEY_SUBMIT, keys.SURVEY_STATUS, keys.SURVEY_ADD_CONTROL]


def acl_config(extra_stages=()) -> dict:
    """Zenoh's access_control section for the router: deny by default, each identity its own rules
    (`extra_stages`: custom stages' workers, as the product's)."""
    rules = [_rule("coordinator", _ALL_MESSAGES, ["ingress", "egress"], [f"{R}/**"])]
    rules += _asks("blobs", BLOBS)
    rules += _asks("surveys", SURVEYS)
    rules += [_rule("events-subscribe", ["declare_subscriber"], ["ingress"], [f"{R}/survey/events/*"]),
              _rule("events", ["put"], ["egress"], [f"{R}/survey/events/*"])]
    rules += _asks("operate", [keys.QUEUE_ENQUEUE_ALL, keys.QUEUE_RESULT_ALL])
    subjects = [{"id": "coordinator", "cert_common_names": ["coordinator"]},
                {"id": "clients", "cert_common_names": [SUBMITTER, "portfolio", OPERATOR]},
                {"id": "operators", "cert_common_names": [OPERATOR]}]
    policies = [{"rules": ["coordinator"], "subjects": ["coordinator"]},
                {"rules": ["blobs-query", "blobs-reply", "surveys-query", "surveys-reply", "events-subscribe",
                           "events"], "subjects": ["clients"]},
                {"rules": ["operate-query", "operate-reply"], "subjects": ["operators"]}]
    for stage in (*keys.STAGES, *extra_stages):
        rid = f"stage-{stage}"
        rules += _asks(rid, [keys.queue_pull(stage), keys.queue_ack(stage), keys.queue_renew(stage)])
        rules.append(_rule(f"{rid}-alive", ["liveliness_token"], ["ingress"], [f"{R}/workers/{stage}/*"]))
        subjects.append({"id": rid, "cert_common_names": [stage]})
        policies.append({"rules": [f"{rid}-query", f"{rid}-reply", f"{rid}-alive", "blobs-query", "blobs-reply"],
                         "subjects": [rid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# Zenoh reports a denied message only in its access-control log, at TRACE:
#   ... access_control: <zid> on Interface(lo)+CertCommonName(segment)+Transport(Tls)+<zid> is unauthorized to
#   Query (ingress) on firebim/v1/queue/ack/reconstruct
ACL_LOG_FILTER = "warn,zenoh::net::routing::interceptor::access_control=trace"
_DENIED = re.compile(r"CertCommonName\(([^)]*)\).*? is unauthorized to (.+?) \((ingress|egress)\) on (\S+)")
_ANSI = re.compile(rb"\x1b\[[0-9;]*m")


class DenialCounter:
    """Counts the router's denied messages by reading Zenoh's access-control log: this process's stdout
    (fd 1, where Zenoh's Rust logger writes) is passed through a pipe; lines saying a message was refused
    increment `counter.labels(identity, message)` and are logged once per (identity, message, key) at
    WARNING; the access-control module's routine TRACE lines (every message it allowed) are dropped; all else
    goes on to the real stdout unchanged. Zenoh offers no other way to learn of a refusal."""

    def __init__(self, counter):
        self.counter = counter
        self._seen: set[tuple[str, str, str]] = set()
        self._out = None

    def start(self) -> None:
        """Take over fd 1; then turn Zenoh's log on with ACL_LOG_FILTER (bus.enable_zenoh_log)."""
        sys.stdout.flush()
        r, w = os.pipe()
        self._out = os.fdopen(os.dup(1), "wb", buffering=0)
        os.dup2(w, 1)
        os.close(w)
        threading.Thread(target=self._read, args=(os.fdopen(r, "rb"),), daemon=True, name="acl-log").start()

    def feed(self, raw: bytes) -> None:
        if b"access_control" not in raw:
            self._out.write(raw)
            return
        line = _ANSI.sub(b"", raw).decode(errors="replace")
        m = _DENIED.search(line)
        if m:
            ident, what, flow, key = m.groups()
            message = f"{what.lower().replace(' ', '_')}_{flow}"
            self.counter.labels(ident, message).inc()
            if (ident, message, key) not in self._seen and len(self._seen) < 10000:
                self._seen.add((ident, message, key))
                log.warning("denied: %s %s %s on %s", ident, "may not send" if flow == "ingress" else "may not receive",
                            what.lower(), key)
        elif " TRACE " not in line:
            self._out.write(raw)

    def _read(self, pipe) -> None:
        for raw in pipe:
            try:
                self.feed(raw)
            except Exception:  # never stop reading: a full pipe would block every write to stdout
                pass
