"""The simulated eye-to-hand cell: a camera fixed in the cell, a textured object on the TCP.

Ground truth for the eye-to-hand path (docs/eye_to_hand.md). A point ``X_tcp`` of
the object carried by the tool is seen in view ``i`` at

    x_camera = T_camera_base T_base_tcp_i X_tcp

computed here directly in that form (not through the solver's role swap, so the
tests check the swap against an independent model). The cell's nominal layout
(:data:`NOMINAL_BASE_CAMERA`, :data:`NOMINAL_TCP_SCENE`) is a camera on a stand
beside a UR5e, looking at the region in front of the arm where the tool holds
the object about half a metre away.

Two forms: :func:`fixed_scene` gives observations of points directly (seed 000's
box on the tool, exact projections, for the solver's tests), and
:class:`FixedSimCamera` is a camera device (``sim?mount=fixed``) rendering a
textured plate with relief carried by the arm's tool, through the same renderer as
the camera on the hand (:mod:`sim_backend.render`), for the routine.

Frames: ``T_base_camera`` (the fixed camera's pose in the robot base frame),
``T_base_tcp`` (reported TCP pose), ``T_tcp_scene`` (the object's frame on the
tool), points in the TCP frame.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import Arm, Frame
from drivers.url_options import parse_device_url
from planner.scene import SEED000_BOX_M, SEED000_POINTS, box_faces_scene
from sim_backend.camera import (
    DIST_LEFT,
    IMAGE_SIZE,
    K_LEFT,
    NOISE_GREY,
    NOMINAL_FOV_DEG,
    frame_stamp,
    open_sim_camera,
    render_options,
    rendered_pose,
)
from sim_backend.render import Canvas, make_canvas, render
from sim_backend.scene3d import Scene, blocks_on_table
from sim_backend.synthetic import Camera, look_at, seed000_affine_camera, viewing_poses
from solver.documents.observations import FORMAT
from solver.poses import matrix_to_pose, pose_to_matrix

CAMERA_POSITION_M = np.array([0.45, -0.75, 0.55])
"""The fixed camera on its stand, in the base frame: in front of and beside a UR5e
(850 mm reach), high enough to look down at the region the tool presents."""

CAMERA_AIM_M = np.array([0.45, -0.3, 0.35])
"""Where the fixed camera looks, in the base frame: 0.5 m away, inside the UR5e's
comfortable reach."""

SCENE_OFFSET_TCP_M = np.array([0.0, 0.0, 0.06])
"""The carried object's centre on the tool: 6 cm out along the TCP's z axis."""


def nominal_base_camera() -> np.ndarray:
    """``T_base_camera`` of the cell's fixed camera (its nominal layout)."""
    return look_at(CAMERA_POSITION_M, CAMERA_AIM_M, roll_rad=0.2)


@dataclass(frozen=True)
class FixedGroundTruth:
    """What the simulated eye-to-hand cell really was; for tests and benchmarks only."""

    T_base_camera: np.ndarray
    T_base_tcp: np.ndarray  # (n, 4, 4)
    points_tcp: np.ndarray  # (k, 3) the object's points in the TCP frame
    track_ids: list[str]
    camera: Camera
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def T_camera_base(self) -> np.ndarray:
        return np.linalg.inv(self.T_base_camera)


def fixed_viewing_tcp_poses(
    rng: np.random.Generator,
    T_base_camera: np.ndarray,
    centre_tcp: np.ndarray,
    n_views: int,
    distance: float = 0.5,
) -> np.ndarray:
    """``T_base_tcp`` ``(n, 4, 4)`` presenting the carried object to the fixed camera.

    The camera's poses relative to the object are spread as for a camera on the
    hand (:func:`sim_backend.synthetic.viewing_poses`: directions over a cone,
    distances and aim points jittered, so the motions' axes neither share one
    direction nor meet in one point), facing the box's three textured faces; the tool
    then has to be at ``T_base_tcp_i = T_base_camera T_camera_tcp_i``."""
    T_tcp_camera = viewing_poses(rng, centre_tcp, n_views, distance)
    return T_base_camera @ np.linalg.inv(T_tcp_camera)


def observe_fixed(
    rng: np.random.Generator,
    points_tcp: np.ndarray,
    T_base_tcp: np.ndarray,
    T_base_camera: np.ndarray,
    camera: Camera,
    noise_px: float = 0.0,
    image_size: tuple[int, int] = (1280, 960),
) -> tuple[dict[str, Any], FixedGroundTruth]:
    """The ``mount: "fixed"`` observations of ``points_tcp`` carried to ``T_base_tcp``
    and seen by the fixed camera ``T_base_camera``; the document and the truth."""
    T_camera_base = np.linalg.inv(T_base_camera)
    ids = [str(j) for j in range(len(points_tcp))]
    views = []
    for T in T_base_tcp:
        T_camera_tcp = T_camera_base @ T
        x_camera = points_tcp @ T_camera_tcp[:3, :3].T + T_camera_tcp[:3, 3]
        uv = camera.project(x_camera)
        if noise_px > 0:
            uv = uv + rng.normal(0.0, noise_px, uv.shape)
        views.append(
            {
                "tcp_pose": matrix_to_pose(T),
                "points": {t: [float(p[0]), float(p[1])] for t, p in zip(ids, uv, strict=True)},
            }
        )
    doc = {
        "format": FORMAT,
        "rig": "mono",
        "mount": "fixed",
        "image_size": list(image_size),
        "views": views,
        "meta": {"source": "sim_backend.fixed_cell"},
    }
    return doc, FixedGroundTruth(T_base_camera, T_base_tcp, points_tcp, ids, camera)


def fixed_scene(
    rng: np.random.Generator,
    camera: Camera | None = None,
    noise_px: float = 0.0,
    n_views: int = 12,
    n_points: int = SEED000_POINTS,
    box_size: tuple[float, float, float] = SEED000_BOX_M,
    jitter_camera: bool = True,
) -> tuple[dict[str, Any], FixedGroundTruth]:
    """Seed 000's experiment turned round: its 5x4x4 cm textured box on the tool, a
    fixed camera 0.5 m away, 12 views. ``jitter_camera`` moves the camera by a few
    centimetres and degrees from its nominal layout (the truth is not the nominal)."""
    points_tcp = box_faces_scene(rng, n_points, box_size, centre=SCENE_OFFSET_TCP_M)
    T_base_camera = nominal_base_camera()
    if jitter_camera:
        T_base_camera = T_base_camera.copy()
        T_base_camera[:3, 3] += rng.uniform(-0.03, 0.03, 3)
        tilt = Rotation.from_rotvec(rng.normal(0.0, np.radians(3.0), 3)).as_matrix()
        T_base_camera[:3, :3] = T_base_camera[:3, :3] @ tilt
    centre = points_tcp.mean(axis=0)
    T_base_tcp = fixed_viewing_tcp_poses(rng, T_base_camera, centre, n_views)
    camera = seed000_affine_camera(rng) if camera is None else camera
    return observe_fixed(rng, points_tcp, T_base_tcp, T_base_camera, camera, noise_px)


# --------------------------------------------------------------------------- the rendered cell

FIXED_START_POSE = (
    0.45,
    -0.35,
    0.40,
    *(Rotation.from_rotvec([math.pi / 2, 0, 0]) * Rotation.from_rotvec([0, 0, 0.75 * math.pi]))
    .as_rotvec()
    .tolist(),
)
"""Where the tool presents the carried plate at the start: 0.45 m out, its ``z`` axis
horizontal towards ``-y`` (the plate faces the camera stand), inside a UR5e's
comfortable reach, rolled 135 degrees about that axis. The roll matters: the routine
moves there in a straight line from the simulated arm's default start, and the
planner checks the plan's moves on the IK branch it finds from the home joints;
rolls of 90-180 degrees arrive on that branch, 0 degrees on the other wrist
configuration (and a planned move then met a singularity the plan had not seen)."""

PLATE_OFFSET_M = 0.04
"""The textured plate's surface 4 cm out along the tool's ``z`` axis."""

PLATE_SIZE_M = 0.2
"""Side of the carried plate: a blocks-on-a-table scene (sim_backend.scene3d) small
enough for a UR5e's 5 kg payload, its relief within the planner's 5 cm scene ball."""

PLATE_SCENE_RADIUS_M = 0.085
"""The largest scene radius a plan may declare for the carried plate: the routine tracks a
fixed camera's scene inside the plan's scene circle enlarged by 10 %
(service.routine.ROI_MARGIN), 9.4 cm, which keeps every tracked patch about 6 mm (a
tracker patch at 0.5 m) inside the plate's 10 cm half-side at the start. The plan
request's default is a 5 cm ball, which on this plate holds the blocks and little of
the flat plate around them (bench/eye_to_hand.py ``--scene-radius``)."""

CAMERA_DISTANCE_M = 0.5
"""From the fixed camera to the plate at the start, along the camera's optical axis."""

STAND_ERROR_ROTVEC = (0.02, -0.03, 0.015)
STAND_ERROR_M = (0.012, -0.018, 0.009)
"""What the cell drawing does not say: the camera stand placed 2.4 cm and 2.1 degrees
off its nominal pose (the ground truth is the nominal moved by these, in the camera's
own frame)."""


def _plate_frame() -> np.ndarray:
    """``T_tcp_scene`` of the plate: its surface :data:`PLATE_OFFSET_M` along the tool
    ``z`` axis, the scene's ``z`` (out of the plate) along the tool's."""
    T = np.eye(4)
    T[2, 3] = PLATE_OFFSET_M
    return T


def nominal_fixed_camera(start_pose: tuple[float, ...] = FIXED_START_POSE) -> np.ndarray:
    """``T_base_camera`` as drawn: facing the plate at the start pose from
    :data:`CAMERA_DISTANCE_M` along its normal (sim_backend.scene3d.scene_frame_in_front
    turned round)."""
    T_base_scene = pose_to_matrix(start_pose) @ _plate_frame()
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    flip[2, 3] = CAMERA_DISTANCE_M
    return T_base_scene @ np.linalg.inv(flip)


def true_fixed_camera(nominal: np.ndarray) -> np.ndarray:
    """The stand as placed: the nominal pose moved by :data:`STAND_ERROR_ROTVEC` and
    :data:`STAND_ERROR_M` in the camera's frame."""
    error = np.eye(4)
    error[:3, :3] = Rotation.from_rotvec(STAND_ERROR_ROTVEC).as_matrix()
    error[:3, 3] = STAND_ERROR_M
    return nominal @ error


@dataclass(frozen=True)
class FixedCameraTruth:
    """What the simulated eye-to-hand cell really is (tests and the demo only)."""

    K: np.ndarray
    dist: np.ndarray
    T_base_camera: np.ndarray
    scene: Scene  # facets in the TCP frame: the plate rides on the tool
    T_tcp_scene: np.ndarray
    image_size: tuple[int, int]

    @property
    def T_camera_base(self) -> np.ndarray:
        return np.linalg.inv(self.T_base_camera)

    def T_camera_tcp(self, tcp_pose: list[float] | np.ndarray) -> np.ndarray:
        """TCP-to-camera transform with the tool at ``tcp_pose``."""
        return self.T_camera_base @ pose_to_matrix(tcp_pose)


class FixedSimCamera:
    """A rendered mono camera fixed in the cell, watching a textured plate on the arm's
    tool (:class:`drivers.interfaces.Camera`; ``mount`` is ``"fixed"``)."""

    mount = "fixed"
    stereo = False

    def __init__(
        self,
        arm: Arm,
        *,
        K: np.ndarray | None = None,
        dist: np.ndarray | None = None,
        image_size: tuple[int, int] = IMAGE_SIZE,
        noise_grey: float = NOISE_GREY,
        start_pose: tuple[float, ...] = FIXED_START_POSE,
        seed: int = 0,
    ) -> None:
        self.arm = arm
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.fov_deg = NOMINAL_FOV_DEG  # datasheet values, for the planner
        self.start_pose = [float(v) for v in start_pose]  # where the plate faces the camera
        self.nominal_T_base_camera = nominal_fixed_camera(start_pose)
        self.noise_grey = float(noise_grey)
        self.render_seconds = 0.0
        self._rng = np.random.default_rng(seed)
        K = K_LEFT.copy() if K is None else np.asarray(K, float)
        dist = DIST_LEFT.copy() if dist is None else np.asarray(dist, float)
        T_tcp_scene = _plate_frame()
        scene = blocks_on_table(
            np.random.default_rng(seed + 1), T_tcp_scene, table_size=PLATE_SIZE_M
        )
        T_base_camera = true_fixed_camera(self.nominal_T_base_camera)
        self._truth = FixedCameraTruth(K, dist, T_base_camera, scene, T_tcp_scene, self.image_size)
        self._canvas: Canvas = make_canvas(K, dist, self.image_size)

    @property
    def ground_truth(self) -> FixedCameraTruth:
        return self._truth

    def grab(self) -> Frame:
        """Render the plate where the arm holds it now."""
        t0 = time.perf_counter()
        T_camera_tcp = self._truth.T_camera_tcp(rendered_pose(self.arm))
        image = render(self._truth.scene, T_camera_tcp, self._canvas, self._rng, self.noise_grey)
        self.render_seconds += time.perf_counter() - t0
        return Frame(image, frame_stamp(self.arm), None)

    def close(self) -> None:
        """Nothing to release."""


def open_sim_cell_camera(url: str, arm: Arm | None) -> Camera:
    """The device registry's simulated camera: ``sim?mount=fixed[&noise=GREY&distortion=0
    &seed=N]`` is a :class:`FixedSimCamera` watching the plate on ``arm``'s tool; any
    other ``sim`` URL is a camera on the hand (:func:`sim_backend.camera.open_sim_camera`)."""
    _, kind, options = parse_device_url(url)
    if "mount" not in options:
        return open_sim_camera(url, arm)
    if options.pop_str("mount") != "fixed":
        raise ValueError(f"{url!r}: mount=fixed or no mount (a camera on the hand: 'sim')")
    if kind not in ("", "mono"):
        raise ValueError(f"{url!r}: a fixed simulated camera is mono ('sim?mount=fixed')")
    if arm is None:
        raise ValueError(f"{url!r}: a fixed simulated camera watches an arm; none was given")
    noise, seed, dist = render_options(options)
    return FixedSimCamera(arm, noise_grey=noise, seed=seed, dist=dist)


def fixed_errors(result: dict[str, Any], T_base_camera: np.ndarray) -> dict[str, Any]:
    """A fixed-camera result (``base_camera``) against the true ``T_base_camera``: the
    rotation error (deg; its vector in the base frame, the frame of the result's
    per-axis 1-sigma) and the camera centre's error (mm, base frame), each with the
    reported 1-sigma (RMS over the axes, ``sqrt`` of the covariance's trace) and the
    per-axis errors over their 1-sigma."""
    bc = result["base_camera"]
    unc = bc["uncertainty"]
    R = np.asarray(bc["R_base_camera"], dtype=float)
    w = Rotation.from_matrix(R @ T_base_camera[:3, :3].T).as_rotvec()  # exp([w]x) R_true = R
    dt = np.asarray(bc["t_base_camera"], dtype=float) - T_base_camera[:3, 3]
    rot_axes = np.radians(np.asarray(unc["rotation_axes_deg"], dtype=float))
    t_axes = np.asarray(unc["t_base_camera_m"], dtype=float)
    return {
        "rot_deg": float(np.degrees(np.linalg.norm(w))),
        "rot_sigma_deg": float(unc["rotation_deg"]),
        "centre_mm": float(1000 * np.linalg.norm(dt)),
        "centre_sigma_mm": float(1000 * unc["translation_m"]),
        "rot_norm": w / rot_axes,
        "centre_norm": dt / t_axes,
    }
