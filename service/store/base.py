"""The store's interface (:class:`Store`), its records and errors, and the SQL both backends share.

A job is ``queued`` -> ``running`` -> one of ``succeeded``, ``failed``,
``cancelled``, ``dry_run``; a job that was ``queued`` or ``running`` when the
service that owned it died is marked ``interrupted`` (:meth:`Store.mark_interrupted`)
when it or another service on the same database next starts. At most one
active (queued or running) job per robot: the database enforces it with a
partial unique index, so the check is atomic across threads, processes and
services sharing one database.

Every job has an owner, the service instance (:attr:`SqlStore.service_id`)
that created it. A backend says whether an owner is alive from a lock the
owner holds for as long as it runs (SQLite: a file lock beside the database;
PostgreSQL: a session advisory lock), so recovery never touches a job whose
owner is alive, and a dead owner's jobs are freed without waiting for a
timeout.

:class:`SqlStore` holds the SQL, written once with ``?`` placeholders; a backend
supplies :meth:`SqlStore._run` (one statement, its rows as dicts) and the
owner locks. An error the database raises is a :class:`StoreFaultError`
naming its cause (disk full, read-only, the server gone).
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterable
from dataclasses import dataclass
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
EVENT_APPEND_TRIES = 5
"""Concurrent appends to one job's log (the job's thread and a cancel request) may pick
the same sequence number on PostgreSQL; the loser retries with the next one."""


class StoreError(RuntimeError):
    """The store cannot be used (a newer schema, a corrupt file, a busy data directory)."""


class StoreFaultError(StoreError):
    """The database refused an operation: disk full, read-only, unwritable, gone."""


class RobotBusyError(RuntimeError):
    """Another job is active on this robot."""

    def __init__(self, robot: str, job_id: str | None) -> None:
        super().__init__(f"robot {robot!r} is busy with job {job_id}")
        self.robot = robot
        self.job_id = job_id


class _ConflictError(Exception):
    """A unique constraint refused the statement."""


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
    cell: str | None = None
    owner: str | None = None
    frames_location: str | None = None

    @property
    def active(self) -> bool:
        return self.state in ACTIVE_STATES


@dataclass(frozen=True)
class EventRecord:
    seq: int
    created_at: float
    event: dict[str, Any]


@dataclass(frozen=True)
class CellRecord:
    """A cell as registered by the service that serves it."""

    name: str
    arm: str | None
    camera: str | None
    host: str
    service: str
    token_hash: str | None
    registered_at: float
    seen_at: float


class Store(Protocol):
    """What the service needs from persistence."""

    service_id: str

    def create_job(
        self,
        request: dict[str, Any],
        robot: str | None,
        camera: str | None,
        dry_run: bool,
        *,
        cell: str | None = None,
        frames_location: str | None = None,
    ) -> JobRecord:
        """A new ``queued`` job owned by this store's service; :class:`RobotBusyError` if
        ``robot`` has an active job (of a live owner: a dead owner's are interrupted first)."""
        ...

    def update_job(self, job_id: str, **fields: Any) -> None:
        """Set ``state``, ``started_at``, ``finished_at``, ``progress``, ``plan``,
        ``verdict`` or ``error``."""
        ...

    def get_job(self, job_id: str) -> JobRecord | None: ...

    def list_jobs(
        self, limit: int = 50, offset: int = 0, state: str | None = None, cell: str | None = None
    ) -> tuple[list[JobRecord], int]:
        """Newest first, and the total count matching ``state`` and ``cell``."""
        ...

    def delete_job(self, job_id: str) -> bool:
        """Remove a job that is not active, with its documents and events; false if there
        is no such job. :class:`RobotBusyError` for an active one."""
        ...

    def append_event(self, job_id: str, event: dict[str, Any]) -> int:
        """Store an event; its sequence number (1, 2, ...) within the job."""
        ...

    def list_events(self, job_id: str, after: int = 0) -> list[EventRecord]: ...

    def put_observations(self, job_id: str, doc: dict[str, Any]) -> None: ...

    def get_observations(self, job_id: str) -> dict[str, Any] | None: ...

    def put_result(self, job_id: str, doc: dict[str, Any]) -> None: ...

    def get_result(self, job_id: str) -> dict[str, Any] | None: ...

    def put_report(self, job_id: str, doc: dict[str, Any]) -> None:
        """The report's numbers (``service.report.report_numbers``)."""
        ...

    def get_report(self, job_id: str) -> dict[str, Any] | None: ...

    def mark_interrupted(self) -> list[str]:
        """Every ``queued``/``running`` job whose owner is not another live service
        becomes ``interrupted``; their ids."""
        ...

    def register_cell(
        self, name: str, arm: str | None, camera: str | None, host: str, token_hash: str | None
    ) -> None:
        """Say that this store's service serves cell ``name`` (insert or update)."""
        ...

    def list_cells(self) -> list[CellRecord]: ...

    def ping(self) -> bool:
        """The database answers a read."""
        ...

    def check_writable(self) -> None:
        """A real write; :class:`StoreFaultError` naming the cause if it is refused."""
        ...

    def close(self) -> None: ...


_JSON_FIELDS = ("request", "progress", "plan")
_UPDATABLE = ("state", "started_at", "finished_at", "progress", "plan", "verdict", "error")
_DOC_TABLES = ("observations", "results", "reports")


def dumps(value: Any) -> str:
    """Strict JSON; numpy values and non-finite floats (``null``) made JSON first if need be."""
    try:
        return json.dumps(value, separators=(",", ":"), allow_nan=False)
    except (TypeError, ValueError):
        return json.dumps(to_jsonable(value), separators=(",", ":"), allow_nan=False)


def _record(row: dict[str, Any]) -> JobRecord:
    values = dict(row)
    for key in _JSON_FIELDS:
        if values[key] is not None:
            values[key] = json.loads(values[key])
    values["dry_run"] = bool(values["dry_run"])
    return JobRecord(**values)


class SqlStore:
    """:class:`Store` in SQL both backends run; a backend gives :meth:`_run` and the owner
    locks (:meth:`_owner_alive`)."""

    service_id: str
    integrity_errors: tuple[type[BaseException], ...] = ()
    database_errors: tuple[type[BaseException], ...] = ()

    @staticmethod
    def new_service_id() -> str:
        return uuid.uuid4().hex

    # ----------------------------------------------------------------- backend

    def _run(self, sql: str, params: tuple[Any, ...]) -> list[dict[str, Any]]:
        """Execute one statement (``?`` placeholders) in its own transaction; its rows."""
        raise NotImplementedError

    def _owner_alive(self, owner: str) -> bool:
        """Whether the service instance ``owner`` (not this one) still holds its lock."""
        raise NotImplementedError

    def _rows(self, sql: str, params: Iterable[Any] = ()) -> list[dict[str, Any]]:
        try:
            return self._run(sql, tuple(params))
        except self.integrity_errors as exc:
            raise _ConflictError(str(exc)) from exc
        except self.database_errors as exc:
            raise StoreFaultError(f"the database refused the operation: {exc}") from exc

    # ----------------------------------------------------------------- jobs

    def create_job(
        self,
        request: dict[str, Any],
        robot: str | None,
        camera: str | None,
        dry_run: bool,
        *,
        cell: str | None = None,
        frames_location: str | None = None,
    ) -> JobRecord:
        job = JobRecord(
            uuid.uuid4().hex, "queued", robot, camera, dry_run, request, time.time(),
            cell=cell, owner=self.service_id, frames_location=frames_location,
        )  # fmt: skip
        for attempt in range(2):
            try:
                self._rows(
                    "INSERT INTO jobs (id, state, robot, camera, dry_run, request, created_at,"
                    " cell, owner, frames_location) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (
                        job.id, job.state, robot, camera, int(dry_run), dumps(request),
                        job.created_at, cell, self.service_id, frames_location,
                    ),
                )  # fmt: skip
                return job
            except _ConflictError:
                rows = self._rows(
                    "SELECT id, owner FROM jobs WHERE robot = ? AND state IN ('queued', 'running')",
                    (robot,),
                )
                holder = rows[0] if rows else None
                # a dead service's job does not hold the robot: interrupt it, try once more
                if attempt == 0 and holder is not None and self._is_dead(holder["owner"]):
                    self._interrupt_owner(holder["owner"])
                    continue
                raise RobotBusyError(str(robot), None if holder is None else holder["id"]) from None
        raise AssertionError("unreachable")

    def update_job(self, job_id: str, **fields: Any) -> None:
        unknown = set(fields) - set(_UPDATABLE)
        if unknown:
            raise KeyError(f"not updatable: {sorted(unknown)}")
        if "state" in fields and fields["state"] not in JOB_STATES:
            raise ValueError(f"unknown job state {fields['state']!r}")
        if not fields:
            return
        values = [dumps(v) if k in _JSON_FIELDS and v is not None else v for k, v in fields.items()]
        assignments = ", ".join(f"{k} = ?" for k in fields)
        self._rows(f"UPDATE jobs SET {assignments} WHERE id = ?", [*values, job_id])

    def get_job(self, job_id: str) -> JobRecord | None:
        rows = self._rows("SELECT * FROM jobs WHERE id = ?", (job_id,))
        return _record(rows[0]) if rows else None

    def list_jobs(
        self, limit: int = 50, offset: int = 0, state: str | None = None, cell: str | None = None
    ) -> tuple[list[JobRecord], int]:
        conditions = [(c, v) for c, v in (("state = ?", state), ("cell = ?", cell)) if v]
        where = ("WHERE " + " AND ".join(c for c, _ in conditions)) if conditions else ""
        params = [v for _, v in conditions]
        rows = self._rows(
            f"SELECT * FROM jobs {where} ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
            [*params, limit, offset],
        )
        total = self._rows(f"SELECT COUNT(*) AS n FROM jobs {where}", params)[0]["n"]
        return [_record(r) for r in rows], int(total)

    def delete_job(self, job_id: str) -> bool:
        job = self.get_job(job_id)
        if job is None:
            return False
        if job.active:
            raise RobotBusyError(str(job.robot), job_id)
        deleted = self._rows(
            "DELETE FROM jobs WHERE id = ? AND state NOT IN ('queued', 'running') RETURNING id",
            (job_id,),
        )
        return bool(deleted)

    # ----------------------------------------------------------------- recovery

    def _is_dead(self, owner: str | None) -> bool:
        return owner != self.service_id and (owner is None or not self._owner_alive(owner))

    def _interrupt_owner(self, owner: str | None) -> list[str]:
        rows = self._rows(
            "UPDATE jobs SET state = 'interrupted', finished_at = ?,"
            " error = COALESCE(error, 'the service stopped while the job was ' || state)"
            " WHERE state IN ('queued', 'running') AND COALESCE(owner, '') = ? RETURNING id",
            (time.time(), owner or ""),
        )
        return [r["id"] for r in rows]

    def mark_interrupted(self) -> list[str]:
        active = self._rows("SELECT DISTINCT owner FROM jobs WHERE state IN ('queued', 'running')")
        owners = {r["owner"] for r in active}
        ids: list[str] = []
        for owner in owners:
            if owner == self.service_id or self._is_dead(owner):
                ids += self._interrupt_owner(owner)
        return ids

    # ----------------------------------------------------------------- events

    def append_event(self, job_id: str, event: dict[str, Any]) -> int:
        for _ in range(EVENT_APPEND_TRIES - 1):
            try:
                return self._append_event(job_id, event)
            except _ConflictError:
                continue
        return self._append_event(job_id, event)

    def _append_event(self, job_id: str, event: dict[str, Any]) -> int:
        rows = self._rows(
            "INSERT INTO events (job_id, seq, created_at, event) SELECT ?,"
            " COALESCE(MAX(seq), 0) + 1, ?, ? FROM events WHERE job_id = ? RETURNING seq",
            (job_id, time.time(), dumps(event), job_id),
        )
        return int(rows[0]["seq"])

    def list_events(self, job_id: str, after: int = 0) -> list[EventRecord]:
        rows = self._rows(
            "SELECT seq, created_at, event FROM events WHERE job_id = ? AND seq > ? ORDER BY seq",
            (job_id, after),
        )
        return [EventRecord(r["seq"], r["created_at"], json.loads(r["event"])) for r in rows]

    # ----------------------------------------------------------------- documents

    def _put_doc(self, table: str, job_id: str, doc: dict[str, Any]) -> None:
        assert table in _DOC_TABLES
        self._rows(
            f"INSERT INTO {table} (job_id, doc, updated_at) VALUES (?, ?, ?)"
            " ON CONFLICT (job_id) DO UPDATE SET doc = excluded.doc,"
            " updated_at = excluded.updated_at",
            (job_id, dumps(doc), time.time()),
        )

    def _get_doc(self, table: str, job_id: str) -> dict[str, Any] | None:
        assert table in _DOC_TABLES
        rows = self._rows(f"SELECT doc FROM {table} WHERE job_id = ?", (job_id,))
        return json.loads(rows[0]["doc"]) if rows else None

    def put_observations(self, job_id: str, doc: dict[str, Any]) -> None:
        self._put_doc("observations", job_id, doc)

    def get_observations(self, job_id: str) -> dict[str, Any] | None:
        return self._get_doc("observations", job_id)

    def put_result(self, job_id: str, doc: dict[str, Any]) -> None:
        self._put_doc("results", job_id, doc)

    def get_result(self, job_id: str) -> dict[str, Any] | None:
        return self._get_doc("results", job_id)

    def put_report(self, job_id: str, doc: dict[str, Any]) -> None:
        self._put_doc("reports", job_id, doc)

    def get_report(self, job_id: str) -> dict[str, Any] | None:
        return self._get_doc("reports", job_id)

    # ----------------------------------------------------------------- cells

    def register_cell(
        self, name: str, arm: str | None, camera: str | None, host: str, token_hash: str | None
    ) -> None:
        now = time.time()
        self._rows(
            "INSERT INTO cells (name, arm, camera, host, service, token_hash, registered_at,"
            " seen_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET"
            " arm = excluded.arm, camera = excluded.camera, host = excluded.host,"
            " service = excluded.service, token_hash = excluded.token_hash,"
            " seen_at = excluded.seen_at",
            (name, arm, camera, host, self.service_id, token_hash, now, now),
        )

    def list_cells(self) -> list[CellRecord]:
        rows = self._rows("SELECT * FROM cells ORDER BY name")
        return [CellRecord(**r) for r in rows]

    # ----------------------------------------------------------------- health

    def ping(self) -> bool:
        try:
            return self._rows("SELECT 1 AS one")[0]["one"] == 1
        except StoreFaultError:
            return False

    def check_writable(self) -> None:
        self._rows(
            "INSERT INTO write_probes (service, written_at) VALUES (?, ?) ON CONFLICT (service)"
            " DO UPDATE SET written_at = excluded.written_at",
            (self.service_id, time.time()),
        )
