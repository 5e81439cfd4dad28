"""service.store: jobs, documents and events persist; one active job per robot; migrations."""

from __future__ import annotations

import sqlite3
import threading

import pytest

from service.store import (
    MIGRATIONS,
    SCHEMA_VERSION,
    RobotBusyError,
    SqliteStore,
    StoreError,
    migrate,
    schema_version,
)


@pytest.fixture
def store(tmp_path):
    s = SqliteStore(tmp_path / "db.sqlite")
    yield s
    s.close()


def test_a_job_round_trips_and_survives_reopening(tmp_path) -> None:
    path = tmp_path / "db.sqlite"
    s = SqliteStore(path)
    job = s.create_job({"method": "auto"}, "arm1", "cam1", dry_run=False)
    s.update_job(job.id, state="running", started_at=12.5, progress={"index": 2, "total": 6})
    s.put_observations(job.id, {"views": [1]})
    s.put_observations(job.id, {"views": [1, 2]})  # an upsert, not a second row
    s.put_result(job.id, {"verdict": "ok"})
    for t in ("plan", "progress"):
        s.append_event(job.id, {"type": t})
    s.close()

    s = SqliteStore(path)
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


def test_concurrent_claims_from_two_connections_admit_exactly_one(tmp_path) -> None:
    path = tmp_path / "db.sqlite"
    stores = [SqliteStore(path), SqliteStore(path)]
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
    for s in stores:
        s.close()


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


def test_the_database_is_in_wal_mode_at_the_current_schema_version(store) -> None:
    conn = sqlite3.connect(store.path)
    assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert schema_version(conn) == SCHEMA_VERSION == len(MIGRATIONS)
    conn.close()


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
