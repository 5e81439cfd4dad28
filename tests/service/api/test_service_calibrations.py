"""``/v1/calibrations`` and ``/v1/devices`` on the simulated cell, through httpx (TestClient).

The routine really runs (service.routine on service.registry's ``sim`` arm and
rendered camera): a full calibration recovers the simulated mount, a dry run
moves nothing, a cancel stops the arm and keeps the observations, a busy
robot is a 409, a stop of the service leaves running jobs ``interrupted``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from service.app import create_app
from service.client import parse_sse
from service.config import Device, Settings
from service.store import SqliteStore
from sim_backend.camera import default_T_camera_tcp

TOKEN = "calibration-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB_TIMEOUT_S = 120.0
ROTATION_BOUND_DEG = 1.0
"""The hand-eye rotation the routine recovers on the simulated cell (rendered
images, tracking, refinement): the routine's own tests hold it to a few tenths
of a degree; 1 degree leaves margin for the seedless defaults used here."""

ROBOTS = (
    Device("sim", "sim", "ur5e"),
    Device("slow", "sim?time_scale=1", "ur5e"),  # real-time motion: long enough to cancel
    Device("ghost", "nosuch://127.0.0.1", "ur5e"),  # no driver serves it
)


@contextmanager
def service(data_dir: Path):
    settings = Settings(data_dir=data_dir, token=TOKEN, robots=ROBOTS, device_probe_timeout_s=10.0)
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        yield client


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    with service(tmp_path_factory.mktemp("cal")) as c:
        yield c


def start(client: TestClient, **body: Any) -> dict:
    r = client.post("/v1/calibrations", json=body, headers=AUTH)
    assert r.status_code == 202, r.text
    assert r.headers["location"] == f"/v1/calibrations/{r.json()['id']}"
    return r.json()


def finished(client: TestClient, job_id: str) -> dict:
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        job = client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()
        if job["state"] not in ("queued", "running"):
            return job
        time.sleep(0.1)
    raise TimeoutError(f"job {job_id} did not finish")


def wait_event(client: TestClient, job_id: str, kind: str) -> None:
    store = client.app.state.services.store
    deadline = time.monotonic() + JOB_TIMEOUT_S
    while time.monotonic() < deadline:
        if any(e.event.get("type") == kind for e in store.list_events(job_id)):
            return
        time.sleep(0.02)
    raise TimeoutError(f"no {kind} event")


def events(client: TestClient, job_id: str) -> list[str]:
    r = client.get(f"/v1/calibrations/{job_id}/events", headers=AUTH)
    return [e for e, _ in parse_sse(iter(r.text.splitlines()))]


@pytest.fixture(scope="module")
def calibrated(client) -> dict:
    job = start(client, robot="sim", camera="sim", plan={"n_views": 4})
    return finished(client, job["id"])


def test_a_calibration_on_the_simulated_cell_recovers_the_mount(client, calibrated) -> None:
    assert calibrated["state"] == "succeeded", calibrated["error"]
    result = calibrated["result"]
    assert result["verdict"] == calibrated["verdict"] == "ok"
    R = np.array(result["hand_eye"]["R_camera_tcp"])
    R_true = default_T_camera_tcp()[:3, :3]  # the rendered camera's ground truth
    error_deg = np.degrees(Rotation.from_matrix(R @ R_true.T).magnitude())
    assert error_deg < ROTATION_BOUND_DEG
    assert len(calibrated["plan"]["poses"]) == 4 and calibrated["plan"]["verdict"] == "ok"
    obs = client.get(f"/v1/calibrations/{calibrated['id']}/observations", headers=AUTH).json()
    assert len(obs["views"]) == 4 and all(v["points"] for v in obs["views"])
    kinds = events(client, calibrated["id"])
    assert kinds[0] == "plan" and kinds[-2:] == ["solved", "end"]
    assert kinds.count("frame_grabbed") == kinds.count("pose_reached") == 4
    assert "tracked" in kinds


def test_the_finished_calibration_exports_what_it_estimated(client, calibrated) -> None:
    r = client.get(f"/v1/calibrations/{calibrated['id']}/export?format=opencv", headers=AUTH)
    assert r.status_code == 200
    fs = cv2.FileStorage(r.text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    np.testing.assert_array_equal(
        fs.getNode("camera_matrix").mat(), calibrated["result"]["intrinsics"]["K"]
    )
    np.testing.assert_array_equal(
        fs.getNode("R_camera_tcp").mat(), calibrated["result"]["hand_eye"]["R_camera_tcp"]
    )


def test_a_dry_run_plans_and_checks_but_moves_nothing(client, tmp_path) -> None:
    job = finished(client, start(client, robot="sim", dry_run=True, plan={"n_views": 4})["id"])
    assert job["state"] == "dry_run" and job["plan"]["verdict"] == "ok"
    assert len(job["plan"]["poses"]) == 4 and job["result"] is None
    kinds = events(client, job["id"])
    assert "pose_reached" not in kinds and "frame_grabbed" not in kinds
    r = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH)
    assert r.status_code == 404


def test_operator_poses_that_cannot_calibrate_fail_before_anything_moves(client) -> None:
    start_pose = [0.4, -0.1, 0.5, np.pi, 0.0, 0.0]
    translations = [[start_pose[0] + dx, *start_pose[1:]] for dx in (0.0, 0.02, 0.04, 0.06)]
    job = finished(client, start(client, robot="sim", poses=translations)["id"])
    assert job["state"] == "failed" and "nothing was moved" in job["error"]
    assert job["plan"]["verdict"] != "ok"
    assert "pose_reached" not in events(client, job["id"])


def test_cancel_stops_a_running_routine_and_keeps_its_observations(client) -> None:
    job = start(client, robot="slow", plan={"n_views": 6})
    wait_event(client, job["id"], "frame_grabbed")
    busy = client.post("/v1/calibrations", json={"robot": "slow"}, headers=AUTH)
    assert busy.status_code == 409 and job["id"] in busy.json()["detail"]
    devices = client.get("/v1/devices", headers=AUTH).json()
    slow = next(d for d in devices["robots"] if d["name"] == "slow")
    assert slow["busy_with"] == job["id"]
    r = client.post(f"/v1/calibrations/{job['id']}/cancel", headers=AUTH)
    assert r.status_code == 202
    done = finished(client, job["id"])
    assert done["state"] == "cancelled" and "cancelled at view" in done["error"]
    kinds = events(client, job["id"])
    assert "cancel_requested" in kinds and kinds[-2:] == ["cancelled", "end"]
    assert kinds.count("pose_reached") < 6  # it stopped before the plan's end
    obs = client.get(f"/v1/calibrations/{job['id']}/observations", headers=AUTH).json()
    assert len(obs["views"]) >= 1
    again = client.post(f"/v1/calibrations/{job['id']}/cancel", headers=AUTH)
    assert again.status_code == 409


def test_devices_say_which_answer(client) -> None:
    devices = client.get("/v1/devices?probe=true", headers=AUTH).json()
    by_name = {d["name"]: d for d in devices["robots"]}
    assert by_name["sim"]["answers"] and by_name["sim"]["model"] == "ur5e"
    assert not by_name["ghost"]["answers"] and "nosuch" in by_name["ghost"]["error"]
    (camera,) = devices["cameras"]
    assert camera["name"] == "sim" and camera["answers"]


def test_a_job_on_a_device_that_does_not_answer_fails_with_the_reason(client) -> None:
    job = finished(client, start(client, robot="ghost")["id"])
    assert job["state"] == "failed" and "nosuch" in job["error"]
    assert events(client, job["id"])[-2:] == ["failed", "end"]


def test_stopping_the_service_leaves_a_running_job_interrupted(tmp_path) -> None:
    with service(tmp_path) as c:
        job = start(c, robot="slow", plan={"n_views": 6})
        wait_event(c, job["id"], "frame_grabbed")
    store = SqliteStore(tmp_path / "motioncal.db")
    try:
        stopped = store.get_job(job["id"])
        assert stopped.state == "interrupted" and stopped.error
        assert len(store.get_observations(job["id"])["views"]) >= 1
    finally:
        store.close()
