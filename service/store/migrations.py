"""The store's schema as versioned migrations, one set that SQLite and PostgreSQL both run.

Each step of :data:`MIGRATIONS` takes the schema from version ``i`` to ``i + 1``
and is a tuple of statements in the SQL both databases accept (``TEXT``,
``INTEGER``, ``DOUBLE PRECISION``, partial unique indexes, ``ON DELETE
CASCADE``). A backend applies a step and records its version in one
transaction (SQLite: ``PRAGMA user_version``; PostgreSQL: the
``motioncal_schema`` table, under an advisory lock so that services starting
together migrate once); a database at a version above :data:`SCHEMA_VERSION`
was written by a newer motioncal and is refused rather than misread.

Version 1 is the single-cell schema (jobs, observations, results, events).
Version 2 adds the fleet: cells (name, arm, camera, host, the service serving
it and its token's hash), the job's cell, its owner (the service instance
that runs it: recovery interrupts only jobs whose owner is not alive) and its
frames' location (frames stay on the cell), the report's numbers, and a
table each service writes to prove the store takes writes (``/readyz``).
"""

from __future__ import annotations

from collections.abc import Callable

MIGRATIONS: tuple[tuple[str, ...], ...] = (
    # 1: jobs, their observations, results and event logs
    (
        """CREATE TABLE jobs (
            id TEXT PRIMARY KEY,
            state TEXT NOT NULL,
            robot TEXT,
            camera TEXT,
            dry_run INTEGER NOT NULL DEFAULT 0,
            request TEXT NOT NULL,
            created_at DOUBLE PRECISION NOT NULL,
            started_at DOUBLE PRECISION,
            finished_at DOUBLE PRECISION,
            progress TEXT,
            plan TEXT,
            verdict TEXT,
            error TEXT
        )""",
        "CREATE INDEX jobs_created ON jobs (created_at)",
        """CREATE UNIQUE INDEX jobs_one_active_per_robot ON jobs (robot)
            WHERE state IN ('queued', 'running') AND robot IS NOT NULL""",
        """CREATE TABLE observations (
            job_id TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
            doc TEXT NOT NULL,
            updated_at DOUBLE PRECISION NOT NULL
        )""",
        """CREATE TABLE results (
            job_id TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
            doc TEXT NOT NULL,
            updated_at DOUBLE PRECISION NOT NULL
        )""",
        """CREATE TABLE events (
            job_id TEXT NOT NULL REFERENCES jobs (id) ON DELETE CASCADE,
            seq INTEGER NOT NULL,
            created_at DOUBLE PRECISION NOT NULL,
            event TEXT NOT NULL,
            PRIMARY KEY (job_id, seq)
        )""",
    ),
    # 2: the fleet: cells, job ownership and location, report numbers, write probes
    (
        "ALTER TABLE jobs ADD COLUMN cell TEXT",
        "ALTER TABLE jobs ADD COLUMN owner TEXT",
        "ALTER TABLE jobs ADD COLUMN frames_location TEXT",
        "CREATE INDEX jobs_cell_finished ON jobs (cell, finished_at)",
        "CREATE INDEX jobs_owner_active ON jobs (owner) WHERE state IN ('queued', 'running')",
        """CREATE TABLE cells (
            name TEXT PRIMARY KEY,
            arm TEXT,
            camera TEXT,
            host TEXT NOT NULL,
            service TEXT NOT NULL,
            token_hash TEXT,
            registered_at DOUBLE PRECISION NOT NULL,
            seen_at DOUBLE PRECISION NOT NULL
        )""",
        """CREATE TABLE reports (
            job_id TEXT PRIMARY KEY REFERENCES jobs (id) ON DELETE CASCADE,
            doc TEXT NOT NULL,
            updated_at DOUBLE PRECISION NOT NULL
        )""",
        """CREATE TABLE write_probes (
            service TEXT PRIMARY KEY,
            written_at DOUBLE PRECISION NOT NULL
        )""",
    ),
)
SCHEMA_VERSION = len(MIGRATIONS)


class NewerSchemaError(RuntimeError):
    """The database was written by a newer motioncal."""


def apply_migrations(current: int, target: int, apply_step: Callable[[int], None]) -> None:
    """Run ``apply_step(version)`` for each missing step from ``current`` up to ``target``
    (the step and its version bump are the backend's one transaction)."""
    if current > SCHEMA_VERSION:
        raise NewerSchemaError(
            f"database schema version {current} is newer than this motioncal's "
            f"({SCHEMA_VERSION}); upgrade motioncal"
        )
    for version in range(current, target):
        apply_step(version)
