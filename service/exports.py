"""Exports of a ``motioncal.result/1`` document to the formats other tools read.

- ``json``: the result document itself.
- ``opencv``: OpenCV FileStorage YAML with ``camera_matrix`` and
  ``distortion_coefficients`` (a 1 x N row, as ``cv2.calibrateCamera`` returns
  it), written by ``cv2.FileStorage`` itself, so it is exactly what
  ``cv::FileStorage`` writes and reads. A stereo rig with ``T_right_left`` adds
  the pair as OpenCV's ``stereo_calib`` sample names it: ``M1``, ``D1``, ``M2``,
  ``D2``, ``R``, ``T`` (metres), ``E``, ``F`` and the rectification of
  ``cv2.stereoRectify``: ``R1``, ``R2``, ``P1``, ``P2``, ``Q``
  (:mod:`solver.stereo.rig`).
- ``camera_info``: ROS ``sensor_msgs/CameraInfo`` YAML as
  ``camera_calibration_parsers`` writes it (``plumb_bob`` for up to 5
  coefficients, ``rational_polynomial`` for 8). A mono camera (or a stereo rig
  without ``T_right_left``) is unrectified, ``R = I`` and ``P = [K | 0]``; each
  camera of a stereo rig with ``T_right_left`` gets the rectification ``R1``/``R2``
  and the projection ``P1``/``P2`` of ``cv2.stereoRectify`` (the right one with
  ``P[0, 3] = -f' * baseline``, ROS's ``Tx``).
  ``camera_name`` is the camera device's name (the job's ``meta["devices"]``), else
  ``camera``.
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
  A stereo result fills the OAK-D's left (``CAM_B``) and right (``CAM_C``):
  the left camera's extrinsics to the right one (``T_right_left``, depthai's
  centimetres, so ``getCameraExtrinsics(CAM_B, CAM_C)`` and
  ``getBaselineDistance`` give ours) and the stereo-rectification data
  (``R1``, ``R2`` of ``cv2.stereoRectify``: depthai rectifies the left image by
  ``K_right R1 K_left^-1``). A stereo result without ``T_right_left`` (seed
  001's closed form) is refused unless a base calibration supplies the
  extrinsics. Given ``base`` (the device's own calibration, its
  ``eepromToJson()``, or a depthai JSON file), the export is that calibration
  with our cameras written over it: its identity (board, product and device
  names, batch, revisions, options), its other cameras, the IMU and housing
  data, each camera's ``lensPosition`` and ``specHfovDeg`` and the design
  (``specTranslation``) are kept, and so is its ``stereoUseSpecTranslation``
  (depthai's depth uses the design baseline when it is set; without a base the
  design translation is ours, and ``stereoEnableDistortionCorrection`` is set when
  our distortion is not zero, so the device rectifies with it).
  A mono result fills the socket of the camera that took the frames (the job's
  ``meta["devices"]``), else ``CAM_A``.

The image size the camera formats need is the caller's, else the result's own
(``intrinsics.image_size``). ``devices`` is the observations' ``meta["devices"]``
(:func:`service.calibration.device_record`).

Every format reads the result through :func:`solver.documents.result.decode_result`.

Frames: OpenCV's camera frame (x right, y down, z forward) is ROS's optical
frame. ``R_camera_tcp`` maps TCP-frame coordinates to camera-frame ones;
``R_right_left``, ``t_right_left`` left-camera coordinates to right-camera ones.
Pure functions: no file I/O.
"""

from __future__ import annotations

import copy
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
from solver.stereo.rig import StereoPair

FORMATS = ("json", "opencv", "camera_info", "urdf", "xacro", "depthai", "easy_handeye")
CAMERAS = ("left", "right")
DEPTHAI_SOCKETS = ("CAM_A", "CAM_B", "CAM_C", "CAM_D", "CAM_E", "CAM_F", "CAM_G", "CAM_H")
DEPTHAI_VERSION = 7
DEPTHAI_DISTORTION_COEFFICIENTS = 14
DEPTHAI_STEREO_SOCKETS = {"left": "CAM_B", "right": "CAM_C"}  # the OAK-D's mono pair
DEPTHAI_CM_PER_M = 100.0  # depthai's extrinsic translations are in centimetres
FRAME_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,63}$")
DEFAULT_PARENT = "tool0"
FIXED_PARENT = "base_link"
"""The joint parent of a camera fixed in the cell (``mount: "fixed"``): ROS's robot base
link. The hand's default parents (``tool0``, the HTTP API's ``tcp``) become it."""
HAND_PARENTS = (DEFAULT_PARENT, "tcp")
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


def camera_transform(result: dict[str, Any]) -> tuple[np.ndarray, np.ndarray | None, bool]:
    """The camera's transform from the frame it is fixed to: ``R_camera_tcp``,
    ``t_camera_tcp`` on the hand, ``R_camera_base``, ``t_camera_base`` for a camera fixed
    in the cell; and whether it is fixed (docs/eye_to_hand.md)."""
    est = _estimates(result)
    if est.mount != "fixed":
        return (*hand_eye(result), False)
    if est.camera_base is None:
        raise ExportError("the result has no pose of the fixed camera")
    return est.camera_base.R, est.camera_base.t, True


def stereo_pair(result: dict[str, Any], image_size: tuple[int, int]) -> StereoPair | None:
    """Both cameras and ``T_right_left`` of a stereo result; ``None`` for a mono result or
    a stereo one that estimates no ``T_right_left`` (seed 001's closed form)."""
    est = _estimates(result)
    if not est.stereo or est.right_left is None or est.right_left.t is None:
        return None
    left, right = pinhole_camera(result, "left"), pinhole_camera(result, "right")
    return StereoPair(
        left.K,
        left.dist,
        right.K,
        right.dist,
        est.right_left.R,
        est.right_left.t,
        (int(image_size[0]), int(image_size[1])),
    )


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
    pair = stereo_pair(result, image_size)
    if pair is not None:
        _write_stereo(fs, pair)
    elif _estimates(result).stereo:
        fs.writeComment("the method estimates no T_right_left: no stereo extrinsics")
    fs.write("method", str(result.get("method")))
    fs.write("verdict", str(result.get("verdict")))
    return fs.releaseAndGetString()


def _write_stereo(fs: cv2.FileStorage, pair: StereoPair) -> None:
    """The pair as OpenCV's stereo_calib sample writes it (``T`` in metres)."""
    rect = pair.rectification()
    for name, value in (
        ("M1", pair.K_left),
        ("D1", pair.dist_left.reshape(1, -1)),
        ("M2", pair.K_right),
        ("D2", pair.dist_right.reshape(1, -1)),
        ("R", pair.R_right_left),
        ("T", pair.t_right_left.reshape(3, 1)),
        ("E", pair.essential()),
        ("F", pair.fundamental()),
        ("R1", rect.R1),
        ("R2", rect.R2),
        ("P1", rect.P1),
        ("P2", rect.P2),
        ("Q", rect.Q),
    ):
        fs.write(name, np.ascontiguousarray(value, dtype=float))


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
    pair = stereo_pair(result, image_size)
    if pair is None:
        R, P = np.eye(3), np.hstack([cam.K, np.zeros((3, 1))])
    else:
        rect = pair.rectification()
        R, P = (rect.R1, rect.P1) if camera == "left" else (rect.R2, rect.P2)
    doc = {
        "image_width": int(image_size[0]),
        "image_height": int(image_size[1]),
        "camera_name": camera_name,
        "camera_matrix": _ros_matrix(cam.K),
        "distortion_model": model,
        "distortion_coefficients": _ros_matrix(dist.reshape(1, -1)),
        "rectification_matrix": _ros_matrix(R),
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
    fixed: bool = False,
) -> str:
    frame = "base" if fixed else "tcp"
    what = "fixed camera" if fixed else "hand-eye"
    lines = [
        f"motioncal {what} ({result.get('method')}, verdict {result.get('verdict')}).",
        f"The origin is T_{frame}_camera = inverse(T_camera_{frame}); rpy computed from the "
        "matrix:",
        f"R_camera_{frame} = " + json.dumps(np.round(R, 12).tolist()),
    ]
    if t is not None:
        lines.append(f"t_camera_{frame} (m) = " + json.dumps(np.round(t, 12).tolist()))
    else:
        lines.append("This method does not estimate the translation: give xyz yourself.")
    if not fixed:  # the base frame does not depend on the TCP offset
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


def _translation(
    result: dict[str, Any], t: np.ndarray | None, what: str, instead: str = ""
) -> np.ndarray:
    """``t``, or :class:`ExportError`: ``what`` needs the translation the method lacks."""
    if t is None:
        raise ExportError(
            f"the {result.get('method')!r} method estimates no translation; {what} needs "
            f"one: {instead}solve with 'refine'"
        )
    return t


def to_urdf(
    result: dict[str, Any],
    parent: str = DEFAULT_PARENT,
    child: str = "camera_optical_frame",
    tcp_offset: list[float] | None = None,
) -> str:
    """A URDF with the two links and the fixed hand-eye joint between them (``base_link ->
    camera`` for a camera fixed in the cell)."""
    parent, child = _frame(parent, "parent"), _frame(child, "child")
    R, t, fixed = camera_transform(result)
    t = _translation(result, t, "a URDF joint", "export format 'xacro' (xyz as a parameter) or ")
    xyz, rpy = joint_origin(R, t)
    assert xyz is not None
    return (
        '<?xml version="1.0"?>\n'
        '<robot name="motioncal_hand_eye">\n'
        + _provenance(result, R, t, tcp_offset, fixed)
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
    R, t, fixed = camera_transform(result)
    xyz, rpy = joint_origin(R, t)
    xyz_param = "xyz" if xyz is None else f"xyz:='{_numbers(xyz)}'"
    return (
        '<?xml version="1.0"?>\n'
        '<robot xmlns:xacro="http://www.ros.org/wiki/xacro">\n'
        + _provenance(result, R, t, tcp_offset, fixed)
        + f'  <xacro:macro name="motioncal_hand_eye" params="parent:={parent} '
        f'child:={child} {xyz_param}">\n'
        + '    <link name="${child}"/>\n'
        + _joint_xml("${parent}", "${child}", "${xyz}", _numbers(rpy), "    ")
        + "  </xacro:macro>\n"
        + "</robot>\n"
    )


def to_easy_handeye_yaml(
    result: dict[str, Any], parent: str = DEFAULT_PARENT, child: str = "camera_optical_frame"
) -> str:
    """easy_handeye's calibration YAML (``~/.ros/easy_handeye/NAME.yaml``, what its
    ``publish.launch`` reads): ``parameters`` (``eye_on_hand``, the robot's frame, the
    camera's as ``tracking_base_frame``) and ``transformation`` ``x y z qx qy qz qw``, the
    camera's pose in the robot frame: ``T_tcp_camera`` on the hand (parent the effector
    frame), ``T_base_camera`` for a camera fixed in the cell (parent the base frame)."""
    parent, child = _frame(parent, "parent"), _frame(child, "child")
    R, t, fixed = camera_transform(result)
    t = _translation(result, t, "easy_handeye's transformation")
    R_parent_camera, t_parent_camera = R.T, -R.T @ t
    q = Rotation.from_matrix(R_parent_camera).as_quat()  # x, y, z, w
    parameters = {
        "eye_on_hand": "false" if fixed else "true",
        "freehand_robot_movement": "false",
        "move_group": "manipulator",
        "move_group_namespace": "/",
        "namespace": "/motioncal_eye_on_" + ("base" if fixed else "hand") + "/",
        "robot_base_frame": parent if fixed else FIXED_PARENT,
        "robot_effector_frame": DEFAULT_PARENT if fixed else parent,
        "tracking_base_frame": child,
        "tracking_marker_frame": "motioncal_scene",
    }
    values = dict(zip(("x", "y", "z"), t_parent_camera, strict=True))
    values.update(zip(("qx", "qy", "qz", "qw"), q, strict=True))
    lines = [
        f"# motioncal {result.get('method')}, verdict {result.get('verdict')}: "
        f"T_{'base' if fixed else 'tcp'}_camera",
        "parameters:",
    ]
    lines += [f"  {k}: {v}" for k, v in parameters.items()]
    lines += ["transformation:"] + [f"  {k}: {float(v)!r}" for k, v in sorted(values.items())]
    return "\n".join(lines) + "\n"


def _depthai_extrinsics() -> dict[str, Any]:
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {
        "lengthUnit": 1,  # dai.LengthUnit.CENTIMETER
        "rotationMatrix": [],
        "specTranslation": dict(zero),
        "toCameraSocket": -1,
        "toDeviceId": "",
        "translation": dict(zero),
    }


def _no_noise() -> dict[str, Any]:
    return {axis: {"biasStability": 0.0, "noiseDensity": 0.0, "randomWalk": 0.0} for axis in "xyz"}


def _identity_imu() -> list[list[float]]:
    return [[1.0 if i == j else 0.0 for j in range(4)] for i in range(3)]


def depthai_blank() -> dict[str, Any]:
    """An empty depthai EEPROM calibration (version 7): what ``dai.CalibrationHandler()``
    serialises to, with no camera."""
    return {
        "batchName": "",
        "batchTime": 0,
        "boardConf": "",
        "boardCustom": "",
        "boardName": "",
        "boardOptions": 0,
        "boardRev": "",
        "cameraData": [],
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


def _check_socket(socket: str) -> None:
    if socket not in DEPTHAI_SOCKETS:
        raise ExportError(f"socket: expected one of {list(DEPTHAI_SOCKETS)}, got {socket!r}")


def _find_entry(doc: dict[str, Any], socket: str) -> dict[str, Any] | None:
    index = DEPTHAI_SOCKETS.index(socket)
    return next((entry for key, entry in doc["cameraData"] if key == index), None)


def _camera_entry(doc: dict[str, Any], socket: str) -> dict[str, Any]:
    """The ``cameraData`` entry of ``socket`` (index into :data:`DEPTHAI_SOCKETS`),
    created empty when the calibration has none."""
    found = _find_entry(doc, socket)
    if found is not None:
        return found
    entry = {"extrinsics": _depthai_extrinsics(), "lensPosition": 0, "specHfovDeg": 0.0}
    doc["cameraData"].append([DEPTHAI_SOCKETS.index(socket), entry])
    doc["cameraData"].sort(key=lambda item: item[0])
    return entry


def _write_camera(
    entry: dict[str, Any], cam: Camera, image_size: tuple[int, int], lens_position: int | None
) -> None:
    """Our intrinsics over a ``cameraData`` entry; its design data (``specHfovDeg``,
    ``lensPosition``) stay unless ours are given or it has none."""
    if cam.dist.size > DEPTHAI_DISTORTION_COEFFICIENTS:
        raise ExportError(f"depthai holds at most {DEPTHAI_DISTORTION_COEFFICIENTS} coefficients")
    dist = np.pad(cam.dist, (0, DEPTHAI_DISTORTION_COEFFICIENTS - cam.dist.size))
    entry["cameraType"] = 0  # dai.CameraModel.Perspective: OpenCV's rational model
    entry["intrinsicMatrix"] = cam.K.tolist()
    entry["distortionCoeff"] = dist.tolist()
    entry["width"], entry["height"] = int(image_size[0]), int(image_size[1])
    if lens_position is not None:
        entry["lensPosition"] = int(lens_position)
    entry.setdefault("lensPosition", 0)
    if not entry.get("specHfovDeg"):
        entry["specHfovDeg"] = float(np.degrees(2 * np.arctan2(image_size[0] / 2, cam.K[0, 0])))
    entry.setdefault("extrinsics", _depthai_extrinsics())


def _xyz(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _write_stereo_extrinsics(doc: dict[str, Any], pair: StereoPair) -> None:
    """``T_right_left`` as the left camera's extrinsics to the right one (cm), and the
    rectification rotations; the design translation is the base's when it has one."""
    left = _camera_entry(doc, DEPTHAI_STEREO_SOCKETS["left"])
    right_index = DEPTHAI_SOCKETS.index(DEPTHAI_STEREO_SOCKETS["right"])
    ext = left["extrinsics"]
    had_spec = ext.get("toCameraSocket") == right_index and any(
        ext.get("specTranslation", {}).get(k) for k in "xyz"
    )
    t_cm = pair.t_right_left * DEPTHAI_CM_PER_M
    ext.update(
        lengthUnit=1,
        rotationMatrix=pair.R_right_left.tolist(),
        translation=_xyz(t_cm),
        toCameraSocket=right_index,
    )
    if not had_spec:
        ext["specTranslation"] = _xyz(t_cm)
    rect = pair.rectification()
    doc["stereoRectificationData"] = {
        "leftCameraSocket": DEPTHAI_SOCKETS.index(DEPTHAI_STEREO_SOCKETS["left"]),
        "rectifiedRotationLeft": rect.R1.tolist(),
        "rectifiedRotationRight": rect.R2.tolist(),
        "rightCameraSocket": right_index,
    }


def _has_stereo_extrinsics(doc: dict[str, Any]) -> bool:
    left = _find_entry(doc, DEPTHAI_STEREO_SOCKETS["left"]) or {}
    ext = left.get("extrinsics", {})
    return ext.get("toCameraSocket") == DEPTHAI_SOCKETS.index(
        DEPTHAI_STEREO_SOCKETS["right"]
    ) and bool(ext.get("rotationMatrix"))


def to_depthai_json(
    result: dict[str, Any],
    image_size: tuple[int, int],
    socket: str = "CAM_A",
    base: dict[str, Any] | None = None,
    lens_position: int | None = None,
) -> str:
    """A depthai EEPROM calibration (version 7) for ``dai.CalibrationHandler``: ``base``
    (a device's ``eepromToJson()``) with our cameras written over it, or a new one;
    ``lens_position``: the lens position the frames were taken at (mono result), when
    known from the device."""
    _check_socket(socket)
    doc = copy.deepcopy(base) if base is not None else depthai_blank()
    if not isinstance(doc.get("cameraData"), list):
        raise ExportError("base calibration: no cameraData list (not a depthai calibration)")
    if _estimates(result).stereo:
        pair = stereo_pair(result, image_size)
        if pair is None and (base is None or not _has_stereo_extrinsics(doc)):
            raise ExportError(
                f"the {result.get('method')!r} method estimates no T_right_left, and depthai "
                "needs the pair's extrinsics: solve with 'refine' (robot poses), or export "
                "over the device's own calibration (--factory FILE) to keep its extrinsics"
            )
        for side in ("left", "right"):
            entry = _camera_entry(doc, DEPTHAI_STEREO_SOCKETS[side])
            _write_camera(entry, pinhole_camera(result, side), image_size, None)
        if pair is not None:
            _write_stereo_extrinsics(doc, pair)
        if base is None:  # ours is the only calibration: the device is to use our distortion
            doc["stereoEnableDistortionCorrection"] = bool(
                np.any(pinhole_camera(result, "left").dist)
                or np.any(pinhole_camera(result, "right").dist)
            )
    else:
        entry = _camera_entry(doc, socket)
        _write_camera(entry, pinhole_camera(result, "left"), image_size, lens_position)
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
    base: dict[str, Any] | None = None,
    lens_position: int | None = None,
    devices: dict[str, Any] | None = None,
) -> Export:
    """``result`` in format ``fmt``; :class:`ExportError` says why it cannot be.
    ``socket`` ``None``: the device's (``devices``), else :data:`DEFAULT_SOCKET`."""
    camera_doc, robot_doc = _device(devices, "camera"), _device(devices, "robot")
    if socket is None:
        socket = str(camera_doc.get("socket") or DEFAULT_SOCKET)
    if fmt == "json":
        return Export(to_json(result), "application/json", f"{stem}.json")
    if parent in HAND_PARENTS and fmt in ("urdf", "xacro", "easy_handeye"):
        parent = FIXED_PARENT if result.get("mount") == "fixed" else DEFAULT_PARENT
    if fmt == "easy_handeye":
        return Export(
            to_easy_handeye_yaml(result, parent, child),
            "application/x-yaml",
            f"{stem}_eye_on_{'base' if result.get('mount') == 'fixed' else 'hand'}.yaml",
        )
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
        to_depthai_json(result, image_size, socket, base, lens_position),
        "application/json",
        f"{stem}_depthai.json",
    )


def _device(devices: dict[str, Any] | None, kind: str) -> dict[str, Any]:
    """The ``camera`` or ``robot`` record of ``meta["devices"]`` (empty if none)."""
    doc = (devices or {}).get(kind) if isinstance(devices, dict) else None
    return doc if isinstance(doc, dict) else {}
