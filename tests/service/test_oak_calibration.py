"""service.oak_calibration: the factory comparison and the write to an OAK's user area,
round-tripped through depthai's own CalibrationHandler on a simulated EEPROM
(sim_backend.stereo_rig.SimOakEeprom: no device needed)."""

from __future__ import annotations

import json
from pathlib import Path

import depthai as dai
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from drivers.oak import calibration_document
from service.oak_calibration import (
    BEFORE_FILE,
    WRITTEN_FILE,
    WriteRefusedError,
    comparison_text,
    factory_comparison,
    read_factory,
    write_to_oak,
)
from sim_backend.stereo_rig import (
    FACTORY_IDENTITY,
    OAKD_BASELINE_M,
    SimOakEeprom,
    oak_factory_calibration,
    seed001_scene,
)
from solver.documents.observations import parse_observations
from solver.documents.result import make_result
from solver.factory_prior import SIGNIFICANT_SIGMAS

S = dai.CameraBoardSocket
NOISE_PX = 0.3
SIGMA_PX = 1.5  # the result's 1-sigma of fx, fy, cx, cy


def rig_case(seed: int = 0):
    """Observations of a simulated OAK-D pair, its factory calibration, and a result."""
    rng = np.random.default_rng(seed)
    doc, truth = seed001_scene(rng, baseline_m=OAKD_BASELINE_M, noise_px=NOISE_PX, n_points=80)
    factory = oak_factory_calibration(truth.rig, rng)
    return parse_observations(doc), truth, factory


def result_of(truth, K_shift_px: float = 0.0, t_scale: float = 1.0, R_turn_deg: float = 0.0):
    """A refined stereo result at the truth, optionally off by the given amounts."""
    rig = truth.rig
    R = Rotation.from_rotvec([0, 0, np.radians(R_turn_deg)]).as_matrix() @ rig.T_right_left[:3, :3]
    sigma = {n: SIGMA_PX for n in ("fx", "fy", "cx", "cy")}

    def camera(K):
        K = np.array(K, float)
        K[0, 0] += K_shift_px
        return {"model": "pinhole", "K": K.tolist(), "dist": [0.0] * 5, "uncertainty": sigma}

    return make_result(
        "refine",
        "ok",
        [],
        {},
        intrinsics={**camera(rig.left.K), "right": camera(rig.right.K)},
        hand_eye={
            "R_camera_tcp": truth.T_left_tcp[:3, :3].tolist(),
            "t_camera_tcp": truth.T_left_tcp[:3, 3].tolist(),
            "right_left": {
                "R_right_left": R.tolist(),
                "t_right_left": (t_scale * rig.T_right_left[:3, 3]).tolist(),
                "uncertainty": {"rotation_deg": 0.2, "t_right_left_m": [1e-3, 1e-3, 1e-3]},
            },
        },
    )


def test_the_comparison_shows_each_difference_with_its_significance(tmp_path: Path) -> None:
    obs, truth, factory = rig_case(1)
    path = tmp_path / "factory.json"
    path.write_text(json.dumps(factory.eepromToJson()))
    loaded = read_factory(str(path))  # the user's --factory FILE
    rows = {r.name: r for r in factory_comparison(result_of(truth), loaded, obs.image_size)}
    fx = rows["left.fx"]
    K_factory = np.array(factory.getCameraIntrinsics(S.CAM_B, *obs.image_size))
    assert fx.factory == pytest.approx(K_factory[0, 0])
    assert fx.ours == truth.rig.left.K[0, 0]
    assert fx.significance == pytest.approx((fx.ours - fx.factory) / SIGMA_PX)
    assert not fx.significant  # the factory is 0.5 px off the truth, our 1-sigma 1.5 px
    baseline = rows["baseline"]
    t_factory_cm = np.array(factory.getCameraExtrinsics(S.CAM_B, S.CAM_C))[:3, 3]
    assert baseline.factory == pytest.approx(10 * np.linalg.norm(t_factory_cm))
    assert baseline.sigma == pytest.approx(1.0)  # 1 mm per axis, projected on the baseline
    off = {
        r.name: r
        for r in factory_comparison(result_of(truth, K_shift_px=10), loaded, obs.image_size)
    }
    assert off["left.fx"].significant and off["right.fx"].significant
    assert abs(off["left.fx"].significance) > SIGNIFICANT_SIGMAS
    text = comparison_text(list(off.values()))
    assert "left.fx px" in text and "baseline mm" in text and "* beyond 3 sigma" in text


def test_a_calibration_is_written_to_the_user_area_and_round_trips(tmp_path: Path) -> None:
    obs, truth, factory = rig_case(2)
    device = SimOakEeprom(factory)
    before = calibration_document(device.readCalibration())
    device.calls.clear()
    result = result_of(truth)
    out = write_to_oak(device, result, obs, tmp_path)
    assert out["measured"]["epipolar_rms_px"] < 2 * NOISE_PX
    # the current calibration read (and saved) first, the factory one for the checks,
    # then the user area written once and read back; the factory area never written
    assert device.calls == [
        "readCalibration",
        "readFactoryCalibration",
        "flashCalibration",
        "readCalibration",
    ]
    saved = dai.CalibrationHandler(str(tmp_path / BEFORE_FILE))
    assert calibration_document(saved) == before
    assert calibration_document(device.readFactoryCalibration()) == calibration_document(factory)
    on_device = device.readCalibration()
    assert calibration_document(dai.CalibrationHandler(str(tmp_path / WRITTEN_FILE))) == (
        calibration_document(on_device)
    )
    K_left = np.float32(result["intrinsics"]["K"]).astype(float)
    np.testing.assert_allclose(on_device.getCameraIntrinsics(S.CAM_B), K_left, rtol=1e-9)
    t_cm = np.float32(100 * np.array(result["hand_eye"]["right_left"]["t_right_left"]))
    np.testing.assert_allclose(
        np.array(on_device.getCameraExtrinsics(S.CAM_B, S.CAM_C))[:3, 3], t_cm, rtol=1e-9
    )
    eeprom = on_device.getEepromData()
    assert eeprom.productName == FACTORY_IDENTITY["productName"]
    assert eeprom.boardName == FACTORY_IDENTITY["boardName"]
    assert on_device.getLensPosition(S.CAM_A) == factory.getLensPosition(S.CAM_A)


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"t_scale": 1.08}, "not within 5 % of the factory"),
        ({"R_turn_deg": 1.0}, "epipolar RMS"),
    ],
)
def test_a_calibration_that_fails_its_checks_is_not_written(
    tmp_path: Path, change: dict, reason: str
) -> None:
    obs, truth, factory = rig_case(3)
    device = SimOakEeprom(factory)
    with pytest.raises(WriteRefusedError, match=reason):
        write_to_oak(device, result_of(truth, **change), obs, tmp_path)
    assert "flashCalibration" not in device.calls and device.user is None
    assert (tmp_path / BEFORE_FILE).exists() and not (tmp_path / WRITTEN_FILE).exists()


def test_a_closed_form_result_is_never_written(tmp_path: Path) -> None:
    obs, truth, factory = rig_case(4)
    device = SimOakEeprom(factory)
    closed = make_result(
        "stereo-general",
        "ok",
        [],
        {},
        intrinsics={
            "model": "pinhole",
            "left": {"K": truth.rig.left.K.tolist()},
            "right": {"K": truth.rig.right.K.tolist()},
        },
    )
    with pytest.raises(WriteRefusedError, match="not a stereo rig with T_right_left"):
        write_to_oak(device, closed, obs, tmp_path)
    assert "flashCalibration" not in device.calls
