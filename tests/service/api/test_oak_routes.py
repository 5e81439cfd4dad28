"""``POST /v1/calibrations/{id}/export`` over a factory calibration and
``POST /v1/calibrations/{id}/flash`` (service/api/oak.py), against a simulated OAK's
EEPROM (sim_backend.stereo_rig.SimOakEeprom) in place of the device."""

from __future__ import annotations

import json

import depthai as dai
import numpy as np
import pytest
from fastapi.testclient import TestClient

import service.oak_calibration as oak_calibration
from drivers.oak import calibration_document
from service.app import create_app
from service.config import Device, Settings
from service.oak_calibration import BEFORE_FILE
from sim_backend.stereo_rig import (
    FACTORY_IDENTITY,
    OAKD_BASELINE_M,
    SimOakEeprom,
    oak_factory_calibration,
    seed001_scene,
)
from solver.documents.observations import parse_observations
from solver.refine import solve_refine

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
S = dai.CameraBoardSocket


class ClosableEeprom(SimOakEeprom):
    closed = 0

    def close(self) -> None:
        self.closed += 1


@pytest.fixture(scope="module")
def rig():
    rng = np.random.default_rng(11)
    doc, truth = seed001_scene(rng, baseline_m=OAKD_BASELINE_M, noise_px=0.3, n_points=80)
    factory = oak_factory_calibration(truth.rig, rng)
    result = solve_refine(parse_observations(doc), distortion="none")
    assert result["verdict"] == "ok"
    return doc, factory, result


@pytest.fixture
def service(tmp_path, rig, monkeypatch):
    doc, factory, result = rig
    device = ClosableEeprom(factory)
    monkeypatch.setattr(oak_calibration, "open_device", lambda device_id=None: device)
    settings = Settings(data_dir=tmp_path, token=TOKEN, cameras=(Device("oak", "oak://SIMULATED"),))
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        store = client.app.state.services.store
        job = store.create_job({"method": "refine"}, None, "oak", False)
        store.put_observations(job.id, doc)
        store.put_result(job.id, result)
        store.update_job(job.id, state="succeeded", verdict="ok", finished_at=2.0)
        yield client, job.id, device, tmp_path / "jobs" / job.id


def test_the_depthai_export_over_a_factory_file_keeps_the_device_identity(service, rig) -> None:
    client, job_id, _, _ = service
    _, factory, result = rig
    r = client.post(
        f"/v1/calibrations/{job_id}/export",
        headers=AUTH,
        content=json.dumps(factory.eepromToJson()),
    )
    assert r.status_code == 200, r.text
    assert r.headers["X-Motioncal-Significant"]
    handler = dai.CalibrationHandler.fromJson(r.json())
    eeprom = handler.getEepromData()
    assert eeprom.productName == FACTORY_IDENTITY["productName"]
    assert eeprom.boardName == FACTORY_IDENTITY["boardName"]
    K = np.float32(result["intrinsics"]["K"]).astype(float)
    np.testing.assert_allclose(handler.getCameraIntrinsics(S.CAM_B), K, rtol=1e-6)
    # the same from the server's own device
    r2 = client.post(f"/v1/calibrations/{job_id}/export?factory=device", headers=AUTH)
    assert r2.status_code == 200 and r2.json() == r.json()
    bad = client.post(f"/v1/calibrations/{job_id}/export", headers=AUTH, content=b'{"x": 1}')
    assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "body"
    none = client.post(f"/v1/calibrations/{job_id}/export", headers=AUTH)
    assert none.status_code == 422


def test_flash_needs_a_confirmation_saves_the_old_one_and_writes_the_user_area(service) -> None:
    client, job_id, device, job_dir = service
    r = client.post(f"/v1/calibrations/{job_id}/flash", headers=AUTH, json={"confirm": False})
    assert r.status_code == 422 and device.calls == []
    before = calibration_document(device.readCalibration())
    device.calls.clear()
    r = client.post(f"/v1/calibrations/{job_id}/flash", headers=AUTH, json={"confirm": True})
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["measured"]["epipolar_rms_px"] < 1.0
    assert "flashFactoryCalibration" not in device.calls and device.user is not None
    assert calibration_document(dai.CalibrationHandler(str(job_dir / BEFORE_FILE))) == before
    assert device.closed == 1


def test_a_flash_that_fails_its_checks_is_refused_with_the_reasons(service) -> None:
    client, job_id, device, job_dir = service
    store = client.app.state.services.store
    result = store.get_result(job_id)
    t = result["hand_eye"]["right_left"]["t_right_left"]
    result["hand_eye"]["right_left"]["t_right_left"] = [1.08 * v for v in t]
    store.put_result(job_id, result)
    r = client.post(f"/v1/calibrations/{job_id}/flash", headers=AUTH, json={"confirm": True})
    assert r.status_code == 409
    assert any("5 %" in why for why in r.json()["detail"]["reasons"])
    assert "flashCalibration" not in device.calls and device.user is None
    assert (job_dir / BEFORE_FILE).exists()


def test_the_cli_exports_over_a_factory_file_and_flashes_through_the_service(
    service, rig, tmp_path, monkeypatch, capsys
) -> None:
    """``motioncal export JOB --format depthai --factory FILE --flash device --server URL``."""
    import service.commands.export as export_command
    from service.cli import main
    from service.client import ServiceClient

    client, job_id, device, _ = service
    _, factory, _ = rig

    class ThroughTestClient(ServiceClient):
        """The CLI's client, its requests sent to the test's app (kept open after)."""

        def __init__(self, base_url: str, insecure_token: bool = False) -> None:
            super().__init__(base_url, token=TOKEN, insecure_token=True)
            self._http.close()
            client.headers.update(AUTH)
            self._http = client

        def close(self) -> None:
            pass

    monkeypatch.setattr(export_command, "ServiceClient", ThroughTestClient)
    (tmp_path / "factory.json").write_text(json.dumps(factory.eepromToJson()))
    out = tmp_path / "over.json"
    args = ["export", job_id, "--format", "depthai", "--server", "http://localhost",
            "--factory", str(tmp_path / "factory.json"), "--out", str(out)]  # fmt: skip
    assert main(args) == 0
    exported = dai.CalibrationHandler(str(out))
    assert exported.getEepromData().boardName == FACTORY_IDENTITY["boardName"]
    assert device.user is None  # nothing written without --flash
    assert main([*args, "--flash", "device"]) == 0
    assert "written to the OAK's user area" in capsys.readouterr().err
    assert device.user is not None and "flashFactoryCalibration" not in device.calls
    assert main([*args, "--flash", "oak://X"]) == 2
