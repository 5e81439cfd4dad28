"""``POST /v1/calibrations/{id}/cancel`` in every stage: its answer is the job's final state.

On the simulated cell through httpx (TestClient), the routine really running. Each
test holds the job at one stage (the stage's function waits on an event the test
releases after the cancel's answer: no sleep races), cancels, releases:

- held while tracking or solving (after the last view): 202, and the job ends
  ``cancelled`` (seen under load in tests/service/test_service_fleet.py: it
  succeeded);
- held after the routine's last look at the cancel, before the job's outcome is
  decided: 202, ``cancelled``, its result not kept;
- held once the outcome is decided (the report being written): 409, ``succeeded``,
  and no ``cancel_requested`` on its stream.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

import service.jobs
import service.routine
from service.app import create_app
from service.config import Device, Settings

TOKEN = "cancel-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB_TIMEOUT_S = 120.0
HOLD_TIMEOUT_S = 60.0
JOB = {"robot": "sim", "camera": "sim", "plan": {"n_views": 4}}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("cancel"), token=TOKEN,
        robots=(Device("sim", "sim", "ur5e"),), device_probe_timeout_s=10.0,
    )  # fmt: skip
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


class Hold:
    """``owner.name`` replaced by a call that waits for :attr:`release` (before the
    original runs, or after it returned when ``after``); :attr:`entered` says it waits."""

    def __init__(self, monkeypatch, owner: Any, name: str, after: bool = False) -> None:
        self.entered, self.release = threading.Event(), threading.Event()
        original: Callable[..., Any] = getattr(owner, name)

        def held(*args: Any, **kwargs: Any) -> Any:
            if not after:
                self._wait()
            value = original(*args, **kwargs)
            if after:
                self._wait()
            return value

        monkeypatch.setattr(owner, name, held)

    def _wait(self) -> None:
        self.entered.set()
        self.release.wait(HOLD_TIMEOUT_S)


def _cancel_while_held(client: TestClient, hold: Hold) -> tuple[Any, dict[str, Any]]:
    """Start the job, cancel it once held, release it; the cancel's answer, the job."""
    r = client.post("/v1/calibrations", json=JOB, headers=AUTH)
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    try:
        assert hold.entered.wait(JOB_TIMEOUT_S), "the job never reached the held stage"
        answer = client.post(f"/v1/calibrations/{job_id}/cancel", headers=AUTH)
    finally:
        hold.release.set()
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        job = client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()
        if job["state"] not in ("queued", "running"):
            return answer, job
        time.sleep(0.05)
    raise TimeoutError(f"job {job_id} did not finish")


def _kinds(client: TestClient, job_id: str) -> list[str]:
    return [e.event.get("type") for e in client.app.state.services.store.list_events(job_id)]


def _job_dir(client: TestClient, job_id: str) -> Path:
    return client.app.state.services.jobs.job_dir(job_id)


def test_a_cancel_while_tracking_is_taken_and_ends_the_job_cancelled(client, monkeypatch) -> None:
    hold = Hold(monkeypatch, service.routine._Tracking, "all_views")
    answer, job = _cancel_while_held(client, hold)
    assert answer.status_code == 202, answer.text
    assert job["state"] == "cancelled", job["error"]
    assert job["error"] == "cancelled at view 4 of 4 (tracking)"
    assert job["result"] is None and job["verdict"] is None
    kinds = _kinds(client, job["id"])
    assert "cancel_requested" in kinds and kinds[-1] == "cancelled" and "solved" not in kinds
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    assert len(obs["views"]) == 4 and all(v["points"] for v in obs["views"])


def test_a_cancel_while_solving_is_taken_and_ends_the_job_cancelled(client, monkeypatch) -> None:
    hold = Hold(monkeypatch, service.routine, "solve_reporting")
    answer, job = _cancel_while_held(client, hold)
    assert answer.status_code == 202, answer.text
    assert job["state"] == "cancelled", job["error"]
    assert job["error"] == "cancelled at view 4 of 4 (solving)"
    assert job["result"] is None
    assert not (_job_dir(client, job["id"]) / "result.json").exists()
    assert "solved" not in _kinds(client, job["id"])


def test_a_cancel_after_the_solve_before_the_outcome_is_decided_still_cancels(
    client, monkeypatch
) -> None:
    hold = Hold(monkeypatch, service.routine._Run, "solve", after=True)
    answer, job = _cancel_while_held(client, hold)
    assert answer.status_code == 202, answer.text
    assert job["state"] == "cancelled", job["error"]
    assert job["error"] == "cancelled after it finished; no result kept"
    assert job["result"] is None and job["verdict"] is None
    assert not (_job_dir(client, job["id"]) / "result.json").exists()
    assert _kinds(client, job["id"])[-1] == "cancelled"


def test_a_cancel_once_the_outcome_is_decided_is_refused_and_the_job_succeeds(
    client, monkeypatch
) -> None:
    hold = Hold(monkeypatch, service.jobs, "build_job_report")
    answer, job = _cancel_while_held(client, hold)
    assert answer.status_code == 409, answer.text
    assert "(finishing)" in answer.json()["detail"]
    assert job["state"] == "succeeded", job["error"]
    assert job["verdict"] == "ok" and job["result"] is not None
    assert "cancel_requested" not in _kinds(client, job["id"])
