"""The store on a PostgreSQL server: many cells' services on one database.

Selected by ``database_url`` (configuration) or ``MOTIONCAL_DATABASE_URL``, a
libpq URL (``postgresql://user:password@host:5432/motioncal``). Statements go
through psycopg 3's connection pool (:class:`psycopg_pool.ConnectionPool`),
each in its own transaction (autocommit), with the SQL of
:class:`~service.store.base.SqlStore` (``?`` becomes ``%s``).

What holds across services is enforced by the server: the partial unique index
admits one active job per robot, whichever service asks; each service holds a
session advisory lock keyed by its instance id on a connection of its own
(outside the pool) for as long as it runs, and the server releases it when
that connection drops, so a killed service's jobs are seen dead at once and
a live one's are never touched. Migrations run under a transaction advisory
lock, so services starting together migrate once; the version is the
``motioncal_schema`` table's.
"""

from __future__ import annotations

import contextlib
import threading
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from service.store.base import SqlStore, StoreError, StoreFaultError
from service.store.migrations import (
    MIGRATIONS,
    SCHEMA_VERSION,
    NewerSchemaError,
    apply_migrations,
)

POOL_MAX_SIZE = 8
"""Connections per service: the job threads, the event streams and the page's reads;
a service uses a handful at once, and tens of services share one server's default
``max_connections = 100``."""
POOL_TIMEOUT_S = 10.0
"""How long a statement waits for a free connection (or for the server) before it is a
:class:`StoreFaultError`; the same as SQLite's busy timeout."""
MIGRATION_LOCK_KEY = 0x6D6F74696F6E  # "motion": one key for the schema's migrations


def owner_lock_key(owner: str) -> int:
    """The advisory lock key (a signed 64-bit integer) of service instance ``owner``."""
    return int.from_bytes(bytes.fromhex(owner)[:8], "big", signed=True)


def _psycopg() -> Any:
    try:
        import psycopg
        import psycopg_pool
    except ImportError as exc:  # a SQLite-only install
        raise StoreError(
            "database_url names a PostgreSQL server but psycopg is not installed: "
            "pip install 'psycopg[binary,pool]'"
        ) from exc
    return psycopg, psycopg_pool


class PostgresStore(SqlStore):
    """:class:`~service.store.base.Store` on a PostgreSQL database."""

    def __init__(self, url: str, service_id: str | None = None) -> None:
        psycopg, psycopg_pool = _psycopg()
        from psycopg.rows import dict_row

        self.url = url
        self.service_id = service_id or self.new_service_id()
        self.integrity_errors = (psycopg.IntegrityError,)
        self.database_errors = (psycopg.Error, psycopg_pool.PoolTimeout)
        self._liveness_lock = threading.Lock()
        try:
            # our liveness lock, on a connection of its own for as long as we run
            self._liveness = psycopg.connect(url, autocommit=True, connect_timeout=10)
            self._liveness.execute(
                "SELECT pg_advisory_lock(%s)", (owner_lock_key(self.service_id),)
            )
            with psycopg.connect(url, connect_timeout=10) as conn:
                migrate(conn)
        except psycopg.Error as exc:
            raise StoreFaultError(f"the database at {redact_url(url)}: {exc}") from None
        self._pool = psycopg_pool.ConnectionPool(
            url,
            min_size=1,
            max_size=POOL_MAX_SIZE,
            timeout=POOL_TIMEOUT_S,
            kwargs={"autocommit": True, "row_factory": dict_row},
            open=True,
        )

    def _run(self, sql: str, params: tuple[Any, ...]) -> list[dict[str, Any]]:
        with self._pool.connection() as conn:
            cursor = conn.execute(sql.replace("?", "%s"), params)
            return cursor.fetchall() if cursor.description else []

    def _owner_alive(self, owner: str) -> bool:
        key = owner_lock_key(owner)
        try:
            with self._pool.connection() as conn:  # lock and unlock on the same session
                taken = conn.execute("SELECT pg_try_advisory_lock(%s) AS t", (key,)).fetchone()
                if taken["t"]:
                    conn.execute("SELECT pg_advisory_unlock(%s)", (key,))
                return not taken["t"]
        except self.database_errors as exc:
            raise StoreFaultError(f"the database refused the operation: {exc}") from exc

    def close(self) -> None:
        self._pool.close()
        with self._liveness_lock:
            # released now, not when the server gets round to ending the session
            with contextlib.suppress(Exception):
                self._liveness.execute("SELECT pg_advisory_unlock_all()")
            self._liveness.close()


def redact_url(url: str) -> str:
    """The database URL with its password (if any) replaced by ``***``."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@", 1)
    return urlunsplit(parts._replace(netloc=netloc))


def schema_version(conn: Any) -> int:
    conn.execute("CREATE TABLE IF NOT EXISTS motioncal_schema (version INTEGER NOT NULL)")
    row = conn.execute("SELECT version FROM motioncal_schema").fetchone()
    return 0 if row is None else int(row[0])


def migrate(conn: Any, target: int = SCHEMA_VERSION) -> int:
    """Apply the missing :data:`~service.store.migrations.MIGRATIONS` steps up to ``target``
    on a (non-autocommit) psycopg connection, under the migration lock; the version reached."""
    with conn.transaction():
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (MIGRATION_LOCK_KEY,))
        current = schema_version(conn)

        def step(version: int) -> None:
            for statement in MIGRATIONS[version]:
                conn.execute(statement)
            conn.execute("DELETE FROM motioncal_schema")
            conn.execute("INSERT INTO motioncal_schema (version) VALUES (%s)", (version + 1,))

        try:
            apply_migrations(current, target, step)
        except NewerSchemaError as exc:
            raise StoreError(str(exc)) from None
        return schema_version(conn)
