"""Eye-to-hand through the HTTP API: a calibration job on the simulated fixed camera,
its result and exports, and ``POST /v1/solve`` of ``mount: "fixed"`` observations."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation

from service.app import create_app
from service.config import Device, Settings
from sim_backend.fixed_cell import fixed_scene, nominal_fixed_camera, true_fixed_camera
from sim_backend.synthetic import seed000_pinhole_camera

TOKEN = "fixed-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JOB_TIMEOUT_S = 180.0


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory):
    settings = Settings(
        data_dir=tmp_path_factory.mktemp("fixed"),
        token=TOKEN,
        robots=(Device("sim", "sim", "ur5e"),),
        cameras=(Device("sim", "sim"), Device("stand", "sim?mount=fixed")),
    )
    with TestClient(create_app(settings), base_url="http://localhost") as c:
        yield c


def _finished(client: TestClient, job_id: str) -> dict:
    """The job once it has finished: its event stream ends with it (``end``)."""
    r = client.get(f"/v1/calibrations/{job_id}/events", headers=AUTH, timeout=JOB_TIMEOUT_S)
    assert "event: end" in r.text
    return client.get(f"/v1/calibrations/{job_id}", headers=AUTH).json()


@pytest.fixture(scope="module")
def fixed_job(client: TestClient) -> dict:
    r = client.post(
        "/v1/calibrations", json={"robot": "sim", "camera": "stand", "plan": {"n_views": 6}},
        headers=AUTH,
    )  # fmt: skip
    assert r.status_code == 202, r.text
    return _finished(client, r.json()["id"])


def test_a_job_on_the_fixed_camera_solves_its_pose_in_the_base_frame(
    client: TestClient, fixed_job: dict
) -> None:
    assert fixed_job["state"] == "succeeded", fixed_job["error"]
    result = fixed_job["result"]
    assert result["mount"] == "fixed" and result["verdict"] == "ok"
    assert fixed_job["plan"]["predicted"]["mount"] == "fixed"
    obs = client.get(f"/v1/calibrations/{fixed_job['id']}/observations", headers=AUTH).json()
    assert obs["mount"] == "fixed"
    # the simulated stand (sim_backend.fixed_cell): 0.89 m from the base along -y, looking
    # along +y; to a millimetre and a tenth of a degree (the routine's tests are tighter)
    truth = true_fixed_camera(nominal_fixed_camera())
    t = np.array(result["base_camera"]["t_base_camera"])
    assert np.linalg.norm(t - truth[:3, 3]) < 1e-3
    R = np.array(result["base_camera"]["R_base_camera"])
    assert np.degrees(Rotation.from_matrix(R @ truth[:3, :3].T).magnitude()) < 0.1
    assert R[:, 2] @ [0.0, 1.0, 0.0] > 0.99


def test_the_exports_of_a_fixed_camera(client: TestClient, fixed_job: dict) -> None:
    url = f"/v1/calibrations/{fixed_job['id']}/export"
    urdf = client.get(url, params={"format": "urdf"}, headers=AUTH)
    assert urdf.status_code == 200, urdf.text
    joint = ET.fromstring(urdf.text).find("joint")
    assert joint is not None and joint.find("parent").get("link") == "base_link"
    handeye = client.get(url, params={"format": "easy_handeye"}, headers=AUTH)
    assert handeye.status_code == 200, handeye.text
    doc = yaml.safe_load(handeye.text)
    assert doc["parameters"]["eye_on_hand"] is False
    R = np.array(fixed_job["result"]["base_camera"]["R_base_camera"])
    tr = doc["transformation"]
    q = [tr["qx"], tr["qy"], tr["qz"], tr["qw"]]
    assert np.allclose(Rotation.from_quat(q).as_matrix(), R)


def test_solve_takes_fixed_observations(client: TestClient) -> None:
    doc, truth = fixed_scene(np.random.default_rng(7), camera=seed000_pinhole_camera())
    r = client.post("/v1/solve", json=doc, headers=AUTH)
    assert r.status_code == 200, r.text
    result = r.json()
    assert result["mount"] == "fixed" and result["hand_eye"] is None
    t = np.array(result["base_camera"]["t_base_camera"])
    assert np.allclose(t, truth.T_base_camera[:3, 3], atol=1e-8)
