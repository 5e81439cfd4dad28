"""A synthetic stereo rig with ground truth: seed 001's simulated experiment (section 6.1).

Two pinhole cameras with their own ``K``, rigidly fixed together (an OAK-D's
7.5 cm mono pair, or a 20 cm rig), move about a static scene of about 40
points; the rig's motions are either general screw motions (random viewpoints)
or planar ground-plane motions (rotation about the vertical base axis,
translation in the horizontal plane: seed 001, section 5.2). Each view records
the left and right image points of the visible tracks in a
``motioncal.observations/1`` document (``rig: "stereo"``); the truth is returned
beside it and never put into it.

Frames: the base (world) frame is the robot base, ``z`` up; ``T_base_left``
is the left camera's pose in it (maps left-camera coordinates to base ones);
``T_right_left`` maps left-camera coordinates to right-camera ones (the
``R, t`` of seed 001, section 3); ``T_left_tcp`` maps TCP-frame coordinates to
left-camera ones (the hand-eye transform, for the optional ``tcp_pose``). The
fundamental matrix satisfies ``x_right^T F x_left = 0`` (docs/seed_notes.md).
Projection goes through :class:`sim_backend.synthetic.PinholeCamera`
(``cv2.projectPoints``), independent of the solver's own algebra.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from sim_backend.synthetic import PinholeCamera, look_at, random_hand_eye, screw_motion
from solver.documents.observations import FORMAT
from solver.poses import matrix_to_pose

OAKD_BASELINE_M = 0.075  # an OAK-D's left/right mono pair
WIDE_BASELINE_M = 0.20  # the wider rig of the issue and docs/seed_notes.md
OAKD_IMAGE_SIZE = (1280, 800)  # OV9282 mono sensors
OAKD_FOCAL_PX = 870.0  # about 72 degrees horizontal field of view at 1280 px
SEED001_POINTS = 40  # seed 001, section 6.1: "a scene of about 40 3-D points"
SEED001_VIEWS = 5  # ... "generated for five different points of view"
SCENE_DISTANCE_M = 1.0  # docs/seed_notes.md: an OAK-D-like rig at about 1 m
SCENE_SIZE_M = (0.7, 0.45, 0.45)  # a box of points that fills most of the image at 1 m
FACTORY_K_SIGMA_PX = 0.5  # the simulated factory calibration's error in K (1-sigma)
FACTORY_BASELINE_SIGMA_M = 2e-4  # ... and in T_right_left's translation, per axis
FACTORY_RGB_LENS_POSITION = 135  # the RGB camera's lens position at calibration (0..255)
FACTORY_IDENTITY = {
    "deviceName": "OAK-D-SIM",
    "productName": "OAK-D",
    "boardName": "DM9098",
    "boardRev": "R3M1E3",
    "boardConf": "IR-C00M00-00",
    "hardwareConf": "F1-FV00-BC000",
    "batchName": "",
    "batchTime": 1700000000,
    "boardOptions": 1,
    "boardCustom": "",
}
"""The identity fields of the simulated OAK-D's EEPROM (depthai's ``setBoardInfo``)."""

if TYPE_CHECKING:  # depthai is imported where an OAK calibration is made, not for a scene
    import depthai as dai

MotionKind = Literal["general", "planar"]


@dataclass(frozen=True)
class SkewedCamera:
    """A pinhole camera whose ``K`` has a skew ``K[0, 1] != 0`` (OpenCV's projection has
    none): the model violation that makes seed 001's zero-skew closed forms fail."""

    K: np.ndarray

    def project(self, x_camera: np.ndarray) -> np.ndarray:
        """Image points ``(k, 2)`` of camera-frame points ``(k, 3)``: ``K x / z``."""
        p = x_camera @ self.K.T
        return p[:, :2] / p[:, 2:3]


RigCamera = PinholeCamera | SkewedCamera


@dataclass(frozen=True)
class StereoRig:
    """Two pinhole cameras and the rigid transform between them."""

    left: RigCamera
    right: RigCamera
    T_right_left: np.ndarray  # maps left-camera coordinates to right-camera ones
    image_size: tuple[int, int] = OAKD_IMAGE_SIZE

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres."""
        return float(np.linalg.norm(self.T_right_left[:3, 3]))

    def fundamental_matrix(self) -> np.ndarray:
        """``F`` with ``x_right^T F x_left = 0``, unit Frobenius norm:
        ``F = K'^-T [t]x R K^-1`` (seed 001, section 3)."""
        R, t = self.T_right_left[:3, :3], self.T_right_left[:3, 3]
        t_cross = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(self.right.K).T @ t_cross @ R @ np.linalg.inv(self.left.K)
        return F / np.linalg.norm(F)


@dataclass(frozen=True)
class StereoTruth:
    """What the simulated rig really was; for tests and benchmarks only."""

    rig: StereoRig
    T_base_left: np.ndarray  # (n, 4, 4) left-camera pose of every view
    T_left_tcp: np.ndarray  # hand-eye: maps TCP-frame coordinates to left-camera ones
    points_base: np.ndarray  # (k, 3)
    track_ids: list[str]
    stereo_mismatches: list[tuple[int, str]] = field(default_factory=list)  # (view, track)
    mismatched_tracks: list[str] = field(default_factory=list)  # wrong identity over time

    def motion_left(self, i: int, j: int) -> np.ndarray:
        """The rig's motion from view ``i`` to view ``j`` in the left-camera frame:
        ``D_ij`` maps left-camera coordinates of a point at view ``i`` to those at
        view ``j`` (seed 001, eq. (8))."""
        return np.linalg.inv(self.T_base_left[j]) @ self.T_base_left[i]


# --------------------------------------------------------------------------- rigs


def make_camera(
    rng: np.random.Generator,
    image_size: tuple[int, int] = OAKD_IMAGE_SIZE,
    focal_px: float = OAKD_FOCAL_PX,
) -> PinholeCamera:
    """A zero-skew pinhole camera near ``focal_px`` with its principal point off-centre."""
    w, h = image_size
    alpha = focal_px * rng.uniform(0.9, 1.1)
    k = rng.uniform(0.97, 1.03)
    u0 = w / 2 + rng.uniform(-0.05, 0.05) * w
    v0 = h / 2 + rng.uniform(-0.05, 0.05) * h
    return PinholeCamera(np.array([[alpha, 0.0, u0], [0.0, k * alpha, v0], [0.0, 0.0, 1.0]]))


def make_rig(
    rng: np.random.Generator,
    baseline_m: float = OAKD_BASELINE_M,
    image_size: tuple[int, int] = OAKD_IMAGE_SIZE,
    focal_px: float = OAKD_FOCAL_PX,
    max_relative_rotation_deg: float = 2.0,
) -> StereoRig:
    """An OAK-D-like rig: the right camera ``baseline_m`` to the right of the left one
    (+x of the left camera), slightly rotated, each camera with its own ``K``."""
    R = Rotation.from_rotvec(
        Rotation.random(random_state=rng).as_rotvec()
        / np.pi
        * np.deg2rad(max_relative_rotation_deg)
    ).as_matrix()
    centre_right_in_left = np.array([baseline_m, 0.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ centre_right_in_left
    return StereoRig(
        make_camera(rng, image_size, focal_px),
        make_camera(rng, image_size, focal_px),
        T,
        image_size,
    )


# --------------------------------------------------------------------------- scenes and motions


def box_scene(
    rng: np.random.Generator,
    n_points: int = SEED001_POINTS,
    size: tuple[float, float, float] = SCENE_SIZE_M,
    centre: np.ndarray | None = None,
) -> np.ndarray:
    """Points uniformly in a box, ``(k, 3)`` in the base frame."""
    centre = np.array([1.0, 0.0, 0.3]) if centre is None else np.asarray(centre, dtype=float)
    return centre + rng.uniform(-0.5, 0.5, (n_points, 3)) * np.asarray(size, dtype=float)


def general_rig_poses(
    rng: np.random.Generator,
    target: np.ndarray,
    n_views: int = SEED001_VIEWS,
    distance: float = SCENE_DISTANCE_M,
    angle_deg: tuple[float, float] = (10.0, 30.0),
    pitch_m: tuple[float, float] = (0.08, 0.2),
    axis_offset_m: float = 0.05,
) -> np.ndarray:
    """Left-camera poses ``T_base_left`` ``(n, 4, 4)`` related by general screw motions
    (seed 001, section 4): each motion rotates the rig by ``angle_deg`` about an axis of
    random direction passing within ``axis_offset_m`` of ``target`` and translates it by
    ``pitch_m`` (either sign) along that axis. An axis through the target keeps the
    target where it was in the image; the translation along the axis is what makes the
    motion a screw rather than a planar motion."""
    poses = [_facing(target, distance, np.array([0.9, 0.3, -0.45]), rng.uniform(-20.0, 20.0))]
    for _ in range(n_views - 1):
        axis = Rotation.random(random_state=rng).apply(np.array([0.0, 0.0, 1.0]))
        pivot = target + rng.uniform(-axis_offset_m, axis_offset_m, 3)
        angle = np.deg2rad(rng.uniform(*angle_deg))
        along = rng.choice([-1.0, 1.0]) * rng.uniform(*pitch_m)
        poses.append(screw_motion(axis, pivot, angle, along) @ poses[-1])
    return np.stack(poses)


def _facing(
    target: np.ndarray, distance: float, direction: np.ndarray, roll_deg: float
) -> np.ndarray:
    """``T_base_left`` of a camera ``distance`` from ``target`` along ``-direction``, aiming at
    it, rolled by ``roll_deg``."""
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    return look_at(target - distance * direction, target, np.deg2rad(roll_deg))


def planar_rig_poses(
    rng: np.random.Generator,
    target: np.ndarray,
    n_views: int = SEED001_VIEWS,
    distance: float = SCENE_DISTANCE_M,
    step_deg: tuple[float, float] = (8.0, 20.0),
    tilt_deg: tuple[float, float] = (10.0, 30.0),
    roll_deg: tuple[float, float] = (-15.0, 15.0),
    position_jitter: float = 0.08,
) -> np.ndarray:
    """Left-camera poses of a rig moving on the ground plane (base ``z`` up): every pose is
    ``Rz(phi_i)`` applied to one pitched and rolled pose, moved within the horizontal plane,
    so that every motion is a rotation about a vertical axis with a horizontal translation
    (seed 001, section 5.2). The pitch and roll keep the axis out of the camera's
    coordinate planes."""
    tilt = np.deg2rad(rng.uniform(*tilt_deg))
    direction = np.array([np.cos(tilt), 0.0, -np.sin(tilt)])
    start = _facing(target, distance, direction, rng.uniform(*roll_deg))
    phi = 0.0
    poses = []
    for i in range(n_views):
        if i:
            phi += rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(*step_deg))
        Rz = Rotation.from_rotvec([0.0, 0.0, phi]).as_matrix()
        T = np.eye(4)
        T[:3, :3] = Rz @ start[:3, :3]
        offset = np.zeros(3)
        offset[:2] = rng.uniform(-position_jitter, position_jitter, 2)
        T[:3, 3] = target + Rz @ (start[:3, 3] - target) + offset
        poses.append(T)
    return np.stack(poses)


# --------------------------------------------------------------------------- observations


def simulate_stereo(
    rng: np.random.Generator,
    rig: StereoRig,
    points_base: np.ndarray,
    T_base_left: np.ndarray,
    noise_px: float = 0.0,
    missing_fraction: float = 0.0,
    stereo_mismatch_fraction: float = 0.0,
    mismatched_tracks: int = 0,
    mismatch_px: tuple[float, float] = (10.0, 60.0),
    T_left_tcp: np.ndarray | None = None,
    priors: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], StereoTruth]:
    """Observe ``points_base`` with ``rig`` from the left-camera poses ``T_base_left``.

    Points behind a camera or outside its image are not recorded (partial
    visibility); ``missing_fraction`` drops that share of the left observations
    at random (a right point needs its left match). ``stereo_mismatch_fraction``
    of the recorded stereo pairs get a right point displaced by ``mismatch_px``
    (a wrong left/right match); ``mismatched_tracks`` tracks take, in every view
    after the first, the image points of another scene point (a wrong tracking
    identity, consistent between left and right). ``T_left_tcp`` (default: a
    random hand-eye transform) gives every view a ``tcp_pose``.
    """
    k = len(points_base)
    ids = [str(j) for j in range(k)]
    T_left_tcp = random_hand_eye(rng) if T_left_tcp is None else T_left_tcp
    swap = (
        rng.choice(k, size=mismatched_tracks, replace=False).tolist() if mismatched_tracks else []
    )
    source = np.arange(k)
    for j in swap:
        source[j] = (j + 1 + rng.integers(0, k - 1)) % k  # another point
    w, h = rig.image_size
    views: list[dict[str, Any]] = []
    stereo_bad: list[tuple[int, str]] = []
    for i, T_bl in enumerate(T_base_left):
        T_lb = np.linalg.inv(T_bl)
        x_left = points_base @ T_lb[:3, :3].T + T_lb[:3, 3]
        x_right = x_left @ rig.T_right_left[:3, :3].T + rig.T_right_left[:3, 3]
        if i:
            x_left, x_right = x_left[source], x_right[source]
        uv_l = rig.left.project(x_left) + rng.normal(0.0, noise_px, (k, 2)) * (noise_px > 0)
        uv_r = rig.right.project(x_right) + rng.normal(0.0, noise_px, (k, 2)) * (noise_px > 0)
        seen_l = (x_left[:, 2] > 0) & _inside(uv_l, w, h)
        seen_l &= rng.uniform(size=k) >= missing_fraction
        seen_r = seen_l & (x_right[:, 2] > 0) & _inside(uv_r, w, h)
        for j in _mismatch_right(rng, uv_r, seen_r, stereo_mismatch_fraction, mismatch_px):
            stereo_bad.append((i, ids[j]))
        view: dict[str, Any] = {
            "tcp_pose": matrix_to_pose(T_bl @ T_left_tcp),
            "points": {
                ids[j]: [float(uv_l[j, 0]), float(uv_l[j, 1])] for j in np.flatnonzero(seen_l)
            },
            "points_right": {
                ids[j]: [float(uv_r[j, 0]), float(uv_r[j, 1])] for j in np.flatnonzero(seen_r)
            },
        }
        views.append(view)
    doc: dict[str, Any] = {
        "format": FORMAT,
        "rig": "stereo",
        "image_size": [int(w), int(h)],
        "views": views,
        "meta": {"source": "sim_backend.stereo_rig"},
    }
    if priors:
        doc["priors"] = dict(priors)
    truth = StereoTruth(
        rig,
        np.asarray(T_base_left, float),
        T_left_tcp,
        points_base,
        ids,
        stereo_bad,
        [ids[j] for j in sorted(swap)],
    )
    return doc, truth


def _mismatch_right(
    rng: np.random.Generator,
    uv_right: np.ndarray,
    seen_right: np.ndarray,
    fraction: float,
    mismatch_px: tuple[float, float],
) -> list[int]:
    """Displace ``fraction`` of the seen right points by ``mismatch_px`` in a random
    direction (wrong left/right matches), in place; their indices."""
    bad = []
    for j in np.flatnonzero(seen_right):
        if rng.uniform() < fraction:
            angle = rng.uniform(0, 2 * np.pi)
            uv_right[j] += rng.uniform(*mismatch_px) * np.array([np.cos(angle), np.sin(angle)])
            bad.append(int(j))
    return bad


def _inside(uv: np.ndarray, w: int, h: int) -> np.ndarray:
    return (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)


def aspect_ratio_priors(rig: StereoRig) -> dict[str, float]:
    """The true aspect ratios ``k = fy/fx`` of both cameras as observation ``priors``."""
    return {
        "aspect_ratio": float(rig.left.K[1, 1] / rig.left.K[0, 0]),
        "aspect_ratio_right": float(rig.right.K[1, 1] / rig.right.K[0, 0]),
    }


def seed001_scene(
    rng: np.random.Generator,
    motion: MotionKind = "general",
    baseline_m: float = WIDE_BASELINE_M,
    noise_px: float = 0.0,
    n_views: int = SEED001_VIEWS,
    n_points: int = SEED001_POINTS,
    with_priors: bool = True,
    rig: StereoRig | None = None,
    **simulate_kwargs: Any,
) -> tuple[dict[str, Any], StereoTruth]:
    """Seed 001's synthetic protocol (section 6.1): about 40 points, five viewpoints of a
    rigid stereo rig related by general screw or planar motions, Gaussian image noise."""
    rig = make_rig(rng, baseline_m) if rig is None else rig
    points = box_scene(rng, n_points)
    target = points.mean(axis=0)
    if motion == "general":
        poses = general_rig_poses(rng, target, n_views)
    elif motion == "planar":
        poses = planar_rig_poses(rng, target, n_views)
    else:
        raise ValueError(f"motion: expected 'general' or 'planar', got {motion!r}")
    priors = aspect_ratio_priors(rig) if with_priors else None
    return simulate_stereo(rng, rig, points, poses, noise_px, priors=priors, **simulate_kwargs)


def oak_factory_calibration(rig: StereoRig, rng: np.random.Generator) -> dai.CalibrationHandler:
    """The simulated OAK-D's factory calibration as depthai holds it, made through
    depthai's own setters: :data:`FACTORY_IDENTITY`, the mono pair on ``CAM_B`` (left) and
    ``CAM_C`` (right) with the rig's ``K`` off by :data:`FACTORY_K_SIGMA_PX` and its
    ``T_right_left`` by :data:`FACTORY_BASELINE_SIGMA_M` (no distortion), the design
    baseline as ``specTranslation``, an RGB camera on ``CAM_A`` with its lens position and
    the right-to-RGB extrinsics, and the IMU's extrinsics; translations in centimetres."""
    import depthai as dai

    handler = dai.CalibrationHandler()
    handler.setBoardInfo(*FACTORY_IDENTITY.values())
    w, h = rig.image_size
    left, right, rgb = (dai.CameraBoardSocket.CAM_B, dai.CameraBoardSocket.CAM_C,
                        dai.CameraBoardSocket.CAM_A)  # fmt: skip
    for socket, camera in ((left, rig.left), (right, rig.right)):
        K = camera.K + rng.normal(0.0, FACTORY_K_SIGMA_PX, (3, 3)) * np.array(
            [[1, 0, 1], [0, 1, 1], [0, 0, 0]]
        )
        handler.setCameraIntrinsics(socket, K.tolist(), w, h)
        handler.setDistortionCoefficients(socket, [0.0] * 14)
        handler.setCameraType(socket, dai.CameraModel.Perspective)
        handler.setFov(socket, float(np.degrees(2 * np.arctan2(w / 2, K[0, 0]))))
    t_cm = 100 * (rig.T_right_left[:3, 3] + rng.normal(0.0, FACTORY_BASELINE_SIGMA_M, 3))
    spec_cm = [-100 * OAKD_BASELINE_M, 0.0, 0.0]
    R = rig.T_right_left[:3, :3].tolist()
    handler.setCameraExtrinsics(left, right, R, t_cm.tolist(), spec_cm)
    handler.setCameraIntrinsics(rgb, [[1500.0, 0, 960], [0, 1500.0, 540], [0, 0, 1]], 1920, 1080)
    handler.setLensPosition(rgb, FACTORY_RGB_LENS_POSITION)
    handler.setCameraExtrinsics(right, rgb, np.eye(3).tolist(), [3.75, 0, 0], [3.75, 0, 0])
    handler.setImuExtrinsics(rgb, np.eye(3).tolist(), [0.0, -1.1, 0.0], [0.0, -1.1, 0.0])
    handler.setStereoLeft(left, np.eye(3).tolist())
    handler.setStereoRight(right, np.eye(3).tolist())
    return handler


def _copy(handler: dai.CalibrationHandler) -> dai.CalibrationHandler:
    return type(handler).fromJson(handler.eepromToJson())


class SimOakEeprom:
    """A simulated OAK's calibration memory (:class:`drivers.oak.CalibrationDevice`): a
    factory area and a user area of ``dai.CalibrationHandler`` objects, as a device keeps
    them. ``readCalibration`` gives the user area (the factory one until something was
    flashed), ``flashCalibration`` writes the user area; writing the factory area raises.
    Every call is logged in ``calls``."""

    def __init__(self, factory: dai.CalibrationHandler) -> None:
        self.factory = _copy(factory)
        self.user: dai.CalibrationHandler | None = None
        self.calls: list[str] = []

    def readCalibration(self) -> dai.CalibrationHandler:
        self.calls.append("readCalibration")
        return _copy(self.user if self.user is not None else self.factory)

    def readFactoryCalibration(self) -> dai.CalibrationHandler:
        self.calls.append("readFactoryCalibration")
        return _copy(self.factory)

    def flashCalibration(self, calibration: dai.CalibrationHandler) -> None:
        self.calls.append("flashCalibration")
        self.user = _copy(calibration)

    def flashFactoryCalibration(self, calibration: dai.CalibrationHandler) -> None:
        self.calls.append("flashFactoryCalibration")
        raise RuntimeError("the factory area is write-protected")
