"""A real PostgreSQL server for the store's tests, started and removed by the tests themselves.

The server is the system's (Debian's ``postgresql`` package, which ``.ci/run``
installs; ``initdb`` on ``PATH`` or under ``/usr/lib/postgresql/*/bin``) with
psycopg 3 from the dev dependencies. One server per test session, in a
temporary directory, on a free loopback port, ``trust`` authentication for a
``motioncal`` superuser; each test gets a database of its own
(:func:`postgres_url`). PostgreSQL refuses to run as root, so under root the
server runs as the ``postgres`` system user the package creates. Without the
binaries or psycopg the PostgreSQL cases skip, saying which is missing.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

PG_START_TIMEOUT_S = 60


def _pg_bin(name: str) -> str | None:
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class PostgresServer:
    """``initdb`` + ``pg_ctl start`` in a temporary directory; :meth:`stop` removes it."""

    def __init__(self) -> None:
        self.initdb, self.pg_ctl = _pg_bin("initdb"), _pg_bin("pg_ctl")
        self.root = Path(tempfile.mkdtemp(prefix="motioncal-pg-"))
        self.data = self.root / "data"
        self.port = _free_port()
        self.user: str | None = None
        if os.geteuid() == 0:  # the server refuses root: run it as the package's user
            self.user = "postgres"
            entry = pwd.getpwnam(self.user)
            os.chown(self.root, entry.pw_uid, entry.pw_gid)

    def _call(self, *args: str) -> None:
        subprocess.run(
            args, check=True, user=self.user, capture_output=True, timeout=PG_START_TIMEOUT_S
        )

    def start(self) -> PostgresServer:
        self._call(
            self.initdb, "-D", str(self.data), "-U", "motioncal", "-A", "trust", "-E", "UTF8"
        )
        options = (
            f"-c listen_addresses=127.0.0.1 -c port={self.port} -c fsync=off"
            f" -c unix_socket_directories={self.root} -c max_connections=300"
            " -c shared_buffers=16MB"
        )
        log = str(self.root / "server.log")
        self._call(self.pg_ctl, "-D", str(self.data), "-l", log, "-o", options, "-w", "start")
        return self

    def url(self, database: str = "postgres") -> str:
        return f"postgresql://motioncal@127.0.0.1:{self.port}/{database}"

    def create_database(self) -> str:
        import psycopg

        name = "t_" + uuid.uuid4().hex[:12]
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f"CREATE DATABASE {name}")
        return self.url(name)

    def stop(self) -> None:
        try:
            self._call(self.pg_ctl, "-D", str(self.data), "-m", "immediate", "stop")
        finally:
            shutil.rmtree(self.root, ignore_errors=True)


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[PostgresServer]:
    try:
        import psycopg  # noqa: F401
        import psycopg_pool  # noqa: F401
    except ImportError:
        pytest.skip("psycopg 3 is not installed (pip install -e '.[dev]')")
    if _pg_bin("initdb") is None or _pg_bin("pg_ctl") is None:
        pytest.skip("no PostgreSQL server binaries (apt-get install postgresql)")
    server = PostgresServer().start()
    yield server
    server.stop()


@pytest.fixture
def postgres_url(postgres_server: PostgresServer) -> str:
    """A fresh, empty database on the session's server."""
    return postgres_server.create_database()
