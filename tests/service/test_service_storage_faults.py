"""Storage faults are the job's, not the robot's (issue 12, finding 3), on real small filesystems.

Each test mounts a tmpfs of 16 MB that it creates and removes itself (the
tests run as root; where mounting is refused they skip, saying so): a data
directory whose ``jobs`` directory becomes read-only, and a data directory
that fills up while a routine is writing its frames. In both, the job ends
``failed`` naming the cause (never ``queued`` or ``running`` for ever), the
robot is free for the next job once the fault is gone, and ``/readyz`` says
not ready while the store or the directory cannot write.
"""

from __future__ import annotations

import errno
import os
import subprocess
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from test_service_server import wait_for

from service.app import create_app
from service.config import Device, Settings
from service.jobs import STORE_RETRY_S

TOKEN = "fault-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROBOTS = (
    Device("sim", "sim", "ur5e"),
    Device("slow", "sim?time_scale=1", "ur5e"),  # real-time motion: faults arrive mid-run
)
JOB_TIMEOUT_S = 120.0
FS_SIZE = "16m"
"""The database and two jobs of the simulated cell's frames (6 PNGs of ~0.6 MB each) fit; a
filler takes the rest."""


def _mount(*args: str) -> None:
    subprocess.run(["mount", *args], check=True, capture_output=True, timeout=30)


@contextmanager
def tmpfs(where: Path, size: str = FS_SIZE) -> Iterator[Path]:
    where.mkdir(parents=True, exist_ok=True)
    try:
        _mount("-t", "tmpfs", "-o", f"size={size},mode=0700", "tmpfs", str(where))
    except (OSError, subprocess.CalledProcessError) as exc:
        pytest.skip(f"cannot mount a tmpfs here (root and CAP_SYS_ADMIN are needed): {exc}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=30)


@contextmanager
def service(data_dir: Path) -> Iterator[TestClient]:
    settings = Settings(data_dir=data_dir, token=TOKEN, robots=ROBOTS, cell="fault-cell")
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        yield client


def job(client: TestClient, job_id: str) -> dict:
    return client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()


def finished(client: TestClient, job_id: str) -> dict:
    def done() -> dict | None:
        j = job(client, job_id)
        return None if j["state"] in ("queued", "running") else j

    return wait_for(done)


def active_jobs(client: TestClient) -> list[dict]:
    items = client.get("/v1/calibrations", headers=AUTH).json()["jobs"]
    return [j for j in items if j["state"] in ("queued", "running")]


def fill(directory: Path) -> Path:
    """Write a filler file until the filesystem is full; its path."""
    path = directory / f"filler-{uuid.uuid4().hex[:6]}"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
    try:
        while True:
            os.write(fd, b"\0" * 65536)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC
        try:
            while True:  # the last blocks
                os.write(fd, b"\0" * 512)
        except OSError:
            pass
    finally:
        os.close(fd)
    return path


def test_a_read_only_jobs_directory_fails_the_start_and_leaves_the_robot_free(tmp_path) -> None:
    data = tmp_path / "data"
    with service(data) as client, tmpfs(data / "jobs") as jobs:
        assert client.get("/readyz").status_code == 200
        _mount("-o", "remount,ro", str(jobs))
        ready = client.get("/readyz")
        assert ready.status_code == 503 and ready.json()["checks"]["data_dir"] is False
        for _ in range(3):  # no start leaves a job queued that blocks the next
            r = client.post("/v1/calibrations", json={"robot": "sim"}, headers=AUTH)
            assert r.status_code == 503, r.text
            assert "Read-only file system" in r.json()["detail"]
        assert active_jobs(client) == []
        failed = client.get("/v1/calibrations?state=failed", headers=AUTH).json()["jobs"]
        assert len(failed) == 3 and all("Read-only" in j["error"] for j in failed)

        _mount("-o", "remount,rw", str(jobs))
        assert client.get("/readyz").status_code == 200
        r = client.post("/v1/calibrations", json={"robot": "sim"}, headers=AUTH)
        assert r.status_code == 202, r.text
        assert finished(client, r.json()["id"])["state"] == "succeeded"


def test_a_disk_filling_up_mid_job_fails_it_with_the_cause_and_frees_the_robot(tmp_path) -> None:
    with tmpfs(tmp_path / "small") as data, service(data) as client:
        r = client.post("/v1/calibrations", json={"robot": "slow"}, headers=AUTH)
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        store = client.app.state.services.store
        events = lambda: [e.event["type"] for e in store.list_events(job_id)]  # noqa: E731
        wait_for(lambda: "frame_grabbed" in events())
        filler = fill(data)  # the disk is full while the arm is moving

        # the job ends; the store may not even take its final state, which is kept
        jobs = client.app.state.services.jobs
        wait_for(lambda: not jobs.running())
        ready = client.get("/readyz")
        assert ready.status_code == 503, ready.json()
        assert ready.json()["checks"]["data_dir"] is False
        refused = client.post("/v1/calibrations", json={"robot": "slow"}, headers=AUTH)
        assert refused.status_code in (503, 409), refused.text

        filler.unlink()  # space again: the kept outcome is written, the robot is free
        wait_for(lambda: client.get("/readyz").status_code == 200, timeout=4 * STORE_RETRY_S)
        done = finished(client, job_id)
        assert done["state"] == "failed"
        assert any(
            cause in done["error"]
            for cause in ("No space left", "disk is full", "cannot write the frame")
        ), done["error"]
        for j in client.get("/v1/calibrations", headers=AUTH).json()["jobs"]:
            assert j["state"] != "queued" and (j["state"] != "running" or j["id"] == job_id)
        nxt = client.post("/v1/calibrations", json={"robot": "sim"}, headers=AUTH)
        assert nxt.status_code == 202, nxt.text
        final = finished(client, nxt.json()["id"])
        assert final["state"] == "succeeded", final["error"]


def test_a_full_disk_refuses_a_start_with_the_cause_and_queues_nothing(tmp_path) -> None:
    with tmpfs(tmp_path / "small") as data, service(data) as client:
        filler = fill(data)
        assert client.get("/readyz").status_code == 503
        r = client.post("/v1/calibrations", json={"robot": "sim"}, headers=AUTH)
        if r.status_code == 202:  # the database had room for the row: the job fails on its own
            done = finished(client, r.json()["id"])
            assert done["state"] == "failed" and done["error"], done
        else:
            assert r.status_code == 503 and r.json()["detail"], r.text
        filler.unlink()
        wait_for(lambda: client.get("/readyz").status_code == 200, timeout=4 * STORE_RETRY_S)
        assert active_jobs(client) == []
        r = client.post("/v1/calibrations", json={"robot": "sim"}, headers=AUTH)
        assert r.status_code == 202, r.text
        assert finished(client, r.json()["id"])["state"] == "succeeded"
