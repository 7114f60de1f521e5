"""A throw-away PostgreSQL server (Debian's postgresql, which `tools/setup.sh test` installs) for the tests and
benchmarks that need one: `PostgresServer()` starts it in a temporary folder, `.url` / `.create_db(name)` for
psycopg, `.stop()` removes it."""
from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pg_bin() -> str | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return os.path.dirname(found[-1]) if found else None


class PostgresServer:
    """initdb + pg_ctl in a temporary folder, on a Unix socket and a free port; `url` for psycopg."""

    def __init__(self):
        bindir = pg_bin()
        if bindir is None:
            raise RuntimeError("PostgreSQL binaries not found (apt-get install postgresql)")
        self.bin = bindir
        self.dir = tempfile.mkdtemp(prefix="firebim-pg-")
        self.data = os.path.join(self.dir, "data")
        self.port = free_port()
        # postgres refuses to run as root: run it as the package's `postgres` user then
        self.prefix = []
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            os.chown(self.dir, pw.pw_uid, pw.pw_gid)
            self.prefix = ["runuser", "-u", "postgres", "--"]
        self._run("initdb", "-D", self.data, "-A", "trust", "-U", "postgres", "--no-sync", "-E", "UTF8")
        self._run("pg_ctl", "-D", self.data, "-w", "-t", "60", "-l", os.path.join(self.dir, "log"), "-o",
                  f"-k {self.dir} -p {self.port} -c listen_addresses='' -c fsync=off", "start")
        self.base = f"postgresql://postgres@/%s?host={self.dir}&port={self.port}"
        self.url = self.create_db("firebim")

    def _run(self, tool: str, *args: str) -> None:
        r = subprocess.run(self.prefix + [os.path.join(self.bin, tool), *args], capture_output=True, text=True)
        if r.returncode:
            raise RuntimeError(f"{tool} failed: {r.stdout[-2000:]}{r.stderr[-2000:]}")

    def create_db(self, name: str) -> str:
        import psycopg
        with psycopg.connect(self.base % "postgres", autocommit=True) as c:
            c.execute(f'CREATE DATABASE "{name}"')
        return self.base % name

    def stop(self) -> None:
        try:
            self._run("pg_ctl", "-D", self.data, "-m", "immediate", "stop")
        finally:
            shutil.rmtree(self.dir, ignore_errors=True)
