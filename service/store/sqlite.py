"""The store on one SQLite file: the embedded default, for a single cell.

WAL mode, so readers never wait for the worker that writes events; one
connection shared by the service's threads under a lock. The file is created
0600 (its WAL and shared-memory files too). The schema is versioned with
``PRAGMA user_version`` (:func:`migrate`, steps in :mod:`service.store.migrations`).

An owner's liveness lock is a file ``<database>.owners/<service id>.lock`` the
store holds an exclusive ``flock`` on while it is open: the kernel drops it
when the process dies, however it dies, so another store on the same file can
tell a live owner's jobs from a dead one's.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import sqlite3
import threading
from pathlib import Path
from typing import Any

from service.store.base import SqlStore, StoreError, StoreFaultError
from service.store.migrations import (
    MIGRATIONS,
    SCHEMA_VERSION,
    NewerSchemaError,
    apply_migrations,
)

FILE_MODE = 0o600
DIR_MODE = 0o700


def _owner_lock_path(owners_dir: Path, owner: str) -> Path:
    if not owner.isalnum():  # service ids are uuid hex; never a path from the database
        raise StoreError(f"malformed job owner {owner!r}")
    return owners_dir / f"{owner}.lock"


class SqliteStore(SqlStore):
    """:class:`~service.store.base.Store` on one SQLite file; safe to share between threads."""

    integrity_errors = (sqlite3.IntegrityError,)
    database_errors = (sqlite3.Error,)

    def __init__(self, path: str | Path, service_id: str | None = None) -> None:
        self.path = Path(path)
        self.service_id = service_id or self.new_service_id()
        self._lock = threading.Lock()
        self._owners_dir = self.path.with_name(self.path.name + ".owners")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            os.close(os.open(self.path, os.O_RDWR | os.O_CREAT, FILE_MODE))
            os.chmod(self.path, FILE_MODE)
            self._owner_fd = self._hold_owner_lock()
        except OSError as exc:
            raise StoreFaultError(f"{self.path}: cannot open the database: {exc}") from None
        self._conn = sqlite3.connect(
            self.path, check_same_thread=False, isolation_level=None, timeout=10.0
        )
        self._conn.row_factory = sqlite3.Row
        try:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            migrate(self._conn)
        except (sqlite3.DatabaseError, StoreError) as exc:
            self.close()
            raise StoreError(f"{self.path}: {exc}") from None
        for suffix in ("-wal", "-shm"):
            with contextlib.suppress(OSError):
                os.chmod(f"{self.path}{suffix}", FILE_MODE)

    def _hold_owner_lock(self) -> int:
        self._owners_dir.mkdir(mode=DIR_MODE, exist_ok=True)
        fd = os.open(
            _owner_lock_path(self._owners_dir, self.service_id),
            os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW,
            FILE_MODE,
        )
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return fd

    def _run(self, sql: str, params: tuple[Any, ...]) -> list[dict[str, Any]]:
        with self._lock:
            return [dict(r) for r in self._conn.execute(sql, params).fetchall()]

    def _owner_alive(self, owner: str) -> bool:
        path = _owner_lock_path(self._owners_dir, owner)
        try:
            fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW)
        except FileNotFoundError:
            return False
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        finally:
            os.close(fd)  # closing drops the lock we may have taken
        with contextlib.suppress(OSError):
            path.unlink()
        return False

    def close(self) -> None:
        with self._lock:
            if getattr(self, "_conn", None) is not None:
                self._conn.close()
            fd = getattr(self, "_owner_fd", None)
            if fd is not None:
                os.close(fd)
                self._owner_fd = None
                with contextlib.suppress(OSError):
                    _owner_lock_path(self._owners_dir, self.service_id).unlink()


def schema_version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Apply the missing :data:`~service.store.migrations.MIGRATIONS` steps up to
    ``target``; the version reached. A database of a newer motioncal is refused."""

    def step(version: int) -> None:
        # executescript commits first; the step and its version bump are one transaction
        statements = "; ".join(MIGRATIONS[version])
        conn.executescript(
            f"BEGIN IMMEDIATE; {statements}; PRAGMA user_version = {version + 1}; COMMIT;"
        )

    try:
        apply_migrations(schema_version(conn), target, step)
    except NewerSchemaError as exc:
        raise StoreError(str(exc)) from None
    return schema_version(conn)
