"""Persistence of calibration jobs: their request, state, plan, observations, result and events.

:class:`Store` is the one small interface the service uses; :class:`SqliteStore`
implements it on a SQLite file (WAL mode, so readers never wait for the worker
that writes events). A server database can replace it by implementing the
same methods.

A job is ``queued`` -> ``running`` -> one of ``succeeded``, ``failed``,
``cancelled``, ``dry_run``; a job that was ``queued`` or ``running`` when the
process died is marked ``interrupted`` on start-up (:meth:`Store.mark_interrupted`).
At most one active (queued or running) job per robot: the database enforces it
with a partial unique index, so the check is atomic across threads and processes.

The schema is versioned (``PRAGMA user_version``); :data:`MIGRATIONS` lists the
steps, each applied once in a transaction, and a file from a newer version is
refused rather than misread.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from solver.documents.result import to_jsonable

JOB_STATES = (
    "queued",
    "running",
    "succeeded",
    "failed",
    "cancelled",
    "dry_run",
    "interrupted",
)
ACTIVE_STATES = ("queued", "running")

# Each step takes the schema from version i to i + 1.
MIGRATIONS: tuple[str, ...] = (
    # 1: jobs, their observations, results and event logs
    """
    CREATE TABLE jobs (
        id TEXT PRIMARY KEY,
        state TEXT NOT NULL,
        robot TEXT,
        camera TEXT,
        dry_run INTEGER NOT NULL DEFAULT 0,
        request TEXT NOT NULL,
        created_at REAL NOT NULL,
        started_at REAL,
        finished_at REAL,
        progress TEXT,
        plan TEXT,
        verdict TEXT,
        error TEXT
    );
    CREATE INDEX jobs_created ON jobs (created_at);
    CREATE UNIQUE INDEX jobs_one_active_per_robot ON jobs (robot)
        WHERE state IN ('queued', 'running') AND robot IS NOT NULL;
    CREATE TABLE observations (
        job_id TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
        doc TEXT NOT NULL,
        updated_at REAL NOT NULL
    );
    CREATE TABLE results (
        job_id TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
        doc TEXT NOT NULL,
        updated_at REAL NOT NULL
    );
    CREATE TABLE events (
        job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
        seq INTEGER NOT NULL,
        created_at REAL NOT NULL,
        event TEXT NOT NULL,
        PRIMARY KEY (job_id, seq)
    );
    """,
)
SCHEMA_VERSION = len(MIGRATIONS)


class StoreError(RuntimeError):
    """The store cannot be used (a newer schema, a corrupt file)."""


class RobotBusyError(RuntimeError):
    """Another job is active on this robot."""

    def __init__(self, robot: str, job_id: str | None) -> None:
        super().__init__(f"robot {robot!r} is busy with job {job_id}")
        self.robot = robot
        self.job_id = job_id


@dataclass(frozen=True)
class JobRecord:
    """One job as stored (without its observations, result and events)."""

    id: str
    state: str
    robot: str | None
    camera: str | None
    dry_run: bool
    request: dict[str, Any]
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    progress: dict[str, Any] | None = None
    plan: dict[str, Any] | None = None
    verdict: str | None = None
    error: str | None = None

    @property
    def active(self) -> bool:
        return self.state in ACTIVE_STATES


@dataclass(frozen=True)
class EventRecord:
    seq: int
    created_at: float
    event: dict[str, Any]


class Store(Protocol):
    """What the service needs from persistence."""

    def create_job(
        self, request: dict[str, Any], robot: str | None, camera: str | None, dry_run: bool
    ) -> JobRecord:
        """A new ``queued`` job; :class:`RobotBusyError` if ``robot`` has an active job."""
        ...

    def update_job(self, job_id: str, **fields: Any) -> None:
        """Set ``state``, ``started_at``, ``finished_at``, ``progress``, ``plan``,
        ``verdict`` or ``error``."""
        ...

    def get_job(self, job_id: str) -> JobRecord | None: ...

    def list_jobs(
        self, limit: int = 50, offset: int = 0, state: str | None = None
    ) -> tuple[list[JobRecord], int]:
        """Newest first, and the total count matching ``state``."""
        ...

    def append_event(self, job_id: str, event: dict[str, Any]) -> int:
        """Store an event; its sequence number (1, 2, ...) within the job."""
        ...

    def list_events(self, job_id: str, after: int = 0) -> list[EventRecord]: ...

    def put_observations(self, job_id: str, doc: dict[str, Any]) -> None: ...

    def get_observations(self, job_id: str) -> dict[str, Any] | None: ...

    def put_result(self, job_id: str, doc: dict[str, Any]) -> None: ...

    def get_result(self, job_id: str) -> dict[str, Any] | None: ...

    def delete_job(self, job_id: str) -> bool:
        """Forget a job with its events and documents; whether it existed."""
        ...

    def mark_interrupted(self) -> list[str]:
        """Every ``queued``/``running`` job becomes ``interrupted``; their ids."""
        ...

    def ping(self) -> bool: ...

    def close(self) -> None: ...


_JSON_FIELDS = ("request", "progress", "plan")
_UPDATABLE = ("state", "started_at", "finished_at", "progress", "plan", "verdict", "error")


def _dumps(value: Any) -> str:
    """Strict JSON; numpy values and non-finite floats (``null``) made JSON first if need be."""
    try:
        return json.dumps(value, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(to_jsonable(value), separators=(",", ":"), allow_nan=False)


class SqliteStore:
    """:class:`Store` on one SQLite file; safe to share between threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(
            self.path, check_same_thread=False, isolation_level=None, timeout=10.0
        )
        self._conn.row_factory = sqlite3.Row
        try:
            self._conn.execute("PRAGMA journal_mode=WAL")
            self._conn.execute("PRAGMA foreign_keys=ON")
            self._conn.execute("PRAGMA synchronous=NORMAL")
            migrate(self._conn)
        except sqlite3.DatabaseError as exc:
            self._conn.close()
            raise StoreError(f"{self.path}: {exc}") from None

    # ----------------------------------------------------------------- helpers

    def _execute(self, sql: str, params: Iterable[Any] = ()) -> sqlite3.Cursor:
        with self._lock:
            return self._conn.execute(sql, tuple(params))

    def _record(self, row: sqlite3.Row) -> JobRecord:
        values = dict(row)
        for key in _JSON_FIELDS:
            if values[key] is not None:
                values[key] = json.loads(values[key])
        values["dry_run"] = bool(values["dry_run"])
        return JobRecord(**values)

    # ----------------------------------------------------------------- jobs

    def create_job(
        self, request: dict[str, Any], robot: str | None, camera: str | None, dry_run: bool
    ) -> JobRecord:
        job = JobRecord(uuid.uuid4().hex, "queued", robot, camera, dry_run, request, time.time())
        try:
            self._execute(
                "INSERT INTO jobs (id, state, robot, camera, dry_run, request, created_at)"
                " VALUES (?, ?, ?, ?, ?, ?, ?)",
                (job.id, job.state, robot, camera, int(dry_run), _dumps(request), job.created_at),
            )
        except sqlite3.IntegrityError:
            row = self._execute(
                "SELECT id FROM jobs WHERE robot = ? AND state IN ('queued', 'running')",
                (robot,),
            ).fetchone()
            raise RobotBusyError(str(robot), None if row is None else row["id"]) from None
        return job

    def update_job(self, job_id: str, **fields: Any) -> None:
        unknown = set(fields) - set(_UPDATABLE)
        if unknown:
            raise KeyError(f"not updatable: {sorted(unknown)}")
        if "state" in fields and fields["state"] not in JOB_STATES:
            raise ValueError(f"unknown job state {fields['state']!r}")
        if not fields:
            return
        values = [
            _dumps(v) if k in _JSON_FIELDS and v is not None else v for k, v in fields.items()
        ]
        assignments = ", ".join(f"{k} = ?" for k in fields)
        self._execute(f"UPDATE jobs SET {assignments} WHERE id = ?", [*values, job_id])

    def get_job(self, job_id: str) -> JobRecord | None:
        row = self._execute("SELECT * FROM jobs WHERE id = ?", (job_id,)).fetchone()
        return None if row is None else self._record(row)

    def list_jobs(
        self, limit: int = 50, offset: int = 0, state: str | None = None
    ) -> tuple[list[JobRecord], int]:
        where, params = ("WHERE state = ?", [state]) if state else ("", [])
        rows = self._execute(
            f"SELECT * FROM jobs {where} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
            [*params, limit, offset],
        ).fetchall()
        total = self._execute(f"SELECT COUNT(*) FROM jobs {where}", params).fetchone()[0]
        return [self._record(r) for r in rows], int(total)

    def mark_interrupted(self) -> list[str]:
        with self._lock:
            rows = self._conn.execute(
                "UPDATE jobs SET state = 'interrupted', finished_at = ?,"
                " error = COALESCE(error, 'the service stopped while the job was ' || state)"
                " WHERE state IN ('queued', 'running') RETURNING id",
                (time.time(),),
            ).fetchall()
        return [r["id"] for r in rows]

    # ----------------------------------------------------------------- events

    def append_event(self, job_id: str, event: dict[str, Any]) -> int:
        with self._lock:
            row = self._conn.execute(
                "INSERT INTO events (job_id, seq, created_at, event) SELECT ?,"
                " COALESCE(MAX(seq), 0) + 1, ?, ? FROM events WHERE job_id = ? RETURNING seq",
                (job_id, time.time(), _dumps(event), job_id),
            ).fetchone()
        return int(row["seq"])

    def list_events(self, job_id: str, after: int = 0) -> list[EventRecord]:
        rows = self._execute(
            "SELECT seq, created_at, event FROM events WHERE job_id = ? AND seq > ? ORDER BY seq",
            (job_id, after),
        ).fetchall()
        return [EventRecord(r["seq"], r["created_at"], json.loads(r["event"])) for r in rows]

    # ----------------------------------------------------------------- documents

    def _put_doc(self, table: str, job_id: str, doc: dict[str, Any]) -> None:
        self._execute(
            f"INSERT INTO {table} (job_id, doc, updated_at) VALUES (?, ?, ?)"
            " ON CONFLICT (job_id) DO UPDATE SET doc = excluded.doc,"
            " updated_at = excluded.updated_at",
            (job_id, _dumps(doc), time.time()),
        )

    def _get_doc(self, table: str, job_id: str) -> dict[str, Any] | None:
        row = self._execute(f"SELECT doc FROM {table} WHERE job_id = ?", (job_id,)).fetchone()
        return None if row is None else json.loads(row["doc"])

    def put_observations(self, job_id: str, doc: dict[str, Any]) -> None:
        self._put_doc("observations", job_id, doc)

    def get_observations(self, job_id: str) -> dict[str, Any] | None:
        return self._get_doc("observations", job_id)

    def put_result(self, job_id: str, doc: dict[str, Any]) -> None:
        self._put_doc("results", job_id, doc)

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        return self._get_doc("results", job_id)

    def delete_job(self, job_id: str) -> bool:
        # events, observations and results go with it (ON DELETE CASCADE)
        return self._execute("DELETE FROM jobs WHERE id = ?", (job_id,)).rowcount > 0

    # ----------------------------------------------------------------- lifecycle

    def ping(self) -> bool:
        try:
            return self._execute("SELECT 1").fetchone()[0] == 1
        except sqlite3.Error:
            return False

    def close(self) -> None:
        with self._lock:
            self._conn.close()


def schema_version(conn: sqlite3.Connection) -> int:
    return int(conn.execute("PRAGMA user_version").fetchone()[0])


def migrate(conn: sqlite3.Connection, target: int = SCHEMA_VERSION) -> int:
    """Apply the missing :data:`MIGRATIONS` steps up to ``target``; the version reached.

    A database written by a newer motioncal (a version above ours) is refused.
    """
    current = schema_version(conn)
    if current > SCHEMA_VERSION:
        raise StoreError(
            f"database schema version {current} is newer than this motioncal's "
            f"({SCHEMA_VERSION}); upgrade motioncal"
        )
    for version in range(current, target):
        # executescript commits first; the step and its version bump are one transaction
        conn.executescript(
            f"BEGIN IMMEDIATE; {MIGRATIONS[version]}; PRAGMA user_version = {version + 1}; COMMIT;"
        )
    return schema_version(conn)
