"""Viewing geometry of a planned view: where the camera is, what it sees of the scene.

The planner reasons about camera poses and converts them to TCP poses with the
nominal mount: ``T_base_tcp = T_base_camera @ T_camera_tcp`` (``T_camera_tcp``
maps TCP-frame coordinates to camera-frame ones). The camera is a pinhole
built from the stated field of view and image size (OpenCV ``K``, principal
point at the image centre, ``z`` forward, ``x`` right, ``y`` down); the scene
is a ball of the stated radius about its centre, in the base frame.

A planned view is the start view turned about the scene centre (seed 000's
calibration motions are rotations; section 4): a *tilt* of the line of sight
by an angle about an axis perpendicular to it, at an *azimuth* measured in the
start image, a *roll* about the line of sight, and a *shift* of the scene
centre's image against where the start sees it, at (a multiple of) the
start's distance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from planner import margins as mg


@dataclass(frozen=True)
class ViewCamera:
    """The pinhole camera a plan assumes: ``K`` from the field of view."""

    K: np.ndarray
    image_size: tuple[int, int]  # (width, height)

    @classmethod
    def from_fov(cls, image_size: tuple[int, int], fov_deg: tuple[float, float]) -> ViewCamera:
        w, h = image_size
        fx = (w / 2) / math.tan(math.radians(fov_deg[0]) / 2)
        fy = (h / 2) / math.tan(math.radians(fov_deg[1]) / 2)
        return cls(np.array([[fx, 0.0, w / 2], [0.0, fy, h / 2], [0.0, 0.0, 1.0]]), image_size)

    @property
    def centre_px(self) -> np.ndarray:
        return self.K[:2, 2]

    @property
    def focal_px(self) -> np.ndarray:
        return np.diag(self.K)[:2]


@dataclass(frozen=True)
class ViewDesign:
    """One planned view relative to the start view (angles in radians, shift in px)."""

    tilt: float
    azimuth: float
    roll: float
    shift_px: tuple[float, float] = (0.0, 0.0)
    depth_factor: float = 1.0  # scene distance over the start's


@dataclass(frozen=True)
class Visibility:
    """What one view sees of the scene ball."""

    depth_m: float  # scene centre along the optical axis
    centre_px: tuple[float, float] | None  # its image (None when behind the camera)
    radius_px: float  # image radius of the ball
    border_px: float  # smallest distance of the ball's image to the image border (< 0: cut)
    centre_offset_px: float  # distance of the centre's image to the image centre

    def in_view(self, camera: ViewCamera) -> bool:
        """The whole ball is in front of the camera and inside the image with the margin."""
        margin = mg.IMAGE_MARGIN_FRACTION * min(camera.image_size)
        return self.centre_px is not None and self.border_px >= margin


def scene_in_camera(T_base_camera: np.ndarray, centre_base: np.ndarray) -> np.ndarray:
    """The scene centre in camera coordinates."""
    return T_base_camera[:3, :3].T @ (centre_base - T_base_camera[:3, 3])


def visibility(
    T_base_camera: np.ndarray, camera: ViewCamera, centre_base: np.ndarray, radius: float
) -> Visibility:
    """Where the scene ball appears in the image of a camera at ``T_base_camera``."""
    x = scene_in_camera(T_base_camera, centre_base)
    depth = float(x[2])
    if depth <= radius:
        return Visibility(depth, None, math.inf, -math.inf, math.inf)
    uv = camera.K[:2, :2] @ (x[:2] / depth) + camera.centre_px
    # the ball's angular radius, seen along its own ray, drawn at the local scale
    distance = float(np.linalg.norm(x))
    half_angle = math.asin(min(1.0, radius / distance))
    cos_ray = depth / distance
    radius_px = float(np.max(camera.focal_px)) * math.tan(half_angle) / cos_ray**2
    w, h = camera.image_size
    border = min(uv[0], w - uv[0], uv[1], h - uv[1]) - radius_px
    offset = float(np.linalg.norm(uv - camera.centre_px))
    return Visibility(depth, (float(uv[0]), float(uv[1])), radius_px, float(border), offset)


@dataclass(frozen=True)
class StartFrame:
    """The start view's line of sight and image basis, shared by all its designed views."""

    R_base_camera: Rotation  # the start camera's orientation
    sight: np.ndarray  # unit line of sight, start camera centre to the scene centre (base)
    e1: np.ndarray  # the start camera's x axis made perpendicular to the sight
    e2: np.ndarray  # sight x e1
    centre_base: np.ndarray
    x_start: np.ndarray  # the scene centre in start-camera coordinates

    @classmethod
    def of(cls, T_base_camera_start: np.ndarray, centre_base: np.ndarray) -> StartFrame:
        R = Rotation.from_matrix(T_base_camera_start[:3, :3])
        sight = centre_base - T_base_camera_start[:3, 3]
        sight = sight / np.linalg.norm(sight)
        e1 = R.apply([1.0, 0.0, 0.0])
        e1 = e1 - sight * (e1 @ sight)
        e1 /= np.linalg.norm(e1)
        x_start = scene_in_camera(T_base_camera_start, centre_base)
        return cls(R, sight, e1, np.cross(sight, e1), np.asarray(centre_base, float), x_start)


def designed_camera_pose(start: StartFrame, camera: ViewCamera, design: ViewDesign) -> np.ndarray:
    """``T_base_camera`` of a designed view (see the module docstring).

    The line of sight ``s`` (start camera centre to the scene centre) is
    turned by ``tilt`` about ``cos(az) e1 + sin(az) e2`` (``e1, e2`` the start
    camera's ``x, y`` axes made perpendicular to ``s``) and the camera rolled
    about ``s`` by ``roll``; the camera is then placed so that the scene centre
    sits at ``depth_factor`` times the start's distance and at the start's
    image position plus ``shift_px``.
    """
    axis = math.cos(design.azimuth) * start.e1 + math.sin(design.azimuth) * start.e2
    tilt_roll = Rotation.from_rotvec(np.stack([axis * design.tilt, start.sight * design.roll]))
    R_view = tilt_roll[0] * tilt_roll[1] * start.R_base_camera
    x = start.x_start
    uv_centred = camera.K[:2, :2] @ (x[:2] / x[2]) + np.asarray(design.shift_px)
    depth = float(x[2]) * design.depth_factor
    x_view = np.append(np.linalg.solve(camera.K[:2, :2], uv_centred) * depth, depth)
    T = np.eye(4)
    T[:3, :3] = R_view.as_matrix()
    T[:3, 3] = start.centre_base - R_view.apply(x_view)
    return T
