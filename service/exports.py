"""Exports of a ``motioncal.result/1`` document to the formats other tools read.

- ``json``: the result document itself.
- ``opencv``: OpenCV FileStorage YAML with ``camera_matrix`` and
  ``distortion_coefficients`` (a 1 x N row, as ``cv2.calibrateCamera`` returns
  it), written by ``cv2.FileStorage`` itself, so it is exactly what
  ``cv::FileStorage`` writes and reads.
- ``camera_info``: ROS ``sensor_msgs/CameraInfo`` YAML as
  ``camera_calibration_parsers`` writes it (``plumb_bob`` for up to 5
  coefficients, ``rational_polynomial`` for 8); an unrectified monocular
  camera, so ``R = I`` and ``P = [K | 0]``; ``camera_name`` is the camera
  device's name (the job's ``meta["devices"]``), else ``camera``.
- ``urdf`` / ``xacro``: a fixed joint from the TCP link (default ``tool0``,
  UR's name for the tool frame, which is the TCP when the controller's TCP
  offset is zero; the offset in force during the calibration is recorded in
  the provenance comment) to the camera's optical frame. The joint's origin
  is the child's pose in the parent frame,
  ``T_tcp_camera = T_camera_tcp^-1``; its ``rpy`` (URDF: roll, pitch, yaw about
  the fixed x, y, z axes, ``R = Rz(yaw) Ry(pitch) Rx(roll)``) is computed from
  the rotation matrix with ``scipy``'s extrinsic ``"xyz"`` Euler angles. A
  method that estimates no translation (the affine one) gives no ``urdf``; its
  ``xacro`` macro takes ``xyz`` as a required parameter.
- ``depthai``: a depthai EEPROM calibration JSON (version 7) that
  ``dai.CalibrationHandler`` loads: the camera's intrinsics at the observed
  image size and its distortion (14 coefficients, OpenCV's order, zero-padded).
  A stereo result (of the closed form or the refinement) fills the OAK-D's
  left (``CAM_B``) and right (``CAM_C``); a mono one the socket of the camera
  that took the frames (the job's ``meta["devices"]``), else ``CAM_A``.

The image size the camera formats need is the caller's, else the result's own
(``intrinsics.image_size``). ``devices`` is the observations' ``meta["devices"]``
(:func:`service.calibration.device_record`).

Every format reads the result through :func:`solver.documents.result.decode_result`.

Frames: OpenCV's camera frame (x right, y down, z forward) is ROS's optical
frame. ``R_camera_tcp`` maps TCP-frame coordinates to camera-frame ones.
Pure functions: no file I/O.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, replace
from typing import Any
from xml.sax.saxutils import quoteattr

import cv2
import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from solver.documents.result import Camera, Estimates, ResultError, decode_result

FORMATS = ("json", "opencv", "camera_info", "urdf", "xacro", "depthai")
CAMERAS = ("left", "right")
DEPTHAI_SOCKETS = ("CAM_A", "CAM_B", "CAM_C", "CAM_D", "CAM_E", "CAM_F", "CAM_G", "CAM_H")
DEPTHAI_VERSION = 7
DEPTHAI_DISTORTION_COEFFICIENTS = 14
FRAME_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
DEFAULT_PARENT = "tool0"
"""UR's tool frame in ur_description (the TCP with a zero TCP offset)."""
DEFAULT_CAMERA_NAME = "camera"
DEFAULT_SOCKET = "CAM_A"


class ExportError(ValueError):
    """The result cannot be written in the asked format; the message says why."""


@dataclass(frozen=True)
class Export:
    content: str
    media_type: str
    filename: str


def _estimates(result: dict[str, Any]) -> Estimates:
    """The result decoded (:func:`solver.documents.result.decode_result`), if it has any."""
    try:
        est = decode_result(result)
    except ResultError as exc:
        raise ExportError(f"not a usable motioncal.result/1 document: {exc}") from None
    if est.verdict != "ok":
        raise ExportError(
            f"the result's verdict is {est.verdict!r}: it carries no estimate to export"
        )
    return est


def pinhole_camera(result: dict[str, Any], camera: str = "left") -> Camera:
    """``K`` and distortion of the result's camera (``left``/``right`` of a stereo rig);
    a method that estimates no distortion exports five zeros."""
    est = _estimates(result)
    if camera == "right" and est.cameras and not est.stereo:
        raise ExportError("the result has no right camera")
    if camera not in est.cameras:
        raise ExportError(
            f"the {est.method!r} method estimates no pinhole camera matrix "
            f"(intrinsics model {est.model or 'none'!r}); solve with a method that does "
            "('refine', 'stereo')"
        )
    cam = est.cameras[camera]
    return cam if cam.dist is not None else replace(cam, dist=np.zeros(5))


def hand_eye(result: dict[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    """``R_camera_tcp`` and, when the method estimated it, ``t_camera_tcp`` (m)."""
    est = _estimates(result)
    if est.hand_eye is None:
        raise ExportError("the result has no hand-eye rotation")
    return est.hand_eye.R, est.hand_eye.t


# --------------------------------------------------------------------------- formats


def to_json(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=2) + "\n"


def to_opencv_yaml(
    result: dict[str, Any], image_size: tuple[int, int], camera: str = "left"
) -> str:
    """OpenCV FileStorage YAML, written by ``cv2.FileStorage`` in memory."""
    cam = pinhole_camera(result, camera)
    fs = cv2.FileStorage(".yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("image_width", int(image_size[0]))
    fs.write("image_height", int(image_size[1]))
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, -1))
    if _estimates(result).hand_eye is not None:
        R, t = hand_eye(result)
        fs.write("R_camera_tcp", R)
        if t is not None:
            fs.write("t_camera_tcp", t.reshape(3, 1))
    fs.write("method", str(result.get("method")))
    fs.write("verdict", str(result.get("verdict")))
    return fs.releaseAndGetString()


def _ros_matrix(M: np.ndarray) -> dict[str, Any]:
    M = np.atleast_2d(M)
    return {"rows": int(M.shape[0]), "cols": int(M.shape[1]), "data": M.ravel().tolist()}


def to_camera_info_yaml(
    result: dict[str, Any],
    image_size: tuple[int, int],
    camera: str = "left",
    camera_name: str = "camera",
) -> str:
    """ROS ``camera_info`` YAML (the fields of ``camera_calibration_parsers``)."""
    cam = pinhole_camera(result, camera)
    dist = cam.dist
    if dist.size <= 5:
        model, dist = "plumb_bob", np.pad(dist, (0, 5 - dist.size))
    elif dist.size == 8:
        model = "rational_polynomial"
    else:
        raise ExportError(
            f"camera_info has no distortion model for {dist.size} coefficients (5 or 8)"
        )
    P = np.hstack([cam.K, np.zeros((3, 1))])
    doc = {
        "image_width": int(image_size[0]),
        "image_height": int(image_size[1]),
        "camera_name": camera_name,
        "camera_matrix": _ros_matrix(cam.K),
        "distortion_model": model,
        "distortion_coefficients": _ros_matrix(dist.reshape(1, -1)),
        "rectification_matrix": _ros_matrix(np.eye(3)),
        "projection_matrix": _ros_matrix(P),
    }
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def joint_origin(
    R_camera_tcp: np.ndarray, t_camera_tcp: np.ndarray | None
) -> tuple[np.ndarray | None, np.ndarray]:
    """The URDF joint origin (``xyz``, ``rpy``) of the camera frame in the TCP frame.

    ``T_tcp_camera = T_camera_tcp^-1``: ``R_tcp_camera = R_camera_tcp^T`` and
    ``t_tcp_camera = -R_camera_tcp^T t_camera_tcp``; ``rpy`` are URDF's fixed-axis
    roll, pitch, yaw (``R = Rz Ry Rx``), scipy's extrinsic ``"xyz"``.
    """
    R_tcp_camera = R_camera_tcp.T
    rpy = Rotation.from_matrix(R_tcp_camera).as_euler("xyz")
    xyz = None if t_camera_tcp is None else -R_tcp_camera @ t_camera_tcp
    return xyz, rpy


def _numbers(v: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in v)


def _frame(name: str, what: str) -> str:
    if not FRAME_NAME.match(name):
        raise ExportError(f"{what}: expected a frame name (letters, digits, _), got {name!r}")
    return name


def _joint_xml(parent: str, child: str, xyz: str, rpy: str, indent: str) -> str:
    return (
        f'{indent}<joint name="{parent}_to_{child}" type="fixed">\n'
        f'{indent}  <parent link="{parent}"/>\n'
        f'{indent}  <child link="{child}"/>\n'
        f"{indent}  <origin xyz={quoteattr(xyz)} rpy={quoteattr(rpy)}/>\n"
        f"{indent}</joint>\n"
    )


def _provenance(
    result: dict[str, Any],
    R: np.ndarray,
    t: np.ndarray | None,
    tcp_offset: list[float] | None = None,
) -> str:
    lines = [
        f"motioncal hand-eye ({result.get('method')}, verdict {result.get('verdict')}).",
        "The origin is T_tcp_camera = inverse(T_camera_tcp); rpy computed from the matrix:",
        "R_camera_tcp = " + json.dumps(np.round(R, 12).tolist()),
    ]
    if t is not None:
        lines.append("t_camera_tcp (m) = " + json.dumps(np.round(t, 12).tolist()))
    else:
        lines.append("This method does not estimate the translation: give xyz yourself.")
    lines.append(_tcp_offset_line(tcp_offset))
    return "  <!-- " + "\n       ".join(lines).replace("--", "- -") + " -->\n"


def _tcp_offset_line(tcp_offset: list[float] | None) -> str:
    """The TCP offset in force during the calibration, as the provenance states it."""
    if tcp_offset is None:
        return (
            "The controller's TCP offset during the calibration was not recorded: the parent "
            "is the TCP it used (tool0 only when that offset is zero)."
        )
    shown = json.dumps([round(float(v), 9) for v in tcp_offset])
    zero = not np.any(np.abs(np.asarray(tcp_offset, float)) > 1e-9)
    return f"TCP offset in force (T_flange_tcp, UR pose: m, rad) = {shown}: the parent is that " + (
        "TCP, which is tool0." if zero else "TCP, not tool0; compose the offset for tool0."
    )


def to_urdf(
    result: dict[str, Any],
    parent: str = DEFAULT_PARENT,
    child: str = "camera_optical_frame",
    tcp_offset: list[float] | None = None,
) -> str:
    """A URDF with the two links and the fixed hand-eye joint between them."""
    parent, child = _frame(parent, "parent"), _frame(child, "child")
    R, t = hand_eye(result)
    if t is None:
        raise ExportError(
            f"the {result.get('method')!r} method estimates no translation; a URDF joint "
            "needs one: export format 'xacro' (xyz as a parameter) or solve with 'refine'"
        )
    xyz, rpy = joint_origin(R, t)
    assert xyz is not None
    return (
        '<?xml version="1.0"?>\n'
        '<robot name="motioncal_hand_eye">\n'
        + _provenance(result, R, t, tcp_offset)
        + f'  <link name="{parent}"/>\n'
        + f'  <link name="{child}"/>\n'
        + _joint_xml(parent, child, _numbers(xyz), _numbers(rpy), "  ")
        + "</robot>\n"
    )


def to_xacro(
    result: dict[str, Any],
    parent: str = DEFAULT_PARENT,
    child: str = "camera_optical_frame",
    tcp_offset: list[float] | None = None,
) -> str:
    """A xacro macro ``motioncal_hand_eye`` that adds the camera link and its joint.

    Parameters ``parent`` and ``child`` default to the given frame names;
    ``xyz`` defaults to the estimated translation, or must be given when the
    method estimated none.
    """
    parent, child = _frame(parent, "parent"), _frame(child, "child")
    R, t = hand_eye(result)
    xyz, rpy = joint_origin(R, t)
    xyz_param = "xyz" if xyz is None else f"xyz:='{_numbers(xyz)}'"
    return (
        '<?xml version="1.0"?>\n'
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        + _provenance(result, R, t, tcp_offset)
        + f'  <xacro:macro name="motioncal_hand_eye" params="parent:={parent} '
        f'child:={child} {xyz_param}">\n'
        + '    <link name="${child}"/>\n'
        + _joint_xml("${parent}", "${child}", "${xyz}", _numbers(rpy), "    ")
        + "  </xacro:macro>\n"
        + "</robot>\n"
    )


def _depthai_extrinsics() -> dict[str, Any]:
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {
        "lengthUnit": 1,
        "rotationMatrix": [],
        "specTranslation": dict(zero),
        "toCameraSocket": -1,
        "toDeviceId": "",
        "translation": dict(zero),
    }


def _depthai_camera(cam: Camera, image_size: tuple[int, int]) -> dict[str, Any]:
    if cam.dist.size > DEPTHAI_DISTORTION_COEFFICIENTS:
        raise ExportError(f"depthai holds at most {DEPTHAI_DISTORTION_COEFFICIENTS} coefficients")
    dist = np.pad(cam.dist, (0, DEPTHAI_DISTORTION_COEFFICIENTS - cam.dist.size))
    return {
        "cameraType": 0,  # dai.CameraModel.Perspective
        "distortionCoeff": dist.tolist(),
        "extrinsics": _depthai_extrinsics(),
        "height": int(image_size[1]),
        "intrinsicMatrix": cam.K.tolist(),
        "lensPosition": 0,
        "specHfovDeg": float(np.degrees(2 * np.arctan2(image_size[0] / 2, cam.K[0, 0]))),
        "width": int(image_size[0]),
    }


def _no_noise() -> dict[str, Any]:
    return {axis: {"biasStability": 0.0, "noiseDensity": 0.0, "randomWalk": 0.0} for axis in "xyz"}


def _identity_imu() -> list[list[float]]:
    return [[1.0 if i == j else 0.0 for j in range(4)] for i in range(3)]


def _check_socket(socket: str) -> None:
    if socket not in DEPTHAI_SOCKETS:
        raise ExportError(f"socket: expected one of {list(DEPTHAI_SOCKETS)}, got {socket!r}")


def to_depthai_json(
    result: dict[str, Any], image_size: tuple[int, int], socket: str = "CAM_A"
) -> str:
    """A depthai EEPROM calibration (version 7) for ``dai.CalibrationHandler``."""
    _check_socket(socket)
    if _estimates(result).stereo:
        cameras = [
            (DEPTHAI_SOCKETS.index("CAM_B"), pinhole_camera(result, "left")),
            (DEPTHAI_SOCKETS.index("CAM_C"), pinhole_camera(result, "right")),
        ]
    else:
        cameras = [(DEPTHAI_SOCKETS.index(socket), pinhole_camera(result, "left"))]
    doc = {
        "batchName": "",
        "batchTime": 0,
        "boardConf": "",
        "boardCustom": "",
        "boardName": "",
        "boardOptions": 0,
        "boardRev": "",
        "cameraData": [[i, _depthai_camera(cam, image_size)] for i, cam in cameras],
        "deviceName": "",
        "hardwareConf": "",
        "housingExtrinsics": _depthai_extrinsics(),
        "imuCalibrationParams": {
            "accelerometer": _identity_imu(),
            "gyroscope": _identity_imu(),
            "noise": {"accelerometer": _no_noise(), "gyroscope": _no_noise(), "name": ""},
        },
        "imuExtrinsics": _depthai_extrinsics(),
        "miscellaneousData": [],
        "productName": "",
        "stereoEnableDistortionCorrection": False,
        "stereoRectificationData": {
            "leftCameraSocket": -1,
            "rectifiedRotationLeft": [],
            "rectifiedRotationRight": [],
            "rightCameraSocket": -1,
        },
        "stereoUseSpecTranslation": True,
        "version": DEPTHAI_VERSION,
        "verticalCameraSocket": -1,
    }
    return json.dumps(doc, indent=2) + "\n"


def export(
    fmt: str,
    result: dict[str, Any],
    image_size: tuple[int, int] | None,
    *,
    camera: str = "left",
    parent: str = DEFAULT_PARENT,
    child: str = "camera_optical_frame",
    socket: str | None = None,
    stem: str = "calibration",
    devices: dict[str, Any] | None = None,
) -> Export:
    """``result`` in format ``fmt``; :class:`ExportError` says why it cannot be.
    ``socket`` ``None``: the device's (``devices``), else :data:`DEFAULT_SOCKET`."""
    camera_doc, robot_doc = _device(devices, "camera"), _device(devices, "robot")
    if socket is None:
        socket = str(camera_doc.get("socket") or DEFAULT_SOCKET)
    if fmt == "json":
        return Export(to_json(result), "application/json", f"{stem}.json")
    if fmt in ("urdf", "xacro"):
        writer = to_urdf if fmt == "urdf" else to_xacro
        ext = "urdf" if fmt == "urdf" else "urdf.xacro"
        offset = robot_doc.get("tcp_offset")
        content = writer(result, parent, child, offset)
        return Export(content, "application/xml", f"{stem}.{ext}")
    if fmt not in FORMATS:
        raise ExportError(f"format: expected one of {list(FORMATS)}, got {fmt!r}")
    if camera not in CAMERAS:
        raise ExportError(f"camera: expected one of {list(CAMERAS)}, got {camera!r}")
    _check_socket(socket)
    # what the result lacks comes before what the caller does
    image_size = image_size or pinhole_camera(result, camera).image_size
    if image_size is None:
        raise ExportError(
            f"format {fmt!r} needs the image size, which this result does not hold "
            "(give the observations' image size)"
        )
    if fmt == "opencv":
        return Export(
            to_opencv_yaml(result, image_size, camera), "application/x-yaml", f"{stem}.yml"
        )
    if fmt == "camera_info":
        return Export(
            to_camera_info_yaml(
                result, image_size, camera, str(camera_doc.get("name") or DEFAULT_CAMERA_NAME)
            ),
            "application/x-yaml",
            f"{stem}_camera_info.yaml",
        )
    return Export(
        to_depthai_json(result, image_size, socket), "application/json", f"{stem}_depthai.json"
    )


def _device(devices: dict[str, Any] | None, kind: str) -> dict[str, Any]:
    """The ``camera`` or ``robot`` record of ``meta["devices"]`` (empty if none)."""
    doc = (devices or {}).get(kind) if isinstance(devices, dict) else None
    return doc if isinstance(doc, dict) else {}
