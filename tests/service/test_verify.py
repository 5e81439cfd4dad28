"""motioncal verify / motioncal drift on the simulated cell (one calibration, a few
re-check runs; bench/verify.py and bench/drift.py run 20 seeds)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.calibration import CalibrationSpec, calibrate, is_new_pose
from service.cli import main
from service.config import Device
from service.drift import drift_history, drift_job
from service.verify import DirectoryHooks, read_result, verify_job
from solver.verification import HAND_EYE_TERMS


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    job_dir = tmp_path_factory.mktemp("verify") / "job"
    spec = CalibrationSpec(
        Device("sim", "sim?seed=3"), Device("sim", "sim?seed=3"), plan={"n_views": 8}
    )
    calibrate(spec, DirectoryHooks(job_dir, None))
    assert read_result(job_dir)["verdict"] == "ok"
    return job_dir


def test_verify_passes_the_calibration_at_new_poses(job: Path, capsys) -> None:
    assert main(["verify", str(job), "--views", "3"]) == 0
    out = capsys.readouterr().out
    assert "verification: pass" in out and "mm at the scene" in out
    report = json.loads((job / "verify" / "001" / "verification.json").read_text())
    assert report["passed"] and report["state"] == "succeeded"
    assert report["views"] == 3 and report["points"] > 100
    assert report["rms_px"] < 0.2 and report["rms_mm"] < 0.2
    calibration_poses = json.loads((job / "plan.json").read_text())["poses"]
    observed = json.loads((job / "verify" / "001" / "observations.json").read_text())
    new = [
        v["tcp_pose"] for v in observed["views"] if is_new_pose(v["tcp_pose"], calibration_poses)
    ]
    assert len(new) == 3
    for test in report["tests"].values():
        assert test["p_value"] > report["false_alarm_rate"] / 2


def test_verify_flags_a_hand_eye_three_sigma_off(job: Path) -> None:
    sigma = read_result(job)["diagnostics"]["parameter_sigma"]
    step = 3 * np.array([sigma[f"hand_eye.{t}"] for t in HAND_EYE_TERMS]) * [1, -1, 1, -1, 1, -1]
    report = verify_job(job, 3, perturb=(step[:3], step[3:]))
    assert report["state"] == "succeeded"
    assert not report["passed"] and report["verdict"] == "fail"
    assert report["tests"]["pose"]["p_value"] < 1e-6


def test_verify_dry_run_plans_and_checks_without_moving(job: Path, capsys) -> None:
    assert main(["verify", str(job), "--views", "3", "--dry-run", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["state"] == "dry_run" and len(report["plan"]["poses"]) == 4
    assert not list((Path(report["directory"]) / "frames").glob("*.png"))


def test_verify_refuses_a_job_without_a_result(tmp_path: Path, capsys) -> None:
    assert main(["verify", str(tmp_path)]) == 2
    assert "result.json" in capsys.readouterr().err


def test_drift_finds_a_moved_mount_and_no_drift_without_one(job: Path) -> None:
    still = drift_job(job, 4)
    assert still["verdict"] == "no_drift", still["tests"]
    sigma = np.array(still["mount_position_change_mm"]["sigma_xyz"])
    shift = 3 * sigma * [1, -1, 1]  # 3 x the re-check's 1-sigma on every axis
    url = "sim?seed=3&mount_shift=" + ",".join(f"{v:.6f}" for v in shift)
    moved = drift_job(job, 4, camera_url=url)
    assert moved["verdict"] == "drift", moved["tests"]
    estimated = np.array(moved["mount_position_change_mm"]["xyz"])
    assert np.all(np.abs(estimated - shift) < 3 * sigma)
    history = drift_history(job)
    assert [h["verdict"] for h in history] == ["no_drift", "drift"]


def test_drift_against_a_factory_calibration_finds_a_focal_length_off(
    tmp_path: Path, capsys
) -> None:
    """An OAK-style factory calibration (a depthai JSON file) whose fx is 6 px off the
    simulated camera's, its lens otherwise the simulated one: a short calibration of 4
    views after the start finds fx, and only fx."""
    import depthai as dai

    from sim_backend.camera import DIST_LEFT, IMAGE_SIZE, K_LEFT

    K = K_LEFT.copy()
    K[0, 0] += 6.0
    handler = dai.CalibrationHandler()
    socket = dai.CameraBoardSocket.CAM_A
    handler.setCameraIntrinsics(socket, K.tolist(), *IMAGE_SIZE)
    handler.setDistortionCoefficients(socket, [*DIST_LEFT, *[0.0] * 9])  # k1 k2 p1 p2 k3
    handler.setCameraType(socket, dai.CameraModel.Perspective)
    factory = tmp_path / "factory.json"
    factory.write_text(json.dumps(handler.eepromToJson()))
    job_dir = tmp_path / "recheck"
    argv = ["drift", str(job_dir), "--factory", str(factory), "--camera", "sim?seed=3", "--json"]
    assert main(argv) == 3
    report = json.loads(capsys.readouterr().out)
    assert report["verdict"] == "drift" and report["against"] == str(factory)
    significant = {p["name"] for p in report["parameters"] if p["significant"]}
    assert significant == {"left.fx"}
    fx = next(p for p in report["parameters"] if p["name"] == "left.fx")
    assert abs(fx["change"] + 6.0) < 3 * fx["sigma"]
    assert (job_dir / "drift.json").is_file()
    assert main(argv) == 2  # the directory exists now: refused, nothing moved


def test_a_stereo_job_is_verified_on_both_cameras(tmp_path: Path) -> None:
    """Issue 17: a stereo rig's check covers the right camera too (through T_right_left):
    the stereo simulated cell's calibration passes, both cameras' points tested; its
    right camera's intrinsics and T_right_left are among the model's parameters."""
    job_dir = tmp_path / "stereo"
    spec = CalibrationSpec(
        Device("sim", "sim?seed=4"), Device("sim", "sim:stereo?seed=4"), plan={"n_views": 6}
    )
    calibrate(spec, DirectoryHooks(job_dir, None))
    result = read_result(job_dir)
    assert result["verdict"] == "ok" and "right" in result["intrinsics"]
    report = verify_job(job_dir, 3)
    assert report["state"] == "succeeded" and report["cameras"] == ["left", "right"]
    assert report["passed"], report["tests"]
    assert report["views"] == 3
    from solver.verification import calibrated_model

    names = calibrated_model(result).names
    assert "right.fx" in names and "right_left.tx" in names


def test_an_eye_to_hand_job_is_verified_and_drift_checked(tmp_path: Path) -> None:
    """Issue 17: a camera fixed in the cell (``sim?mount=fixed``) is checked through
    ``T_camera_base``: its calibration 3 sigma off in every component of its pose is
    flagged, the right one passes here (seed 3; over 20 seeds bench/verify.py --mount
    fixed flags 2 right calibrations, docs/eye_to_hand.md), and a drift check reports the
    camera's pose in the base frame."""
    job_dir = tmp_path / "fixed"
    spec = CalibrationSpec(
        Device("sim", "sim?seed=3"), Device("sim", "sim?mount=fixed&seed=3"), plan={"n_views": 8}
    )
    calibrate(spec, DirectoryHooks(job_dir, None))
    result = read_result(job_dir)
    assert result["verdict"] == "ok" and result["mount"] == "fixed"
    right = verify_job(job_dir, 3)
    assert right["state"] == "succeeded" and right["views"] == 3, right.get("error")
    assert right["passed"], right["tests"]
    sigma = result["diagnostics"]["parameter_sigma"]  # the swapped solvers': T_camera_base's
    step = 3 * np.array([sigma[f"hand_eye.{t}"] for t in HAND_EYE_TERMS]) * [1, -1, 1, -1, 1, -1]
    wrong = verify_job(job_dir, 3, perturb=(step[:3], step[3:]))
    assert not wrong["passed"] and wrong["tests"]["pose"]["p_value"] < 1e-6
    drift = drift_job(job_dir, 4)
    assert drift["state"] == "succeeded", drift.get("error")
    names = [p["name"] for p in drift["parameters"]]
    assert names[-6:] == [f"base_camera.{t}" for t in HAND_EYE_TERMS]
    assert drift["mount_position_change_mm"]["frame"] == "base"
