"""service.exports: every format parses back, with the tool that reads it, to the numbers."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from service.exports import FORMATS, ExportError, export, joint_origin
from sim_backend.synthetic import seed000_scene
from solver.affine import solve_affine
from solver.documents.observations import parse_observations
from solver.documents.result import make_result

SIZE = (1280, 960)


def pinhole_result(rng: np.random.Generator, n_dist: int = 5) -> dict:
    """A refined-method result as solver/refine/result.py documents it (K, dist, R and t)."""
    fx = rng.uniform(800, 2000)
    fy = fx * rng.uniform(0.98, 1.02)
    K = [[fx, 0.0, rng.uniform(600, 680)], [0.0, fy, rng.uniform(440, 520)], [0.0, 0.0, 1.0]]
    return make_result(
        "refine",
        "ok",
        [],
        {"views": 12},
        intrinsics={"model": "pinhole", "K": K, "dist": rng.normal(0, 0.05, n_dist).tolist()},
        hand_eye={
            "R_camera_tcp": Rotation.random(random_state=rng).as_matrix().tolist(),
            "t_camera_tcp": rng.normal(0, 0.05, 3).tolist(),
        },
    )


def stereo_result(rng: np.random.Generator) -> dict:
    left, right = (pinhole_result(rng)["intrinsics"]["K"] for _ in range(2))
    return make_result(
        "stereo-general",
        "ok",
        [],
        {},
        intrinsics={"model": "pinhole", "left": {"K": left}, "right": {"K": right}},
    )


@pytest.fixture(scope="module")
def affine_result() -> dict:
    doc, _ = seed000_scene(np.random.default_rng(3), noise_px=0.3)
    result = solve_affine(parse_observations(doc))
    assert result["verdict"] == "ok"
    return result


def read_filestorage(text: str) -> cv2.FileStorage:
    return cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)


@pytest.mark.parametrize("n_dist", [4, 5, 8])
def test_opencv_yaml_reads_back_through_cv2_filestorage(n_dist) -> None:
    result = pinhole_result(np.random.default_rng(n_dist), n_dist)
    out = export("opencv", result, SIZE)
    assert out.filename.endswith(".yml") and out.content.startswith("%YAML")
    fs = read_filestorage(out.content)
    assert fs.getNode("image_width").real() == SIZE[0]
    assert fs.getNode("image_height").real() == SIZE[1]
    np.testing.assert_array_equal(fs.getNode("camera_matrix").mat(), result["intrinsics"]["K"])
    dist = fs.getNode("distortion_coefficients").mat()
    assert dist.shape == (1, n_dist)  # a row, as cv2.calibrateCamera returns it
    np.testing.assert_array_equal(dist.ravel(), result["intrinsics"]["dist"])
    np.testing.assert_array_equal(
        fs.getNode("R_camera_tcp").mat(), result["hand_eye"]["R_camera_tcp"]
    )
    np.testing.assert_array_equal(
        fs.getNode("t_camera_tcp").mat().ravel(), result["hand_eye"]["t_camera_tcp"]
    )
    assert fs.getNode("method").string() == "refine"


def test_camera_info_yaml_has_ros_fields() -> None:
    result = pinhole_result(np.random.default_rng(1))
    info = yaml.safe_load(export("camera_info", result, SIZE).content)
    K = np.array(result["intrinsics"]["K"])
    assert (info["image_width"], info["image_height"]) == SIZE
    assert info["distortion_model"] == "plumb_bob"
    for key, shape in [
        ("camera_matrix", (3, 3)),
        ("distortion_coefficients", (1, 5)),
        ("rectification_matrix", (3, 3)),
        ("projection_matrix", (3, 4)),
    ]:
        m = info[key]
        assert (m["rows"], m["cols"]) == shape and len(m["data"]) == shape[0] * shape[1]
    np.testing.assert_array_equal(np.reshape(info["camera_matrix"]["data"], (3, 3)), K)
    np.testing.assert_array_equal(
        info["distortion_coefficients"]["data"], result["intrinsics"]["dist"]
    )
    np.testing.assert_array_equal(
        np.reshape(info["rectification_matrix"]["data"], (3, 3)), np.eye(3)
    )
    P = np.reshape(info["projection_matrix"]["data"], (3, 4))
    np.testing.assert_array_equal(P[:, :3], K)
    np.testing.assert_array_equal(P[:, 3], 0)
    eight = yaml.safe_load(
        export("camera_info", pinhole_result(np.random.default_rng(2), 8), SIZE).content
    )
    assert eight["distortion_model"] == "rational_polynomial"


def rpy_matrix(rpy: list[float]) -> np.ndarray:
    """URDF's convention written out: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    axis = lambda v, a: Rotation.from_rotvec(np.array(v, float) * a).as_matrix()  # noqa: E731
    return axis([0, 0, 1], y) @ axis([0, 1, 0], p) @ axis([1, 0, 0], r)


@pytest.mark.parametrize("seed", range(5))
def test_urdf_joint_is_the_inverse_hand_eye_transform(seed) -> None:
    result = pinhole_result(np.random.default_rng(10 + seed))
    root = ET.fromstring(export("urdf", result, None, parent="tool0", child="cam").content)
    assert {link.get("name") for link in root.iter("link")} == {"tool0", "cam"}
    joint = root.find("joint")
    assert joint.get("type") == "fixed"
    assert joint.find("parent").get("link") == "tool0" and joint.find("child").get("link") == "cam"
    origin = joint.find("origin")
    xyz = [float(v) for v in origin.get("xyz").split()]
    rpy = [float(v) for v in origin.get("rpy").split()]
    T_camera_tcp = np.eye(4)
    T_camera_tcp[:3, :3] = result["hand_eye"]["R_camera_tcp"]
    T_camera_tcp[:3, 3] = result["hand_eye"]["t_camera_tcp"]
    T_tcp_camera = np.linalg.inv(T_camera_tcp)
    np.testing.assert_allclose(rpy_matrix(rpy), T_tcp_camera[:3, :3], atol=1e-12)
    np.testing.assert_allclose(xyz, T_tcp_camera[:3, 3], atol=1e-15)


def test_the_affine_method_gets_a_xacro_macro_with_xyz_required(affine_result) -> None:
    with pytest.raises(ExportError, match="estimates no translation"):
        export("urdf", affine_result, SIZE)
    text = export("xacro", affine_result, SIZE).content
    root = ET.fromstring(text)
    macro = root.find("{http://www.ros.org/wiki/xacro}macro")
    params = macro.get("params").split()
    assert "xyz" in params and "parent:=tool0" in params  # xyz has no default
    rpy = [float(v) for v in macro.find("joint/origin").get("rpy").split()]
    R = np.array(affine_result["hand_eye"]["R_camera_tcp"])
    np.testing.assert_allclose(rpy_matrix(rpy), R.T, atol=1e-12)
    assert "does not estimate the translation" in text


def test_xacro_defaults_xyz_to_the_estimate_when_there_is_one() -> None:
    result = pinhole_result(np.random.default_rng(4))
    macro = ET.fromstring(export("xacro", result, None).content)[0]
    xyz_param = macro.get("params").split("xyz:=")[1].strip("'")
    xyz, _ = joint_origin(
        np.array(result["hand_eye"]["R_camera_tcp"]), np.array(result["hand_eye"]["t_camera_tcp"])
    )
    np.testing.assert_allclose([float(v) for v in xyz_param.split()], xyz, atol=1e-15)


def test_depthai_json_loads_in_dai_calibration_handler(tmp_path) -> None:
    dai = pytest.importorskip("depthai")  # a project dependency: present wherever tests run
    result = pinhole_result(np.random.default_rng(5))
    text = export("depthai", result, SIZE, socket="CAM_A").content
    path = tmp_path / "calib.json"
    path.write_text(text)
    for handler in (
        dai.CalibrationHandler(str(path)),
        dai.CalibrationHandler.fromJson(json.loads(text)),
    ):
        cam = dai.CameraBoardSocket.CAM_A
        np.testing.assert_allclose(
            handler.getCameraIntrinsics(cam), result["intrinsics"]["K"], rtol=1e-6
        )
        # asked at half the resolution, depthai scales K (the export carries the size)
        half = np.array(handler.getCameraIntrinsics(cam, SIZE[0] // 2, SIZE[1] // 2))
        np.testing.assert_allclose(half[0, 0], result["intrinsics"]["K"][0][0] / 2, rtol=1e-6)
        dist = handler.getDistortionCoefficients(cam)
        assert len(dist) == 14
        np.testing.assert_allclose(dist[:5], result["intrinsics"]["dist"], rtol=1e-6, atol=1e-9)
        assert handler.getDistortionModel(cam) == dai.CameraModel.Perspective


def test_depthai_json_of_a_stereo_result_fills_left_and_right(tmp_path) -> None:
    dai = pytest.importorskip("depthai")
    result = stereo_result(np.random.default_rng(6))
    base = device_calibration()  # the closed form has no T_right_left: the device's stays
    handler = dai.CalibrationHandler.fromJson(
        json.loads(export("depthai", result, SIZE, base=base).content)
    )
    for side, socket in (
        ("left", dai.CameraBoardSocket.CAM_B),
        ("right", dai.CameraBoardSocket.CAM_C),
    ):
        np.testing.assert_allclose(
            handler.getCameraIntrinsics(socket), result["intrinsics"][side]["K"], rtol=1e-6
        )
    right = read_filestorage(export("opencv", result, SIZE, camera="right").content)
    np.testing.assert_array_equal(
        right.getNode("camera_matrix").mat(), result["intrinsics"]["right"]["K"]
    )


def device_calibration() -> dict:
    """A simulated OAK-D's own calibration (depthai's eepromToJson) to export over."""
    from sim_backend.stereo_rig import make_rig, oak_factory_calibration

    rng = np.random.default_rng(99)
    return oak_factory_calibration(make_rig(rng), rng).eepromToJson()


def refined_stereo_result(rng: np.random.Generator) -> dict:
    """A refined stereo rig as solver/refine/result.py documents it: the left camera at the top
    level of ``intrinsics``, the right one in ``intrinsics.right``."""
    left, right = (pinhole_result(rng)["intrinsics"] for _ in range(2))
    result = pinhole_result(rng)
    result["intrinsics"] = {**left, "right": {**right}}
    return result


def test_depthai_json_of_a_refined_stereo_result_fills_left_and_right() -> None:
    """Issue 15: the refinement's stereo shape used to export the left camera alone (CAM_A)."""
    dai = pytest.importorskip("depthai")
    result = refined_stereo_result(np.random.default_rng(7))
    doc = json.loads(export("depthai", rig_result(np.random.default_rng(7)), SIZE).content)
    assert [socket for socket, _ in doc["cameraData"]] == [1, 2]  # CAM_B, CAM_C
    doc = json.loads(export("depthai", result, SIZE, base=device_calibration()).content)
    handler = dai.CalibrationHandler.fromJson(doc)
    for K, socket in (
        (result["intrinsics"]["K"], dai.CameraBoardSocket.CAM_B),
        (result["intrinsics"]["right"]["K"], dai.CameraBoardSocket.CAM_C),
    ):
        np.testing.assert_allclose(handler.getCameraIntrinsics(socket), K, rtol=1e-6)
    right = read_filestorage(export("opencv", result, SIZE, camera="right").content)
    np.testing.assert_array_equal(
        right.getNode("camera_matrix").mat(), result["intrinsics"]["right"]["K"]
    )
    left = read_filestorage(export("opencv", result, SIZE).content)
    np.testing.assert_array_equal(left.getNode("camera_matrix").mat(), result["intrinsics"]["K"])


def test_json_is_the_result_itself(affine_result) -> None:
    assert json.loads(export("json", affine_result, None).content) == affine_result


@pytest.mark.parametrize(
    ("fmt", "kwargs", "message"),
    [
        ("opencv", {}, "estimates no pinhole camera matrix"),
        ("camera_info", {}, "estimates no pinhole camera matrix"),
        ("depthai", {}, "estimates no pinhole camera matrix"),
        ("depthai", {"socket": "CAM_Z"}, "socket: expected one of"),
        ("opencv", {"camera": "middle"}, "camera: expected one of"),
        ("xacro", {"parent": "bad name"}, "parent: expected a frame name"),
        ("pdf", {}, "format: expected one of"),
    ],
)
def test_impossible_exports_say_why(affine_result, fmt, kwargs, message) -> None:
    with pytest.raises(ExportError, match=message):
        export(fmt, affine_result, SIZE, **kwargs)


def test_a_result_without_an_estimate_exports_nothing_but_json() -> None:
    refused = make_result("affine", "planar_scene", [], {"planar_ratio": 1e-9})
    for fmt in FORMATS:
        if fmt == "json":
            continue
        with pytest.raises(ExportError, match="verdict is 'planar_scene'"):
            export(fmt, refused, SIZE)
    with pytest.raises(ExportError, match="needs the image size"):
        export("opencv", pinhole_result(np.random.default_rng(0)), None)
    with pytest.raises(ExportError, match="no right camera"):
        export("opencv", pinhole_result(np.random.default_rng(0)), SIZE, camera="right")
    broken = pinhole_result(np.random.default_rng(0))
    broken["intrinsics"]["dist"] = [0.1, 0.2, 0.3]
    with pytest.raises(ExportError, match=r"intrinsics\.dist: expected"):
        export("opencv", broken, SIZE)


# --------------------------------------------------------------------------- stereo rigs


def rig_result(rng: np.random.Generator) -> dict:
    """A refined stereo rig with ``T_right_left`` (an OAK-D's 7.5 cm pair, slightly
    rotated), both cameras with distortion, as solver/refine/result.py documents it."""
    result = refined_stereo_result(rng)
    R = Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix()
    result["hand_eye"]["right_left"] = {
        "R_right_left": R.tolist(),
        "t_right_left": (-R @ [0.075, 0.0, 0.0] + rng.normal(0, 1e-3, 3)).tolist(),
        "uncertainty": {"rotation_deg": 0.2, "translation_m": 1e-3},
    }
    return result


def pair_of(result: dict) -> tuple[np.ndarray, ...]:
    """``K_l, d_l, K_r, d_r, R, t`` of a stereo result, read from the document itself."""
    intr, rl = result["intrinsics"], result["hand_eye"]["right_left"]
    return tuple(
        np.array(v, dtype=float)
        for v in (
            intr["K"],
            intr["dist"],
            intr["right"]["K"],
            intr["right"]["dist"],
            rl["R_right_left"],
            rl["t_right_left"],
        )
    )


def points_seen_by_both(result: dict, n: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points 0.5-2 m in front of the left camera, their left and right images (px),
    projected with cv2.projectPoints (the consumer's model, not ours)."""
    K_l, d_l, K_r, d_r, R, t = pair_of(result)
    rng = np.random.default_rng(0)
    x_left = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(0.5, 2.0, n)])
    uv_l, _ = cv2.projectPoints(x_left, np.zeros(3), np.zeros(3), K_l, d_l)
    uv_r, _ = cv2.projectPoints(x_left, cv2.Rodrigues(R)[0], t, K_r, d_r)
    return x_left, uv_l.reshape(-1, 2), uv_r.reshape(-1, 2)


CONVERGED = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
"""cv2.undistortPoints run to convergence (its default 5 iterations leave ~1e-5 px)."""


def undistort(uv: np.ndarray, K, d, R, P) -> np.ndarray:
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), K, d, None, R, P, CONVERGED).reshape(-1, 2)


def check_rectification(
    K_l, d_l, R1, P1, K_r, d_r, R2, P2, Q, result: dict, tol_px: float = 1e-6
) -> None:
    """The consumer's rectification (cv2.undistortPoints with R, P) puts every point's two
    images on one row, and Q turns the disparity back into the point's depth."""
    x_left, uv_l, uv_r = points_seen_by_both(result)
    rect_l = undistort(uv_l, K_l, d_l, R1, P1)
    rect_r = undistort(uv_r, K_r, d_r, R2, P2)
    np.testing.assert_allclose(rect_l[:, 1], rect_r[:, 1], atol=tol_px)
    disparity = rect_l[:, 0] - rect_r[:, 0]
    xyz = cv2.perspectiveTransform(
        np.column_stack([rect_l, disparity]).reshape(-1, 1, 3), np.asarray(Q)
    ).reshape(-1, 3)
    np.testing.assert_allclose(xyz @ np.asarray(R1), x_left, rtol=1e-5)  # back to the left frame


def test_opencv_yaml_of_a_stereo_rig_has_the_pair_and_its_rectification() -> None:
    result = rig_result(np.random.default_rng(11))
    fs = read_filestorage(export("opencv", result, SIZE).content)
    K_l, d_l, K_r, d_r, R, t = pair_of(result)
    for name, ours in (("M1", K_l), ("D1", d_l), ("M2", K_r), ("D2", d_r), ("R", R), ("T", t)):
        np.testing.assert_allclose(fs.getNode(name).mat().reshape(ours.shape), ours, rtol=1e-9)
    t_cross = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    E, F = fs.getNode("E").mat(), fs.getNode("F").mat()
    np.testing.assert_allclose(E, t_cross @ R, rtol=1e-9, atol=1e-15)
    F_ours = np.linalg.inv(K_r).T @ t_cross @ R @ np.linalg.inv(K_l)
    np.testing.assert_allclose(F, F_ours / F_ours[2, 2], rtol=1e-9, atol=1e-15)
    x_left = points_seen_by_both(result)[0]
    x_right = x_left @ R.T + t
    ideal_l, ideal_r = x_left @ K_l.T, x_right @ K_r.T  # homogeneous pixels, no distortion
    epipolar = np.sum(ideal_r @ F * ideal_l, axis=1) / (ideal_l[:, 2] * ideal_r[:, 2])
    np.testing.assert_allclose(epipolar, 0, atol=1e-9)
    rect = {n: fs.getNode(n).mat() for n in ("R1", "R2", "P1", "P2", "Q")}
    check_rectification(K_l, d_l, rect["R1"], rect["P1"], K_r, d_r, rect["R2"], rect["P2"],
                        rect["Q"], result)  # fmt: skip
    baseline = -rect["P2"][0, 3] / rect["P2"][0, 0]
    np.testing.assert_allclose(baseline, np.linalg.norm(t), rtol=1e-9)
    # the selected camera's own block is still there
    np.testing.assert_allclose(fs.getNode("camera_matrix").mat(), K_l, rtol=1e-9)


def test_camera_info_of_a_stereo_rig_carries_its_rectification() -> None:
    """Left and right camera_info, parsed as YAML the way camera_calibration_parsers reads
    them: R and P of the one rectification, the right P with Tx = -f' * baseline."""
    result = rig_result(np.random.default_rng(12))
    K_l, d_l, K_r, d_r, _, t = pair_of(result)
    info = {
        side: yaml.safe_load(export("camera_info", result, SIZE, camera=side).content)
        for side in ("left", "right")
    }

    def mat(side: str, key: str) -> np.ndarray:
        m = info[side][key]
        return np.reshape(m["data"], (m["rows"], m["cols"]))

    for side, K, d in (("left", K_l, d_l), ("right", K_r, d_r)):
        np.testing.assert_allclose(mat(side, "camera_matrix"), K, rtol=1e-9)
        np.testing.assert_allclose(mat(side, "distortion_coefficients").ravel(), d, rtol=1e-9)
        assert np.allclose(mat(side, "rectification_matrix") @ mat(side, "rectification_matrix").T,
                           np.eye(3), atol=1e-9)  # fmt: skip
    P1, P2 = mat("left", "projection_matrix"), mat("right", "projection_matrix")
    assert P1[0, 3] == 0 and P2[1, 3] == 0
    np.testing.assert_allclose(-P2[0, 3] / P2[0, 0], np.linalg.norm(t), rtol=1e-9)
    fs = read_filestorage(export("opencv", result, SIZE).content)
    for side, name in (("left", "R1"), ("right", "R2")):
        np.testing.assert_allclose(mat(side, "rectification_matrix"), fs.getNode(name).mat(),
                                   rtol=1e-9, atol=1e-15)  # fmt: skip
    f = P1[0, 0]
    Q = np.array(
        [[1, 0, 0, -P1[0, 2]], [0, 1, 0, -P1[1, 2]], [0, 0, 0, f], [0, 0, -f / P2[0, 3], 0]]
    )
    check_rectification(K_l, d_l, mat("left", "rectification_matrix"), P1, K_r, d_r,
                        mat("right", "rectification_matrix"), P2, Q, result)  # fmt: skip


def float32(x) -> np.ndarray:
    """What depthai holds of a number: it stores its calibration in float32."""
    return np.asarray(x, dtype=np.float32).astype(float)


def check_depthai_stereo(handler, doc: dict, result: dict) -> None:
    """``handler`` (depthai's own) holds our cameras, T_right_left and rectification: to
    1e-9 of our numbers as depthai's float32 holds them; the JSON itself has ours exactly."""
    dai = pytest.importorskip("depthai")
    K_l, d_l, K_r, d_r, R, t = pair_of(result)
    B, C = dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C
    for socket, K, d in ((B, K_l, d_l), (C, K_r, d_r)):
        np.testing.assert_allclose(handler.getCameraIntrinsics(socket), float32(K), rtol=1e-9)
        np.testing.assert_allclose(handler.getDistortionCoefficients(socket)[: d.size],
                                   float32(d), rtol=1e-9)  # fmt: skip
        assert handler.getDistortionModel(socket) == dai.CameraModel.Perspective
        entry = dict(doc["cameraData"])[int(socket)]
        assert (
            entry["intrinsicMatrix"] == K.tolist()
            and entry["distortionCoeff"][: d.size] == d.tolist()
        )
        assert (entry["width"], entry["height"]) == SIZE
    T = np.array(handler.getCameraExtrinsics(B, C))  # T_right_left, centimetres
    np.testing.assert_allclose(T[:3, :3], float32(R), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], float32(t * 100), rtol=1e-9)
    baseline_cm = handler.getBaselineDistance(C, B, False)
    np.testing.assert_allclose(baseline_cm, np.linalg.norm(float32(t * 100)), rtol=1e-7)
    assert handler.getStereoLeftCameraId() == B and handler.getStereoRightCameraId() == C
    fs = read_filestorage(export("opencv", result, SIZE).content)
    for got, name in (
        (handler.getStereoLeftRectificationRotation(), "R1"),
        (handler.getStereoRightRectificationRotation(), "R2"),
    ):
        np.testing.assert_allclose(got, float32(fs.getNode(name).mat()), rtol=1e-9, atol=1e-12)


def test_depthai_json_of_a_stereo_rig_loads_with_extrinsics_and_rectification(tmp_path) -> None:
    dai = pytest.importorskip("depthai")
    result = rig_result(np.random.default_rng(13))
    text = export("depthai", result, SIZE).content
    path = tmp_path / "calib.json"
    path.write_text(text)
    handler = dai.CalibrationHandler(str(path))
    check_depthai_stereo(handler, json.loads(text), result)
    assert json.loads(text)["stereoEnableDistortionCorrection"]  # our distortion is used
    # without a device's design values the design baseline is ours
    t = pair_of(result)[5]
    np.testing.assert_allclose(handler.getBaselineDistance(), np.linalg.norm(float32(t * 100)),
                               rtol=1e-7)  # fmt: skip


IDENTITY_FIELDS = ("batchName", "batchTime", "boardConf", "boardCustom", "boardName",
                   "boardOptions", "boardRev", "deviceName", "hardwareConf", "productName",
                   "version")  # fmt: skip
FACTORY_DATA = ("housingExtrinsics", "imuCalibrationParams", "imuExtrinsics",
                "miscellaneousData", "stereoEnableDistortionCorrection",
                "stereoUseSpecTranslation", "verticalCameraSocket")  # fmt: skip


def test_depthai_export_over_a_device_calibration_keeps_its_identity_and_factory_data() -> None:
    """Issue 15's "done when": a depthai calibration built through depthai, ours exported
    over it: its identity fields, other cameras, IMU, lens positions and design baseline
    unchanged; our cameras, T_right_left and rectification in place."""
    dai = pytest.importorskip("depthai")
    from sim_backend.stereo_rig import FACTORY_IDENTITY, make_rig, oak_factory_calibration

    rng = np.random.default_rng(14)
    device = oak_factory_calibration(make_rig(rng), rng)
    base = device.eepromToJson()
    result = rig_result(rng)
    doc = json.loads(export("depthai", result, SIZE, base=base).content)
    handler = dai.CalibrationHandler.fromJson(doc)
    check_depthai_stereo(handler, doc, result)
    for key in IDENTITY_FIELDS + FACTORY_DATA:
        assert doc[key] == base[key], key
    again = handler.getEepromData()
    assert (
        again.productName == FACTORY_IDENTITY["productName"] == device.getEepromData().productName
    )
    assert again.boardName == FACTORY_IDENTITY["boardName"]
    assert again.deviceName == FACTORY_IDENTITY["deviceName"]
    before, after = dict(base["cameraData"]), dict(doc["cameraData"])
    A, B, C = (dai.CameraBoardSocket.CAM_A, dai.CameraBoardSocket.CAM_B,
               dai.CameraBoardSocket.CAM_C)  # fmt: skip
    assert after[int(A)] == before[int(A)]  # the RGB camera, its lens position, to the IMU
    assert after[int(C)]["extrinsics"] == before[int(C)]["extrinsics"]  # right -> RGB
    for socket in (B, C):
        for key in ("lensPosition", "specHfovDeg"):
            assert after[int(socket)][key] == before[int(socket)][key]
    assert (
        after[int(B)]["extrinsics"]["specTranslation"]
        == before[int(B)]["extrinsics"]["specTranslation"]
    )
    assert handler.getLensPosition(A) == device.getLensPosition(A)
    np.testing.assert_allclose(
        handler.getBaselineDistance(), device.getBaselineDistance()
    )  # design
    np.testing.assert_array_equal(
        handler.getCameraExtrinsics(C, A), device.getCameraExtrinsics(C, A)
    )
    np.testing.assert_array_equal(
        handler.getImuToCameraExtrinsics(A), device.getImuToCameraExtrinsics(A)
    )


def test_a_stereo_result_without_t_right_left_exports_to_depthai_only_over_a_device() -> None:
    """Seed 001's closed form estimates both K but no T_right_left: alone it would make a
    calibration without extrinsics (getCameraExtrinsics fails); over a device's own
    calibration the device's extrinsics stay."""
    dai = pytest.importorskip("depthai")
    from sim_backend.stereo_rig import make_rig, oak_factory_calibration

    result = stereo_result(np.random.default_rng(15))
    with pytest.raises(ExportError, match="estimates no T_right_left"):
        export("depthai", result, SIZE)
    rng = np.random.default_rng(16)
    device = oak_factory_calibration(make_rig(rng), rng)
    doc = json.loads(export("depthai", result, SIZE, base=device.eepromToJson()).content)
    handler = dai.CalibrationHandler.fromJson(doc)
    B, C = dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C
    np.testing.assert_array_equal(
        handler.getCameraExtrinsics(B, C), device.getCameraExtrinsics(B, C)
    )
    K_right = float32(result["intrinsics"]["right"]["K"])
    np.testing.assert_allclose(handler.getCameraIntrinsics(C), K_right, rtol=1e-9)


def test_a_mono_export_on_the_rgb_socket_takes_the_lens_position() -> None:
    dai = pytest.importorskip("depthai")
    from sim_backend.stereo_rig import FACTORY_RGB_LENS_POSITION, make_rig, oak_factory_calibration

    rng = np.random.default_rng(17)
    base = oak_factory_calibration(make_rig(rng), rng).eepromToJson()
    result = pinhole_result(rng)
    A = dai.CameraBoardSocket.CAM_A
    kept = dai.CalibrationHandler.fromJson(
        json.loads(export("depthai", result, SIZE, base=base).content)
    )
    assert kept.getLensPosition(A) == FACTORY_RGB_LENS_POSITION  # the device's, when it has one
    given = export("depthai", result, SIZE, base=base, lens_position=120).content
    assert dai.CalibrationHandler.fromJson(json.loads(given)).getLensPosition(A) == 120
    np.testing.assert_allclose(
        kept.getCameraIntrinsics(A), float32(result["intrinsics"]["K"]), rtol=1e-9
    )
