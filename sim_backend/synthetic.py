"""Synthetic scenes with ground truth: the stand-in for a camera on a robot hand.

Builds what a real cell would produce (TCP poses and tracked image points in a
``motioncal.observations/1`` document) from a known scene, a known hand-eye
transform and a known camera, so that tests and benchmarks can measure the
solver against the truth. The truth is returned beside the document and never
put into it.

Frames: ``T_base_tcp`` (TCP pose in the robot base frame), ``T_camera_tcp``
(maps TCP-frame coordinates to camera-frame ones), points in the base frame.
Cameras: an exact affine camera ``p = A x_camera[:2] + p0`` (seed 000's model,
section 2), or an OpenCV pinhole camera with distortion, projected through
``cv2.projectPoints`` so that the solver's own projection code is checked
against an independent one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from planner.scene import SEED000_BOX_M, SEED000_POINTS, box_faces_scene
from solver.camera_model import AffineCamera
from solver.documents.observations import FORMAT
from solver.poses import matrix_to_pose

SEED000_DISTANCE_M = 0.5  # seed 000, section 6: the box (planner.scene) about 50 cm away
SEED000_VIEWS = 12  # ... seen from 12 positions


@dataclass(frozen=True)
class PinholeCamera:
    """An OpenCV pinhole camera: ``K`` (3x3) and distortion ``(k1, k2, p1, p2, k3)``."""

    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))

    def project(self, x_camera: np.ndarray) -> np.ndarray:
        """Image points ``(k, 2)`` of camera-frame points ``(k, 3)``."""
        uv, _ = cv2.projectPoints(
            np.ascontiguousarray(x_camera, dtype=float), np.zeros(3), np.zeros(3), self.K, self.dist
        )
        return uv.reshape(-1, 2)


Camera = AffineCamera | PinholeCamera


@dataclass(frozen=True)
class GroundTruth:
    """What the simulated cell really was; for tests and benchmarks only."""

    T_camera_tcp: np.ndarray
    T_base_tcp: np.ndarray
    points_base: np.ndarray
    track_ids: list[str]
    camera: Camera
    outlier_tracks: list[str] = field(default_factory=list)

    @property
    def R_camera_tcp(self) -> np.ndarray:
        return self.T_camera_tcp[:3, :3]

    def points_tcp1(self) -> np.ndarray:
        """The scene points in the TCP frame of the first view, ``(k, 3)``."""
        T_tcp1_base = np.linalg.inv(self.T_base_tcp[0])
        return self.points_base @ T_tcp1_base[:3, :3].T + T_tcp1_base[:3, 3]


# --------------------------------------------------------------------------- scenes


def planar_scene(
    rng: np.random.Generator,
    n_points: int = 100,
    size: float = 0.2,
    centre: np.ndarray | None = None,
) -> np.ndarray:
    """Random points on a horizontal plane (the degenerate scene of factorization)."""
    centre = np.array([0.6, 0.0, 0.0]) if centre is None else np.asarray(centre, dtype=float)
    pts = np.zeros((n_points, 3))
    pts[:, :2] = rng.uniform(-size / 2, size / 2, (n_points, 2))
    return centre + pts


# --------------------------------------------------------------------------- poses


def look_at(camera_position: np.ndarray, target: np.ndarray, roll_rad: float = 0.0) -> np.ndarray:
    """``T_base_camera`` of a camera at ``camera_position`` aiming its optical axis
    (+z) at ``target``, rolled by ``roll_rad`` about that axis."""
    z = target - camera_position
    z = z / np.linalg.norm(z)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_base_camera = np.column_stack([x, y, z]) @ Rotation.from_rotvec([0, 0, roll_rad]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R_base_camera
    T[:3, 3] = camera_position
    return T


def random_hand_eye(rng: np.random.Generator) -> np.ndarray:
    """A random ``T_camera_tcp``: any rotation, a few centimetres of offset."""
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-0.08, 0.08, 3)
    return T


def viewing_poses(
    rng: np.random.Generator,
    target: np.ndarray,
    n_views: int = SEED000_VIEWS,
    distance: float = SEED000_DISTANCE_M,
    direction: np.ndarray | None = None,
    spread_deg: float = 25.0,
    distance_jitter: float = 0.06,
    aim_jitter: float = 0.015,
    roll_deg: float = 30.0,
) -> np.ndarray:
    """Camera poses ``T_base_camera`` ``(n, 4, 4)`` looking at ``target`` from around ``direction``.

    Viewing directions spread over a cone of ``spread_deg``, distances and aim
    points jittered: the motions between views then have axes that do not all
    meet in one point, so the metric scale is observable (seed 000, section 4;
    docs/seed_notes.md on look-at orbits).
    """
    direction = np.array([1.0, 1.0, -1.4]) if direction is None else np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    poses = []
    for _ in range(n_views):
        tilt = Rotation.from_rotvec(
            _random_perpendicular(rng, direction) * np.deg2rad(rng.uniform(0, spread_deg))
        )
        d = tilt.apply(direction)
        aim = target + rng.uniform(-aim_jitter, aim_jitter, 3)
        dist = distance + rng.uniform(-distance_jitter, distance_jitter)
        roll = np.deg2rad(rng.uniform(-roll_deg, roll_deg))
        poses.append(look_at(aim - dist * d, aim, roll))
    return np.stack(poses)


def orbit_poses(
    target: np.ndarray,
    n_views: int = 6,
    distance: float = 0.5,
    spread_deg: float = 25.0,
    direction: np.ndarray | None = None,
) -> np.ndarray:
    """A look-at orbit: same distance, same aim point. Every motion fixes ``target``,
    so the scale is unobservable (docs/seed_notes.md)."""
    direction = np.array([1.0, 1.0, -1.4]) if direction is None else np.asarray(direction, float)
    direction = direction / np.linalg.norm(direction)
    perp = _unit_perpendicular(direction)
    poses = []
    for i in range(n_views):
        phi = 2 * np.pi * i / n_views
        axis = Rotation.from_rotvec(direction * phi).apply(perp)
        d = Rotation.from_rotvec(axis * np.deg2rad(spread_deg)).apply(direction)
        poses.append(look_at(target - distance * d, target, roll_rad=0.3 * np.sin(3 * phi)))
    return np.stack(poses)


def screw_motion(
    axis: np.ndarray, pivot: np.ndarray, angle_rad: float, along_m: float
) -> np.ndarray:
    """The 4x4 screw motion rotating by ``angle_rad`` about the line through ``pivot``
    with unit direction ``axis`` and translating by ``along_m`` along it."""
    screw = np.eye(4)
    screw[:3, :3] = Rotation.from_rotvec(axis * angle_rad).as_matrix()
    screw[:3, 3] = pivot - screw[:3, :3] @ pivot + axis * along_m
    return screw


def single_axis_poses(
    T_base_camera_start: np.ndarray,
    axis_base: np.ndarray,
    pivot_base: np.ndarray,
    angles_deg: np.ndarray,
    pitch_m_per_rad: float = 0.02,
) -> np.ndarray:
    """Screw motions of the camera about one fixed axis (distinct translations,
    one rotation axis): the degenerate motion of eq. (9)."""
    axis = np.asarray(axis_base, float) / np.linalg.norm(axis_base)
    poses = []
    for a in np.deg2rad(angles_deg):
        poses.append(screw_motion(axis, pivot_base, a, pitch_m_per_rad * a) @ T_base_camera_start)
    return np.stack(poses)


def translation_poses(
    T_base_camera_start: np.ndarray, rng: np.random.Generator, n_views: int = 6, step: float = 0.04
) -> np.ndarray:
    """Pure translations of the camera: no rotation at all."""
    poses = []
    for i in range(n_views):
        T = T_base_camera_start.copy()
        if i:
            T[:3, 3] += rng.uniform(-step, step, 3)
        poses.append(T)
    return np.stack(poses)


def _unit_perpendicular(v: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0, 0]) if abs(v[0]) < 0.9 else np.array([0, 1.0, 0])
    p = np.cross(v, helper)
    return p / np.linalg.norm(p)


def _random_perpendicular(rng: np.random.Generator, v: np.ndarray) -> np.ndarray:
    p = _unit_perpendicular(v)
    return Rotation.from_rotvec(v * rng.uniform(0, 2 * np.pi)).apply(p)


# --------------------------------------------------------------------------- cameras


def seed000_affine_camera(
    rng: np.random.Generator | None = None, skew_b: float = 0.0, distance: float = 0.5
) -> AffineCamera:
    """An exact affine camera equivalent to a 1500 px lens at ``distance`` (weak perspective),
    with optional off-diagonal ``b`` (paraperspective, seed 000 section 5.3) in units of ``c``."""
    fx, fy = 1500.0, 1500.0 * (1.02 if rng is None else rng.uniform(0.95, 1.05))
    c = fy / distance
    A = np.array([[fx / distance, 0.0], [skew_b * c, c]])
    return AffineCamera(A, np.array([640.0, 480.0]))


def seed000_pinhole_camera(dist: np.ndarray | None = None) -> PinholeCamera:
    """A 1500 px pinhole camera on a 1280 x 960 sensor (docs/seed_notes.md's perspective case)."""
    K = np.array([[1500.0, 0.0, 640.0], [0.0, 1510.0, 480.0], [0.0, 0.0, 1.0]])
    return PinholeCamera(K, np.zeros(5) if dist is None else np.asarray(dist, float))


# --------------------------------------------------------------------------- observations


def simulate(
    rng: np.random.Generator,
    points_base: np.ndarray,
    T_base_camera: np.ndarray,
    T_camera_tcp: np.ndarray,
    camera: Camera,
    noise_px: float = 0.0,
    image_size: tuple[int, int] = (1280, 960),
    missing_fraction: float = 0.0,
    outlier_tracks: int = 0,
    outlier_px: tuple[float, float] = (15.0, 60.0),
) -> tuple[dict[str, Any], GroundTruth]:
    """Observe ``points_base`` from camera poses ``T_base_camera``; the observation
    document and the ground truth.

    ``missing_fraction`` drops that share of (view, point) observations at random
    (tracks become incomplete); ``outlier_tracks`` tracks are mismatched: in half
    of the views their point is displaced by ``outlier_px`` pixels.
    """
    T_base_tcp = T_base_camera @ T_camera_tcp
    k = len(points_base)
    ids = [str(j) for j in range(k)]
    bad = (
        sorted(rng.choice(k, size=outlier_tracks, replace=False).tolist()) if outlier_tracks else []
    )
    views = []
    for T_bc in T_base_camera:
        T_cb = np.linalg.inv(T_bc)
        x_camera = points_base @ T_cb[:3, :3].T + T_cb[:3, 3]
        uv = camera.project(x_camera) + rng.normal(0.0, noise_px, (k, 2)) * (noise_px > 0)
        keep = rng.uniform(size=k) >= missing_fraction
        for j in bad:
            if rng.uniform() < 0.5:
                angle = rng.uniform(0, 2 * np.pi)
                uv[j] += rng.uniform(*outlier_px) * np.array([np.cos(angle), np.sin(angle)])
        views.append(
            {"points": {ids[j]: [float(uv[j, 0]), float(uv[j, 1])] for j in range(k) if keep[j]}}
        )
    for view, T in zip(views, T_base_tcp, strict=True):
        view["tcp_pose"] = matrix_to_pose(T)
    doc = {
        "format": FORMAT,
        "rig": "mono",
        "image_size": list(image_size),
        "views": [{"tcp_pose": v["tcp_pose"], "points": v["points"]} for v in views],
        "meta": {"source": "sim_backend.synthetic"},
    }
    truth = GroundTruth(T_camera_tcp, T_base_tcp, points_base, ids, camera, [ids[j] for j in bad])
    return doc, truth


def seed000_scene(
    rng: np.random.Generator,
    camera: Camera | None = None,
    noise_px: float = 0.0,
    n_views: int = SEED000_VIEWS,
    n_points: int = SEED000_POINTS,
    box_size: tuple[float, float, float] = SEED000_BOX_M,
    **simulate_kwargs: Any,
) -> tuple[dict[str, Any], GroundTruth]:
    """Seed 000's experiment (section 6): a 5x4x4 cm box at 50 cm, 12 views, 132 points."""
    points = box_faces_scene(rng, n_points, box_size)
    centre = points.mean(axis=0)
    T_base_camera = viewing_poses(rng, centre, n_views)
    camera = seed000_affine_camera(rng) if camera is None else camera
    return simulate(
        rng, points, T_base_camera, random_hand_eye(rng), camera, noise_px, **simulate_kwargs
    )
