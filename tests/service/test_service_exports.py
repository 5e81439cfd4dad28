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
    handler = dai.CalibrationHandler.fromJson(json.loads(export("depthai", result, SIZE).content))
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
    doc = json.loads(export("depthai", result, SIZE).content)
    assert [socket for socket, _ in doc["cameraData"]] == [1, 2]  # CAM_B, CAM_C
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
