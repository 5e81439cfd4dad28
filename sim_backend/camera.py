"""Simulated cameras on a robot hand: render what a mono camera or an OAK-D-like stereo
pair mounted on an arm would see of a textured scene with relief.

A :class:`SimCamera` implements :class:`drivers.interfaces.Camera`. It is
mounted on any :class:`~drivers.interfaces.Arm` (the simulated arm, or an
emulated UR): at every ``grab`` it reads where the arm's TCP is (the true
pose when the arm offers ``true_tcp_pose``, the reported one otherwise) and
renders the view through a pinhole camera with OpenCV distortion and pixel
noise (:mod:`sim_backend.render`). The ground truth (``K``, distortion, the
hand-eye transform, the scene) is :attr:`SimCamera.ground_truth`, for tests
and the demo only; nothing of it reaches the observations a solver sees.

Frames: ``T_camera_tcp`` maps TCP-frame coordinates to camera-frame ones (the
hand-eye transform reported as ``R_camera_tcp``); for a stereo pair it is the
left camera's, and ``T_right_left`` maps left-camera coordinates to
right-camera ones (the right camera sits ``baseline`` along the left one's
``+x``). ``K`` and distortion follow OpenCV.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import Arm, Frame
from drivers.url_options import UrlOptions, parse_device_url
from sim_backend.render import Canvas, make_canvas, render
from sim_backend.scene3d import Scene, blocks_on_table, scene_frame_in_front
from solver.poses import pose_to_matrix

IMAGE_SIZE = (1280, 800)
"""An OAK-D's OV9282 global-shutter mono sensors."""

K_LEFT = np.array([[880.0, 0.0, 643.5], [0.0, 882.0, 396.0], [0.0, 0.0, 1.0]])
K_RIGHT = np.array([[884.0, 0.0, 636.0], [0.0, 885.5, 402.5], [0.0, 0.0, 1.0]])
"""About 72 x 49 degrees of field of view (the OV9282's datasheet), the principal
points a few pixels off centre, as a factory calibration typically reports."""

NOMINAL_FOV_DEG = (72.0, 49.0)
"""What a user would take from the datasheet (not the ground truth)."""

DIST_LEFT = np.array([-0.035, 0.012, 0.0004, -0.0003, 0.0])
DIST_RIGHT = np.array([-0.032, 0.010, -0.0002, 0.0005, 0.0])
"""Mild barrel distortion, about 4 px at the image corners."""

BASELINE_M = 0.075
"""OAK-D's stereo baseline."""

R_RIGHT_LEFT_ROTVEC = (0.002, -0.004, 0.001)
"""A stereo pair is never exactly parallel: a few tenths of a degree."""

NOMINAL_R_CAMERA_TCP_ROTVEC = (0.0, 0.0, math.pi / 2)
T_CAMERA_TCP_ORIGIN_TCP = (0.0, 0.07, 0.035)
"""The simulated mount as drawn (the nominal a user gives the planner): the camera
7 cm beside the flange axis and 3.5 cm in front of the flange, looking along the
tool ``z`` axis, turned 90 degrees about it (its image ``x`` along the tool ``y``)."""

MISALIGNMENT_ROTVEC = (0.03, -0.025, 0.02)
"""What the drawing does not say: 2.7 degrees of bracket and lens-centring error.
The ground truth is this rotation applied to the nominal mount."""

SCENE_DISTANCE_M = 0.5
"""Distance along the optical axis from the camera to the table, at the pose the
camera is opened at."""

NOISE_GREY = 2.0
"""Pixel noise (grey levels, standard deviation) of a well-lit global-shutter sensor."""


def default_nominal() -> np.ndarray:
    """The simulated mount as drawn (what a user would give the planner)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(NOMINAL_R_CAMERA_TCP_ROTVEC).as_matrix()
    T[:3, 3] = -T[:3, :3] @ np.asarray(T_CAMERA_TCP_ORIGIN_TCP)
    return T


def default_T_camera_tcp() -> np.ndarray:
    """The simulated mount's ground-truth ``T_camera_tcp``: the nominal one misaligned
    by :data:`MISALIGNMENT_ROTVEC` about the camera's own axes."""
    T = default_nominal()
    R = Rotation.from_rotvec(MISALIGNMENT_ROTVEC).as_matrix() @ T[:3, :3]
    T[:3, :3] = R
    T[:3, 3] = -R @ np.asarray(T_CAMERA_TCP_ORIGIN_TCP)
    return T


def default_T_right_left(baseline: float = BASELINE_M) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(R_RIGHT_LEFT_ROTVEC).as_matrix()
    T[:3, 3] = -T[:3, :3] @ np.array([baseline, 0.0, 0.0])
    return T


@dataclass(frozen=True)
class CameraTruth:
    """What a simulated camera really is: for tests and the demo, never for a solver."""

    K: np.ndarray
    dist: np.ndarray
    T_camera_tcp: np.ndarray
    scene: Scene
    image_size: tuple[int, int]
    K_right: np.ndarray | None = None
    dist_right: np.ndarray | None = None
    T_right_left: np.ndarray | None = None

    @property
    def R_camera_tcp(self) -> np.ndarray:
        return self.T_camera_tcp[:3, :3]

    def T_camera_base(self, tcp_pose: list[float] | np.ndarray, right: bool = False) -> np.ndarray:
        """Base-to-camera transform of the (left or right) camera at TCP pose ``tcp_pose``."""
        T = self.T_camera_tcp @ np.linalg.inv(pose_to_matrix(tcp_pose))
        if right:
            if self.T_right_left is None:
                raise ValueError("this camera is not a stereo pair")
            T = self.T_right_left @ T
        return T

    def project(
        self, points_base: np.ndarray, tcp_pose: list[float] | np.ndarray, right: bool = False
    ) -> np.ndarray:
        """Pixels ``(k, 2)`` of base-frame points seen from ``tcp_pose``, with distortion."""
        T = self.T_camera_base(tcp_pose, right)
        K, dist = (self.K_right, self.dist_right) if right else (self.K, self.dist)
        x = np.ascontiguousarray(np.asarray(points_base, float) @ T[:3, :3].T + T[:3, 3])
        uv, _ = cv2.projectPoints(x, np.zeros(3), np.zeros(3), K, dist)
        return uv.reshape(-1, 2)

    def rays_base(
        self, uv: np.ndarray, tcp_pose: list[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Origin ``(3,)`` and unit directions ``(k, 3)`` (base frame) of left-camera pixels."""
        T_base_camera = np.linalg.inv(self.T_camera_base(tcp_pose))
        ideal = cv2.undistortPoints(
            np.asarray(uv, float).reshape(-1, 1, 2), self.K, self.dist,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-14),
        ).reshape(-1, 2)  # fmt: skip
        d = np.column_stack([ideal, np.ones(len(ideal))]) @ T_base_camera[:3, :3].T
        return T_base_camera[:3, 3], d / np.linalg.norm(d, axis=1, keepdims=True)

    def scene_points(self, uv: np.ndarray, tcp_pose: list[float] | np.ndarray) -> np.ndarray:
        """The base-frame scene points ``(k, 3)`` seen at left-camera pixels (NaN: nothing)."""
        origin, dirs = self.rays_base(uv, tcp_pose)
        points, _ = self.scene.raycast(origin[None, :], dirs)
        return points


def rendered_pose(arm: Arm) -> list[float]:
    """Where a simulated camera renders from: the arm's true TCP pose when it offers one
    (``true_tcp_pose``), the reported one otherwise."""
    true_pose = getattr(arm, "true_tcp_pose", None)
    return true_pose() if callable(true_pose) else arm.actual_tcp_pose()


def frame_stamp(arm: Arm) -> float:
    """A frame's time stamp: the simulated arm's clock, else the monotonic clock."""
    clock = getattr(arm, "clock", None)
    return float(clock) if isinstance(clock, int | float) else time.monotonic()


class SimCamera:
    """A rendered mono camera or stereo pair on an arm (see the module docstring)."""

    mount = "hand"  # on the tool (a camera fixed in the cell: sim_backend.fixed_cell)

    def __init__(
        self,
        arm: Arm,
        *,
        stereo: bool = False,
        K: np.ndarray | None = None,
        dist: np.ndarray | None = None,
        T_camera_tcp: np.ndarray | None = None,
        image_size: tuple[int, int] = IMAGE_SIZE,
        scene: Scene | None = None,
        scene_distance: float = SCENE_DISTANCE_M,
        noise_grey: float = NOISE_GREY,
        K_right: np.ndarray | None = None,
        dist_right: np.ndarray | None = None,
        T_right_left: np.ndarray | None = None,
        fov_deg: tuple[float, float] = NOMINAL_FOV_DEG,
        nominal_T_camera_tcp: np.ndarray | None = None,
        seed: int = 0,
        mount_change: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> None:
        self.arm = arm
        self.stereo = bool(stereo)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.fov_deg = fov_deg  # datasheet values, for the planner
        if nominal_T_camera_tcp is None:
            # the mount as drawn (for the planner): the default's drawing, or a given truth
            nominal_T_camera_tcp = default_nominal() if T_camera_tcp is None else T_camera_tcp
        self.nominal_T_camera_tcp = np.asarray(nominal_T_camera_tcp, float)
        self.noise_grey = float(noise_grey)
        self.render_seconds = 0.0  # wall time spent rendering (for benchmarks)
        self._rng = np.random.default_rng(seed)
        K = K_LEFT.copy() if K is None else np.asarray(K, float)
        dist = DIST_LEFT.copy() if dist is None else np.asarray(dist, float)
        T_camera_tcp = default_T_camera_tcp() if T_camera_tcp is None else T_camera_tcp
        if scene is None:
            T_base_camera = pose_to_matrix(self._tcp_pose()) @ np.linalg.inv(T_camera_tcp)
            T_base_scene = scene_frame_in_front(T_base_camera, scene_distance)
            scene = blocks_on_table(np.random.default_rng(seed + 1), T_base_scene)
        if mount_change is not None:  # after the scene is laid out: the camera moved, not it
            T_camera_tcp = moved_mount(T_camera_tcp, *mount_change)
        if self.stereo:
            K_right = K_RIGHT.copy() if K_right is None else np.asarray(K_right, float)
            dist_right = DIST_RIGHT.copy() if dist_right is None else np.asarray(dist_right, float)
            T_right_left = default_T_right_left() if T_right_left is None else T_right_left
        else:
            K_right = dist_right = T_right_left = None
        self._truth = CameraTruth(
            K, dist, np.asarray(T_camera_tcp, float), scene, self.image_size,
            K_right, dist_right, T_right_left,
        )  # fmt: skip
        self._canvas: Canvas = make_canvas(K, dist, self.image_size)
        self._canvas_right: Canvas | None = (
            make_canvas(K_right, dist_right, self.image_size) if K_right is not None else None
        )

    @property
    def ground_truth(self) -> CameraTruth:
        """The truth of the simulated cell (tests and the demo only)."""
        return self._truth

    def _tcp_pose(self) -> list[float]:
        return rendered_pose(self.arm)

    def grab(self) -> Frame:
        """Render the view(s) from where the arm is now."""
        t0 = time.perf_counter()
        pose = self._tcp_pose()
        truth = self._truth
        left = render(
            truth.scene, truth.T_camera_base(pose), self._canvas, self._rng, self.noise_grey
        )
        right = None
        if self._canvas_right is not None:
            right = render(
                truth.scene, truth.T_camera_base(pose, right=True), self._canvas_right,
                self._rng, self.noise_grey,
            )  # fmt: skip
        self.render_seconds += time.perf_counter() - t0
        return Frame(left, frame_stamp(self.arm), right)

    def close(self) -> None:
        """Nothing to release."""


def render_options(options: UrlOptions) -> tuple[float, int, np.ndarray | None]:
    """A simulated camera URL's ``noise`` (grey levels), ``seed`` and ``distortion=0``
    (zero distortion; ``None``: the default lens); any other option is refused."""
    noise = options.pop_float("noise") if "noise" in options else NOISE_GREY
    seed = options.pop_int("seed") if "seed" in options else 0
    distortion = options.pop_bool("distortion") if "distortion" in options else True
    options.finish()
    return noise, seed, None if distortion else np.zeros(5)


def moved_mount(T_camera_tcp: np.ndarray, shift_m: np.ndarray, turn_rad: np.ndarray) -> np.ndarray:
    """``T_camera_tcp`` of a camera whose mount moved: its optical centre shifted by
    ``shift_m`` and turned about itself by the rotation vector ``turn_rad``, both in the
    TCP frame (a knock on the bracket between a calibration and a re-check)."""
    T_tcp_camera = np.linalg.inv(np.asarray(T_camera_tcp, float))
    T_tcp_camera[:3, :3] = Rotation.from_rotvec(turn_rad).as_matrix() @ T_tcp_camera[:3, :3]
    T_tcp_camera[:3, 3] += np.asarray(shift_m, float)
    return np.linalg.inv(T_tcp_camera)


def open_sim_camera(url: str, arm: Arm | None) -> SimCamera:
    """The device registry's entry: ``sim[:mono|:stereo][?noise=GREY&distortion=0&seed=N]``
    (and ``&mount_shift=X,Y,Z`` in mm, ``&mount_turn=RX,RY,RZ`` in degrees: the mount
    moved after the scene was laid out, :func:`moved_mount`, for a drift check),
    a :class:`SimCamera` mounted on ``arm`` (any arm: the simulated one or an emulated
    UR), rendering its scene. A bad option, or no arm, is a ``ValueError`` naming the URL."""
    _, kind, options = parse_device_url(url)
    if kind not in ("", "mono", "stereo"):
        raise ValueError(f"{url!r}: a simulated camera is 'sim', 'sim:mono' or 'sim:stereo'")
    if arm is None:
        raise ValueError(f"{url!r}: a simulated camera renders from an arm; none was given")
    shift = options.pop_floats("mount_shift", 3) if "mount_shift" in options else [0.0] * 3
    turn = options.pop_floats("mount_turn", 3) if "mount_turn" in options else [0.0] * 3
    noise, seed, zero = render_options(options)  # the rest; it refuses any other option
    change = None
    if any(shift) or any(turn):
        change = (np.asarray(shift) * 1e-3, np.radians(turn))
    return SimCamera(
        arm, stereo=kind == "stereo", noise_grey=noise, seed=seed, dist=zero, dist_right=zero,
        mount_change=change, nominal_T_camera_tcp=default_nominal(),
    )  # fmt: skip
