"""``motioncal export`` with an OAK's own calibration: ``--factory`` (a depthai JSON file)
as the comparison and the base of a depthai export; ``--flash`` refused before any device
is touched when it cannot be checked."""

from __future__ import annotations

import json
from pathlib import Path

import depthai as dai
import numpy as np
import pytest

from service.cli import main
from sim_backend.stereo_rig import FACTORY_IDENTITY, make_rig, oak_factory_calibration
from solver.documents.result import make_result

SIZE = "1280x800"


def stereo_result_file(tmp_path: Path) -> Path:
    rng = np.random.default_rng(5)
    rig = make_rig(rng)
    cam = lambda K: {"model": "pinhole", "K": K.tolist(), "dist": [0.01, -0.02, 0, 0, 0],  # noqa: E731
                     "uncertainty": {"fx": 1.0, "fy": 1.0, "cx": 2.0, "cy": 2.0}}  # fmt: skip
    result = make_result(
        "refine",
        "ok",
        [],
        {},
        intrinsics={**cam(rig.left.K), "right": cam(rig.right.K)},
        hand_eye={
            "R_camera_tcp": np.eye(3).tolist(),
            "t_camera_tcp": [0.05, 0.0, 0.02],
            "right_left": {
                "R_right_left": rig.T_right_left[:3, :3].tolist(),
                "t_right_left": rig.T_right_left[:3, 3].tolist(),
                "uncertainty": {"t_right_left_m": [5e-4, 5e-4, 5e-4], "rotation_deg": 0.1},
            },
        },
    )
    path = tmp_path / "result.json"
    path.write_text(json.dumps(result))
    factory = oak_factory_calibration(rig, rng)
    (tmp_path / "factory.json").write_text(json.dumps(factory.eepromToJson()))
    return path


def test_export_over_the_factory_calibration_prints_the_comparison(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = stereo_result_file(tmp_path)
    args = ["export", str(result), "--format", "depthai", "--image-size", SIZE,
            "--factory", str(tmp_path / "factory.json")]  # fmt: skip
    assert main(args) == 0
    out, err = capsys.readouterr()
    handler = dai.CalibrationHandler.fromJson(json.loads(out))
    assert handler.getEepromData().productName == FACTORY_IDENTITY["productName"]
    assert handler.getEepromData().boardName == FACTORY_IDENTITY["boardName"]
    doc = json.loads(result.read_text())
    np.testing.assert_allclose(
        handler.getCameraIntrinsics(dai.CameraBoardSocket.CAM_C),
        np.float32(doc["intrinsics"]["right"]["K"]).astype(float),
        rtol=1e-9,
    )
    assert "against the factory calibration" in err
    assert "left.fx px" in err and "right.cy px" in err and "baseline mm" in err


def test_a_bad_factory_file_and_an_unchecked_flash_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    result = stereo_result_file(tmp_path)
    (tmp_path / "bad.json").write_text('{"cameraData": 3}')
    assert main(["export", str(result), "--format", "depthai", "--image-size", SIZE,
                 "--factory", str(tmp_path / "bad.json")]) == 2  # fmt: skip
    assert "not a depthai calibration" in capsys.readouterr().err
    assert main(["export", str(result), "--format", "opencv", "--image-size", SIZE,
                 "--flash", "oak://"]) == 2  # fmt: skip
    assert "use --format depthai" in capsys.readouterr().err
    assert main(["export", str(result), "--format", "depthai", "--image-size", SIZE,
                 "--flash", "oak://"]) == 2  # fmt: skip
    assert "give --observations" in capsys.readouterr().err
