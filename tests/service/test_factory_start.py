"""The OAK's factory calibration as the refinement's start and prior, from the CLI
(``solve --factory FILE --factory-prior``) and the HTTP solve (a body with the depthai
document), service/factory_request.py and service/oak_calibration.py's factory_start."""

from __future__ import annotations

import json

import depthai as dai
import numpy as np
import pytest
from fastapi.testclient import TestClient

from service.app import create_app
from service.cli import main
from service.config import Settings
from service.oak_calibration import OakCalibrationError, parse_prior
from sim_backend.stereo_rig import OAKD_BASELINE_M, oak_factory_calibration, seed001_scene

TOKEN = "test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
S = dai.CameraBoardSocket


@pytest.fixture(scope="module")
def oak_case(tmp_path_factory):
    """A simulated OAK-D pair's observations and its factory calibration (a file)."""
    tmp = tmp_path_factory.mktemp("oak")
    rng = np.random.default_rng(5)
    doc, truth = seed001_scene(rng, baseline_m=OAKD_BASELINE_M, noise_px=0.3, n_points=80)
    factory = oak_factory_calibration(truth.rig, rng)
    (tmp / "obs.json").write_text(json.dumps(doc))
    (tmp / "factory.json").write_text(json.dumps(factory.eepromToJson()))
    return tmp, doc, truth, factory


def test_parse_prior_names_each_camera() -> None:
    assert parse_prior("fx=0.5,right.cx=2", stereo=True) == {
        "left.fx": 0.5,
        "right.fx": 0.5,
        "right.cx": 2.0,
    }
    assert parse_prior("all=0", stereo=False) == {
        f"left.{n}": 0.0 for n in ("fx", "fy", "cx", "cy")
    }
    for bad in ("fx", "fx=-1", "zz=1", "right.fx=1"):
        with pytest.raises(OakCalibrationError, match="prior"):
            parse_prior(bad, stereo=False)


def test_solve_starts_from_the_factory_file_and_holds_fx_by_its_prior(oak_case, capsys) -> None:
    tmp, _, _, factory = oak_case
    obs, fac = str(tmp / "obs.json"), str(tmp / "factory.json")
    args = ["solve", obs, "--factory", fac, "--factory-prior", "fx=0.01", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["start"] == "factory"
    assert res["diagnostics"]["initialisation"]["method"] == "factory"
    size = tuple(res["intrinsics"]["image_size"])
    K_left = np.array(factory.getCameraIntrinsics(S.CAM_B, *size))
    K_right = np.array(factory.getCameraIntrinsics(S.CAM_C, *size))
    assert abs(res["intrinsics"]["fx"] - K_left[0, 0]) < 0.05  # held by its 0.01 px prior
    assert abs(res["intrinsics"]["right"]["fx"] - K_right[0, 0]) < 0.05
    assert res["intrinsics"]["prior"] == ["fx"] and res["intrinsics"]["right"]["prior"] == ["fx"]
    assert main(["solve", obs, "--factory", fac]) == 0
    assert "start    the factory calibration" in capsys.readouterr().out
    assert main(["solve", obs, "--factory", fac, "--method", "stereo"]) == 2
    assert "only refine" in capsys.readouterr().err
    assert main(["solve", obs, "--factory-prior", "fx=1"]) == 2


def test_the_http_solve_takes_the_factory_calibration_in_its_body(oak_case, tmp_path) -> None:
    _, doc, _, factory = oak_case
    settings = Settings(data_dir=tmp_path, token=TOKEN, solve_workers=1, solve_timeout_s=120)
    body = {"observations": doc, "factory": factory.eepromToJson()}
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        r = client.post("/v1/solve", json=body, headers=AUTH, params={"factory_prior": "fx=0"})
        assert r.status_code == 200, r.text
        res = r.json()
        assert res["start"] == "factory" and res["verdict"] == "ok"
        size = tuple(res["intrinsics"]["image_size"])
        K_left = np.array(factory.getCameraIntrinsics(S.CAM_B, *size))
        assert res["intrinsics"]["fx"] == pytest.approx(K_left[0, 0], abs=1e-9)  # fixed at it
        assert res["intrinsics"]["uncertainty"]["fx"] == 0.0
        bad = client.post("/v1/solve", json=doc, headers=AUTH, params={"factory_prior": "fx=1"})
        assert bad.status_code == 422 and bad.json()["detail"][0]["field"] == "factory_prior"
        wrong = {"observations": doc, "factory": {"cameraData": "no"}}
        r = client.post("/v1/solve", json=wrong, headers=AUTH)
        assert r.status_code == 422 and r.json()["detail"][0]["field"] == "factory"


def test_calibrate_starts_from_the_factory_file_and_a_resume_keeps_it(tmp_path, capsys) -> None:
    """``calibrate --factory FILE --factory-prior fx=0``: the job keeps the factory
    calibration (job directory), and its refinement holds fx at the factory's."""
    from service.calibration import read_job
    from sim_backend.camera import DIST_LEFT, IMAGE_SIZE, K_LEFT

    handler = dai.CalibrationHandler()
    handler.setCameraIntrinsics(S.CAM_A, K_LEFT.tolist(), *IMAGE_SIZE)
    handler.setDistortionCoefficients(S.CAM_A, [*DIST_LEFT.tolist(), *[0.0] * 9])
    (tmp_path / "factory.json").write_text(json.dumps(handler.eepromToJson()))
    job = tmp_path / "job"
    args = ["calibrate", "--views", "6", "--job-dir", str(job), "--progress", "lines",
            "--factory", str(tmp_path / "factory.json"), "--factory-prior", "fx=0"]  # fmt: skip
    assert main(args) in (0, 3)
    res = json.loads((job / "result.json").read_text())
    assert res["start"] == "factory" and res["method"] == "refine"
    assert res["intrinsics"]["fx"] == pytest.approx(K_LEFT[0, 0], abs=1e-6)
    assert res["intrinsics"]["fixed_at_prior"] == ["fx"]
    spec, _, _ = read_job(job)
    assert spec.factory == json.loads((tmp_path / "factory.json").read_text())
    assert spec.factory_prior == "fx=0"
    assert main(["calibrate", "--method", "affine", "--factory", "x.json"]) == 2
    assert "only refine" in capsys.readouterr().err


def test_the_http_calibration_request_refuses_a_factory_depthai_cannot_load(tmp_path) -> None:
    settings = Settings(data_dir=tmp_path, token=TOKEN, solve_workers=1)
    with TestClient(create_app(settings), base_url="http://localhost") as client:
        for body in (
            {"factory": {"cameraData": "no"}},
            {"factory_prior": "fx=1"},
            {"method": "affine", "factory": {"cameraData": []}},
        ):
            r = client.post("/v1/calibrations", json={"dry_run": True, **body}, headers=AUTH)
            assert r.status_code == 422, (body, r.text)
            assert "factory" in r.text
