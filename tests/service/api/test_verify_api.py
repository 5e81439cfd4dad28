"""``POST /v1/calibrations/{id}/verify`` and ``/drift`` on the simulated cell (TestClient)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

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
