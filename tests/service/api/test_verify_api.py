"""``POST /v1/calibrations/{id}/verify`` and ``/drift`` on the simulated cell (TestClient)."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import service.verify
from service.app import create_app
from service.config import Device, Settings

TOKEN = "verify-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB_TIMEOUT_S = 180.0


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> tuple[TestClient, str]:
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("verify-api"), token=TOKEN,
        robots=(Device("sim", "sim", "ur5e"),), device_probe_timeout_s=10.0,
    )  # fmt: skip
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        r = client.post(
            "/v1/calibrations",
            json={"robot": "sim", "camera": "sim", "plan": {"n_views": 8}},
            headers=AUTH,
        )
        assert r.status_code == 202, r.text
        job_id = r.json()["id"]
        deadline = time.monotonic() + JOB_TIMEOUT_S
        while client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()["state"] in (
            "queued",
            "running",
        ):
            assert time.monotonic() < deadline, "the calibration did not finish"
            time.sleep(0.2)
        yield client, job_id


def test_verify_route_checks_the_calibration_at_new_poses(calibrated) -> None:
    client, job_id = calibrated
    r = client.post(f"/v1/calibrations/{job_id}/verify", json={"views": 3}, headers=AUTH)
    assert r.status_code == 200, r.text
    report = r.json()
    assert report["format"] == "motioncal.verification/1"
    assert report["state"] == "succeeded" and report["views"] == 3
    assert report["passed"] is True
    assert set(report["tests"]) == {"residual", "pose"}
    assert Path(report["directory"]).is_relative_to(client.app.state.services.jobs.job_dir(job_id))


def test_drift_route_dry_run_and_history(calibrated) -> None:
    client, job_id = calibrated
    r = client.post(f"/v1/calibrations/{job_id}/drift", json={"dry_run": True}, headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "dry_run" and len(r.json()["plan"]["poses"]) == 5
    checks = client.get(f"/v1/calibrations/{job_id}/drift", headers=AUTH).json()["checks"]
    assert checks == []  # a dry run estimates nothing


def test_verify_route_needs_the_token_and_a_job(calibrated) -> None:
    client, job_id = calibrated
    assert client.post(f"/v1/calibrations/{job_id}/verify").status_code == 401
    missing = "0" * len(job_id)
    r = client.post(f"/v1/calibrations/{missing}/verify", headers=AUTH)
    assert r.status_code in (404, 422)
    r = client.post(f"/v1/calibrations/{job_id}/verify", json={"views": 0}, headers=AUTH)
    assert r.status_code == 422


def _events(client: TestClient, job_id: str) -> list[dict]:
    return [e.event for e in client.app.state.services.store.list_events(job_id)]


def test_a_check_is_a_job_holding_the_robot_with_events_and_a_cancel(calibrated) -> None:
    """Issue 17: the HTTP check is a job like the others: ``wait: false`` answers 202 with
    the check job, which holds the robot (another check is a 409 naming it), streams the
    re-check's events and then a ``checked`` event with the report, and is cancelled like
    any job."""
    client, job_id = calibrated
    jobs = client.app.state.services.jobs
    r = client.post(
        f"/v1/calibrations/{job_id}/verify", json={"views": 3, "wait": False}, headers=AUTH
    )
    assert r.status_code == 202, r.text
    check_id = r.json()["id"]
    assert r.headers["location"] == f"/v1/calibrations/{check_id}"
    busy = client.post(f"/v1/calibrations/{job_id}/drift", json={"wait": False}, headers=AUTH)
    assert busy.status_code == 409 and check_id in busy.text  # the holder named
    assert jobs.wait(check_id, JOB_TIMEOUT_S)
    done = client.get(f"/v1/calibrations/{check_id}", headers=AUTH).json()
    assert done["state"] == "succeeded", done["error"]
    assert done["request"]["check_of"] == job_id and done["request"]["check"] == "verify"
    kinds = [e["type"] for e in _events(client, check_id)]
    assert "pose_reached" in kinds and "frame_grabbed" in kinds and kinds[-1] == "checked"
    checked = next(e for e in _events(client, check_id) if e["type"] == "checked")
    report = client.get(f"/v1/calibrations/{check_id}/check", headers=AUTH).json()
    assert report["passed"] is True and report["job_id"] == check_id
    assert checked["report"]["tests"] == report["tests"]
    nothing = client.get(f"/v1/calibrations/{job_id}/check", headers=AUTH)
    assert nothing.status_code == 404  # the calibration itself is no check

    r = client.post(
        f"/v1/calibrations/{job_id}/drift", json={"views": 4, "wait": False}, headers=AUTH
    )
    assert r.status_code == 202, r.text
    cancel_id = r.json()["id"]
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while "pose_reached" not in [e["type"] for e in _events(client, cancel_id)]:
        assert time.monotonic() < deadline, "the drift check did not move"
        time.sleep(0.05)
    assert client.post(f"/v1/calibrations/{cancel_id}/cancel", headers=AUTH).status_code == 202
    assert jobs.wait(cancel_id, JOB_TIMEOUT_S)
    assert client.get(f"/v1/calibrations/{cancel_id}", headers=AUTH).json()["state"] == "cancelled"
    history = client.get(f"/v1/calibrations/{job_id}/drift", headers=AUTH).json()["checks"]
    assert all(c["state"] == "succeeded" for c in history)  # the cancelled one estimated nothing


class _Gate:
    """Replaces ``owner[key]`` (or ``owner.key``) with a call that says it was entered and
    waits for :attr:`open` before the original runs."""

    def __init__(self, monkeypatch, owner: Any, key: str) -> None:
        self.entered, self.open = threading.Event(), threading.Event()
        is_map = isinstance(owner, dict)
        original = owner[key] if is_map else getattr(owner, key)

        def gated(*args: Any, **kwargs: Any) -> Any:
            self.entered.set()
            self.open.wait(JOB_TIMEOUT_S)
            return original(*args, **kwargs)

        if is_map:
            monkeypatch.setitem(owner, key, gated)
        else:
            monkeypatch.setattr(owner, key, gated)


@pytest.mark.parametrize(
    ("where", "stage"),
    [(lambda: (service.verify, "IncrementalTracker"), "tracking"),
     (lambda: (service.verify.ESTIMATES, "drift"), "comparing")],
    ids=["tracking", "comparing"],
)  # fmt: skip
def test_a_cancel_after_the_check_routine_returned_ends_the_check_cancelled(
    calibrated, monkeypatch, where, stage
) -> None:
    """Issue 17: a check job cancelled after its routine returned (tracking the re-check's
    views, comparing them with the calibration) is taken (202) and ends ``cancelled``: no
    report, no ``checked`` event, nothing in the drift history."""
    client, job_id = calibrated
    gate = _Gate(monkeypatch, *where())
    before = client.get(f"/v1/calibrations/{job_id}/drift", headers=AUTH).json()["checks"]
    r = client.post(
        f"/v1/calibrations/{job_id}/drift", json={"views": 3, "wait": False}, headers=AUTH
    )
    assert r.status_code == 202, r.text
    check_id = r.json()["id"]
    try:
        assert gate.entered.wait(JOB_TIMEOUT_S), f"the check never reached {stage}"
        assert "pose_reached" in [e["type"] for e in _events(client, check_id)]
        answer = client.post(f"/v1/calibrations/{check_id}/cancel", headers=AUTH)
    finally:
        gate.open.set()
    assert answer.status_code == 202, answer.text
    assert client.app.state.services.jobs.wait(check_id, JOB_TIMEOUT_S)
    job = client.get(f"/v1/calibrations/{check_id}", headers=AUTH).json()
    assert job["state"] == "cancelled", job["error"]
    assert job["error"] == f"cancelled after the re-check's routine ({stage})"
    kinds = [e["type"] for e in _events(client, check_id)]
    assert "checked" not in kinds and kinds[-1] == "cancelled"
    assert client.get(f"/v1/calibrations/{check_id}/check", headers=AUTH).status_code == 404
    after = client.get(f"/v1/calibrations/{job_id}/drift", headers=AUTH).json()["checks"]
    assert after == before
