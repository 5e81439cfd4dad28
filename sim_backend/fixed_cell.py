"""The simulated eye-to-hand cell: a camera fixed in the cell, a textured object on the TCP.

Ground truth for the eye-to-hand path (docs/eye_to_hand.md). A point ``X_tcp`` of
the object carried by the tool is seen in view ``i`` at

    x_camera = T_camera_base T_base_tcp_i X_tcp

computed here directly in that form (not through the solver's role swap, so the
tests check the swap against an independent model). The cell's nominal layout
(:data:`NOMINAL_BASE_CAMERA`, :data:`NOMINAL_TCP_SCENE`) is a camera on a stand
beside a UR5e, looking at the region in front of the arm where the tool holds
the object about half a metre away.

Frames: ``T_base_camera`` (the fixed camera's pose in the robot base frame),
``T_base_tcp`` (reported TCP pose), ``T_tcp_scene`` (the object's frame on the
tool), points in the TCP frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from planner.scene import SEED000_BOX_M, SEED000_POINTS, box_faces_scene
from sim_backend.synthetic import Camera, look_at, seed000_affine_camera, viewing_poses
from solver.documents.observations import FORMAT
from solver.poses import matrix_to_pose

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
