"""service.store: jobs, documents and events persist; one active job per robot; migrations.

Every test that takes ``open_db`` or ``store`` runs against both backends: SQLite in
the test's directory and a real PostgreSQL server (``tests/service/conftest.py``),
each on a fresh database.
"""

from __future__ import annotations

import os
import signal
import sqlite3
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from service.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    PostgresStore,
    RobotBusyError,
    SqliteStore,
    StoreError,
    migrate,
    schema_version,
)


@pytest.fixture(params=["sqlite", "postgres"])
def open_db(request, tmp_path):
    """Opens a store on the test's one database (each call a new connection, as a
    second process or service would have)."""
    opened = []
    if request.param == "sqlite":
        path = tmp_path / "db.sqlite"

        def opener():
            opened.append(SqliteStore(path))
            return opened[-1]
    else:
        url = request.getfixturevalue("postgres_url")

        def opener():
            opened.append(PostgresStore(url))
            return opened[-1]

    opener.kind = request.param
    opener.target = str(path) if request.param == "sqlite" else url
    yield opener
    for s in opened:
        s.close()


@pytest.fixture
def store(open_db):
    return open_db()


def test_a_job_round_trips_and_survives_reopening(open_db) -> None:
    s = open_db()
    job = s.create_job({"method": "auto"}, "arm1", "cam1", dry_run=False)
    s.update_job(job.id, state="running", started_at=12.5, progress={"index": 2, "total": 6})
    s.put_observations(job.id, {"views": [1]})
    s.put_observations(job.id, {"views": [1, 2]})  # an upsert, not a second row
    s.put_result(job.id, {"verdict": "ok"})
    for t in ("plan", "progress"):
        s.append_event(job.id, {"type": t})
    s.close()

    s = open_db()
    got = s.get_job(job.id)
    assert got is not None
    assert (got.state, got.robot, got.camera, got.dry_run) == ("running", "arm1", "cam1", False)
    assert got.request == {"method": "auto"}
    assert got.progress == {"index": 2, "total": 6} and got.started_at == 12.5
    assert s.get_observations(job.id) == {"views": [1, 2]}
    assert s.get_result(job.id) == {"verdict": "ok"}
    assert [e.event["type"] for e in s.list_events(job.id)] == ["plan", "progress"]
    assert s.get_job("0" * 32) is None and s.get_result("0" * 32) is None
    s.close()


def test_events_are_numbered_per_job_and_listed_after_a_sequence_number(store) -> None:
    a = store.create_job({}, "r1", None, False)
    b = store.create_job({}, "r2", None, False)
    seqs = [store.append_event(a.id, {"i": i}) for i in range(5)]
    assert seqs == [1, 2, 3, 4, 5]
    assert store.append_event(b.id, {"i": 0}) == 1
    assert [e.seq for e in store.list_events(a.id, after=3)] == [4, 5]
    assert [e.event["i"] for e in store.list_events(a.id, after=3)] == [3, 4]


def test_one_active_job_per_robot(store) -> None:
    first = store.create_job({}, "arm", None, False)
    with pytest.raises(RobotBusyError) as err:
        store.create_job({}, "arm", None, False)
    assert err.value.job_id == first.id
    store.create_job({}, "other-arm", None, False)  # another robot is free
    store.update_job(first.id, state="running")
    with pytest.raises(RobotBusyError):
        store.create_job({}, "arm", None, True)
    store.update_job(first.id, state="succeeded")
    store.create_job({}, "arm", None, False)  # free again


def test_concurrent_claims_from_two_connections_admit_exactly_one(open_db) -> None:
    stores = [open_db(), open_db()]
    barrier = threading.Barrier(8)
    outcomes: list[str] = []

    def claim(i: int) -> None:
        barrier.wait(timeout=10)
        try:
            stores[i % 2].create_job({"i": i}, "arm", None, False)
            outcomes.append("started")
        except RobotBusyError:
            outcomes.append("busy")

    threads = [threading.Thread(target=claim, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=20)
    assert sorted(outcomes) == ["busy"] * 7 + ["started"]


def test_mark_interrupted_touches_only_active_jobs(store) -> None:
    running = store.create_job({}, "a", None, False)
    store.update_job(running.id, state="running")
    queued = store.create_job({}, "b", None, False)
    done = store.create_job({}, "c", None, False)
    store.update_job(done.id, state="succeeded")
    assert sorted(store.mark_interrupted()) == sorted([running.id, queued.id])
    for job_id in (running.id, queued.id):
        job = store.get_job(job_id)
        assert job.state == "interrupted" and job.finished_at is not None
        assert "stopped while the job was" in job.error
    assert store.get_job(done.id).state == "succeeded"
    assert store.mark_interrupted() == []


def test_listing_is_newest_first_with_a_total_and_a_state_filter(store) -> None:
    ids = [store.create_job({"i": i}, f"r{i}", None, False).id for i in range(5)]
    store.update_job(ids[1], state="failed", error="x")
    jobs, total = store.list_jobs(limit=2, offset=1)
    assert total == 5 and [j.request["i"] for j in jobs] == [3, 2]
    failed, n = store.list_jobs(state="failed")
    assert n == 1 and failed[0].id == ids[1] and failed[0].error == "x"


def test_documents_with_numpy_values_or_non_finite_numbers_are_stored_as_json(store) -> None:
    import numpy as np

    job = store.create_job({}, None, None, False)
    store.put_result(job.id, {"K": np.eye(3), "rms": np.float64(0.5), "bad": float("nan")})
    assert store.get_result(job.id) == {
        "K": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "rms": 0.5,
        "bad": None,
    }


def test_updates_are_checked(store) -> None:
    job = store.create_job({}, None, None, False)
    with pytest.raises(ValueError, match="unknown job state"):
        store.update_job(job.id, state="exploded")
    with pytest.raises(KeyError):
        store.update_job(job.id, robot="elsewhere")


def test_the_database_is_in_wal_mode_at_the_current_schema_version(tmp_path) -> None:
    store = SqliteStore(tmp_path / "db.sqlite")
    conn = sqlite3.connect(store.path)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert schema_version(conn) == SCHEMA_VERSION == len(MIGRATIONS)
    conn.close()
    store.close()


def test_migration_steps_apply_once_and_a_newer_schema_is_refused(tmp_path) -> None:
    path = tmp_path / "db.sqlite"
    conn = sqlite3.connect(path, isolation_level=None)
    assert migrate(conn, target=0) == 0
    assert migrate(conn) == SCHEMA_VERSION
    assert migrate(conn) == SCHEMA_VERSION  # idempotent
    conn.execute(f"PRAGMA user_version = {SCHEMA_VERSION + 1}")
    conn.close()
    with pytest.raises(StoreError, match="newer than this motioncal"):
        SqliteStore(path)


def test_a_file_that_is_not_a_database_is_refused(tmp_path) -> None:
    path = tmp_path / "db.sqlite"
    path.write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError):
        SqliteStore(path)


# --------------------------------------------------------------------------- the fleet

ROOT = Path(__file__).resolve().parents[2]
KILLED_OWNER = """
import sys, time
from service.store import PostgresStore, SqliteStore
kind, target = sys.argv[1:3]
store = SqliteStore(target) if kind == "sqlite" else PostgresStore(target)
job = store.create_job({}, "arm", None, False)
store.update_job(job.id, state="running")
print(job.id, flush=True)
time.sleep(120)
"""


def test_a_live_owners_jobs_are_left_alone_and_a_closed_owners_interrupted(open_db) -> None:
    first, second = open_db(), open_db()
    job = first.create_job({}, "arm", None, False)
    first.update_job(job.id, state="running")
    assert second.mark_interrupted() == []  # its owner is alive
    assert second.get_job(job.id).state == "running"
    with pytest.raises(RobotBusyError):
        second.create_job({}, "arm", None, False)
    first.close()  # the owner goes away without finishing its job
    assert second.mark_interrupted() == [job.id]
    assert second.get_job(job.id).state == "interrupted"


def test_a_dead_owners_job_does_not_hold_the_robot(open_db) -> None:
    first, second = open_db(), open_db()
    stale = first.create_job({}, "arm", None, False)
    first.close()
    fresh = second.create_job({}, "arm", None, False)  # frees the robot on the way
    assert second.get_job(stale.id).state == "interrupted"
    assert second.get_job(fresh.id).owner == second.service_id


def test_a_process_killed_mid_job_leaves_it_to_the_next_store(open_db) -> None:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    child = subprocess.Popen(
        [sys.executable, "-c", KILLED_OWNER, open_db.kind, open_db.target],
        stdout=subprocess.PIPE, env=env, cwd=ROOT,
    )  # fmt: skip
    try:
        job_id = child.stdout.readline().decode().strip()
        assert len(job_id) == 32
        survivor = open_db()
        assert survivor.mark_interrupted() == []  # the child is alive and owns it
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        deadline = time.monotonic() + 10  # the server notices the dropped session
        while not (ids := survivor.mark_interrupted()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ids == [job_id]
        assert survivor.get_job(job_id).state == "interrupted"
        survivor.create_job({}, "arm", None, False)  # the robot is free
    finally:
        child.kill()
        child.wait(timeout=10)


def test_a_finished_job_is_deleted_with_its_documents_and_an_active_one_refused(store) -> None:
    job = store.create_job({}, "arm", None, False)
    with pytest.raises(RobotBusyError):
        store.delete_job(job.id)
    store.append_event(job.id, {"type": "plan"})
    store.put_result(job.id, {"verdict": "ok"})
    store.put_report(job.id, {"parameters": []})
    store.update_job(job.id, state="succeeded")
    assert store.delete_job(job.id) is True
    assert store.get_job(job.id) is None and store.get_result(job.id) is None
    assert store.get_report(job.id) is None and store.list_events(job.id) == []
    assert store.delete_job(job.id) is False


def test_cells_register_once_and_jobs_list_by_cell(store) -> None:
    store.register_cell("cell-1", "ur", "oak", "host-a", "h1")
    store.register_cell("cell-2", "ur", "sim", "host-b", None)
    store.register_cell("cell-1", "ur10", "oak", "host-a", "h2")  # re-registered
    cells = store.list_cells()
    assert [(c.name, c.arm, c.token_hash) for c in cells] == [
        ("cell-1", "ur10", "h2"),
        ("cell-2", "ur", None),
    ]
    assert all(c.service == store.service_id and c.seen_at >= c.registered_at for c in cells)
    a = store.create_job({}, "r1", None, False, cell="cell-1", frames_location="host-a:/d")
    store.create_job({}, "r2", None, False, cell="cell-2")
    jobs, total = store.list_jobs(cell="cell-1")
    assert total == 1 and jobs[0].id == a.id and jobs[0].frames_location == "host-a:/d"


def test_the_store_takes_a_write_probe(store) -> None:
    store.check_writable()
    store.check_writable()
    assert store.ping()


def test_the_sqlite_file_is_private(tmp_path) -> None:
    store = SqliteStore(tmp_path / "db.sqlite")
    store.create_job({}, None, None, False)
    for name in ("db.sqlite", "db.sqlite-wal", "db.sqlite-shm"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o600, name
    store.close()


def _previous_schema_job(conn, placeholder: str) -> None:
    conn.execute(
        "INSERT INTO jobs (id, state, robot, camera, dry_run, request, created_at)"
        f" VALUES ({', '.join([placeholder] * 7)})",
        ("a" * 32, "running", "arm", "cam", 0, '{"method": "auto"}', 1.5e9),
    )


def test_sqlite_migrates_a_previous_schema_keeping_its_jobs(tmp_path) -> None:
    path = tmp_path / "db.sqlite"
    conn = sqlite3.connect(path, isolation_level=None)
    assert migrate(conn, target=1) == 1  # the schema motioncal had before the fleet
    _previous_schema_job(conn, "?")
    conn.close()
    store = SqliteStore(path)
    assert schema_version(store._conn) == SCHEMA_VERSION
    job = store.get_job("a" * 32)
    assert (job.state, job.robot, job.request, job.owner, job.cell) == (
        "running", "arm", {"method": "auto"}, None, None,
    )  # fmt: skip
    assert store.mark_interrupted() == ["a" * 32]  # no owner: nobody alive holds it
    store.close()


def test_postgres_migrates_an_empty_and_a_previous_schema_and_refuses_a_newer(
    postgres_server,
) -> None:
    import psycopg

    from service.store import postgres

    empty = postgres_server.create_database()
    with psycopg.connect(empty) as conn:
        assert postgres.migrate(conn, target=0) == 0
        assert postgres.migrate(conn) == SCHEMA_VERSION
        assert postgres.migrate(conn) == SCHEMA_VERSION  # idempotent

    previous = postgres_server.create_database()
    with psycopg.connect(previous) as conn:
        assert postgres.migrate(conn, target=1) == 1
        _previous_schema_job(conn, "%s")
        conn.commit()
    store = PostgresStore(previous)
    job = store.get_job("a" * 32)
    assert (job.state, job.robot, job.request, job.owner) == (
        "running",
        "arm",
        {"method": "auto"},
        None,
    )
    assert store.mark_interrupted() == ["a" * 32]
    store.close()
    with psycopg.connect(previous) as conn:
        assert postgres.schema_version(conn) == SCHEMA_VERSION
        conn.execute("UPDATE motioncal_schema SET version = %s", (SCHEMA_VERSION + 1,))
        conn.commit()
    with pytest.raises(StoreError, match="newer than this motioncal"):
        PostgresStore(previous)


def test_services_starting_together_on_an_empty_postgres_migrate_once(postgres_url) -> None:
    stores: list = []
    errors: list = []
    barrier = threading.Barrier(4)

    def open_one() -> None:
        barrier.wait(timeout=10)
        try:
            stores.append(PostgresStore(postgres_url))
        except Exception as exc:
            errors.append(exc)

    threads = [threading.Thread(target=open_one) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert errors == [] and len(stores) == 4
    for s in stores:
        s.close()


def test_the_configuration_picks_the_backend_and_hides_the_password(tmp_path, postgres_url) -> None:
    from service.config import load_settings
    from service.store import open_store

    env = {"MOTIONCAL_DATA_DIR": str(tmp_path)}
    default = open_store(load_settings(env=env))
    assert isinstance(default, SqliteStore) and default.path == tmp_path / "motioncal.db"
    default.close()
    shared = open_store(load_settings(env={**env, "MOTIONCAL_DATABASE_URL": postgres_url}))
    assert isinstance(shared, PostgresStore)
    shared.close()
    secret = load_settings(env={**env, "MOTIONCAL_DATABASE_URL": "postgresql://u:pw@db/x"})
    assert secret.redacted()["store"]["database_url"] == "postgresql://u:***@db/x"
