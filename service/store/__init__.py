"""Persistence of calibration jobs: their request, state, plan, observations, result,
report numbers and events, and the cells that share a database.

:class:`Store` (:mod:`service.store.base`) is the one interface the service
uses; :class:`SqliteStore` implements it on a SQLite file in the data
directory (the default, for a single cell) and :class:`PostgresStore` on a
PostgreSQL server that many cells' services share (``database_url``). Both run
the same versioned :data:`MIGRATIONS`. Frames stay in the cell's data
directory; the database holds the documents and the frames' location.
:func:`open_store` picks the backend the configuration names;
:func:`claim_data_dir` keeps one service per data directory.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from service.store.base import (
    ACTIVE_STATES,
    JOB_STATES,
    CellRecord,
    EventRecord,
    JobRecord,
    RobotBusyError,
    SqlStore,
    Store,
    StoreError,
    StoreFaultError,
)
from service.store.datadir import DataDirBusyError, DataDirLock, claim_data_dir
from service.store.migrations import MIGRATIONS, SCHEMA_VERSION
from service.store.postgres import PostgresStore, redact_url
from service.store.sqlite import SqliteStore, migrate, schema_version

if TYPE_CHECKING:
    from service.config import Settings

__all__ = [
    "ACTIVE_STATES",
    "JOB_STATES",
    "MIGRATIONS",
    "SCHEMA_VERSION",
    "CellRecord",
    "DataDirBusyError",
    "DataDirLock",
    "EventRecord",
    "JobRecord",
    "PostgresStore",
    "RobotBusyError",
    "SqlStore",
    "SqliteStore",
    "Store",
    "StoreError",
    "StoreFaultError",
    "claim_data_dir",
    "migrate",
    "open_store",
    "redact_url",
    "schema_version",
]


def open_store(settings: Settings) -> Store:
    """PostgreSQL at ``settings.database_url`` when it is set, else SQLite in the data
    directory."""
    if settings.database_url:
        return PostgresStore(settings.database_url)
    return SqliteStore(settings.db_path)
