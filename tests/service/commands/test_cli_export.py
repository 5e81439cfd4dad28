"""``motioncal export`` of a calibration job: the image size from the result, the devices'
record (camera_name, the OAK socket, the TCP offset), URDF parent ``tool0``.

Reproduces issue 16's "Documented examples" (``motioncal export out/cal8/result.json
--format opencv`` failed: "needs the image size", naming no flag) and "Exports"
(``camera_name`` always ``camera``, parent ``tcp``, the TCP offset not recorded, the
depthai mono socket always CAM_A)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from service.calibration import CalibrationSpec, device_record
from service.cli import main
from service.config import Device
from service.exports import export
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera
from solver.documents.result import make_result


@pytest.fixture(scope="module")
def job(tmp_path_factory: pytest.TempPathFactory) -> Path:
    job_dir = tmp_path_factory.mktemp("job")
    assert main(["demo", "--views", "5", "--job-dir", str(job_dir)]) == 0
    return job_dir


def test_export_opencv_of_a_jobs_result_needs_no_image_size(job: Path, tmp_path: Path) -> None:
    out = tmp_path / "camera.yml"
    assert main(["export", str(job / "result.json"), "--format", "opencv", "--out", str(out)]) == 0
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert (fs.getNode("image_width").real(), fs.getNode("image_height").real()) == (1280, 800)
    assert fs.getNode("camera_matrix").mat().shape == (3, 3)
    # a job directory names the job as well as its result file
    assert main(["export", str(job), "--format", "opencv", "--out", str(out)]) == 0


def test_camera_info_is_named_after_the_jobs_camera(job: Path, capsys) -> None:
    assert main(["export", str(job / "result.json"), "--format", "camera_info"]) == 0
    doc = yaml.safe_load(capsys.readouterr().out)
    assert doc["camera_name"] == "sim" and doc["image_width"] == 1280
    flags = ["--format", "camera_info", "--camera-name", "wrist_cam"]
    assert main(["export", str(job / "result.json"), *flags]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["camera_name"] == "wrist_cam"


def test_urdf_parent_is_tool0_and_the_tcp_offset_is_recorded(job: Path, capsys) -> None:
    assert main(["export", str(job / "result.json"), "--format", "urdf"]) == 0
    text = capsys.readouterr().out
    joint = ET.fromstring(text).find("joint")
    assert joint.find("parent").get("link") == "tool0"
    assert "TCP offset during the calibration was not recorded" in text  # the simulated arm

    devices = {"robot": {"tcp_offset": [0.0, 0.0, 0.1, 0.0, 0.0, 0.0]}}
    text = export("urdf", json.loads((job / "result.json").read_text()), None,
                  devices=devices).content  # fmt: skip
    assert "TCP offset in force (T_flange_tcp, UR pose: m, rad) = [0.0, 0.0, 0.1, 0.0" in text
    assert "not tool0" in text


def test_a_result_without_its_image_size_names_the_flags(tmp_path: Path, capsys) -> None:
    K = [[1400.0, 0.0, 630.0], [0.0, 1405.0, 470.0], [0.0, 0.0, 1.0]]
    result = make_result(
        "refine", "ok", [], {}, intrinsics={"model": "pinhole", "K": K},
        hand_eye={"R_camera_tcp": np.eye(3).tolist(), "t_camera_tcp": [0.01, 0.0, 0.04]},
    )  # fmt: skip
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    assert main(["export", str(path), "--format", "opencv"]) == 2
    err = capsys.readouterr().err
    assert "--format opencv needs the image size" in err and "--image-size WxH" in err
    assert main(["export", str(path), "--format", "opencv", "--image-size", "1280,800"]) == 2
    assert "--image-size: expected WxH" in capsys.readouterr().err
    assert main(["export", str(path), "--format", "opencv", "--image-size", "1280x800"]) == 0


class _MonoOak:
    """What a mono OAK says of itself (drivers.oak.OakCamera.metadata), nothing else."""

    stereo = False

    def metadata(self) -> dict:
        streams = {"rgb": {"socket": "CAM_D"}}
        return {"mode": "rgb", "factory_calibration": {"streams": streams}}


class _URArm:
    T_flange_tcp = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.2], [0, 0, 0, 1.0]])


def test_the_device_record_carries_the_socket_and_the_tcp_offset(job: Path) -> None:
    spec = CalibrationSpec(robot=Device("cell_arm", "ur://10.0.0.2"),
                           camera=Device("wrist", "oak://"))  # fmt: skip
    record = device_record(spec, _URArm(), _MonoOak())
    assert record["camera"] == {"name": "wrist", "url": "oak://", "socket": "CAM_D"}
    assert record["robot"]["tcp_offset"] == pytest.approx([0, 0, 0.2, 0, 0, 0])
    result = json.loads((job / "result.json").read_text())
    doc = json.loads(export("depthai", result, None, devices=record).content)
    assert [socket for socket, _ in doc["cameraData"]] == [3]  # CAM_D, not CAM_A

    arm = SimArm()
    plain = device_record(CalibrationSpec(Device("sim", "sim"), Device("sim", "sim")), arm,
                          SimCamera(arm))  # fmt: skip
    assert "socket" not in plain["camera"] and "tcp_offset" not in plain["robot"]
    saved = json.loads((job / "observations.json").read_text())
    assert saved["meta"]["devices"]["camera"]["name"] == "sim"
