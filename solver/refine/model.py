"""The refinement's data and model (:mod:`solver.refine`): what is observed, what is estimated.

Frames as everywhere in motioncal: a scene point ``X`` in the robot base
frame is seen in view ``i`` through ``x_tcp = T_tcp_base_i X`` (optionally
corrected by a small robot-pose error ``(phi_i, rho_i)``: ``y = R(phi_i)
x_tcp + rho_i``), ``x_camera = R_camera_tcp y + t_camera_tcp`` and, for a
stereo rig, ``x_right = R_right_left x_camera + t_right_left``.
:func:`flatten_observations` turns parsed observations into that data.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from solver.documents.observations import Observations
from solver.refine import thresholds as rth


@dataclass(frozen=True)
class CameraSpec:
    """Which intrinsics of one camera are estimated."""

    estimate_skew: bool = False
    aspect_ratio: float | None = None  # fixed fy / fx; None: fy free
    dist_terms: tuple[str, ...] = ()  # estimated subset of DIST_TERMS; the rest fixed at 0
    fixed_intrinsics: bool = False  # K and distortion known: nothing of the camera estimated

    def intrinsic_names(self) -> list[str]:
        if self.fixed_intrinsics:
            return []
        names = ["fx"] + ([] if self.aspect_ratio is not None else ["fy"]) + ["cx", "cy"]
        return names + (["skew"] if self.estimate_skew else [])


@dataclass(frozen=True)
class Observed:
    """The image observations of one camera, flattened: ``uv[l]`` is the image of
    scene point ``point[l]`` in view ``view[l]``."""

    uv: np.ndarray  # (m, 2) pixels
    view: np.ndarray  # (m,) int
    point: np.ndarray  # (m,) int

    def subset(self, keep: np.ndarray) -> Observed:
        return Observed(self.uv[keep], self.view[keep], self.point[keep])

    def __len__(self) -> int:
        return len(self.uv)


@dataclass(frozen=True)
class BAData:
    """What the bundle adjustment fits: observations, the robot poses, the scene size."""

    left: Observed
    T_base_tcp: np.ndarray  # (n, 4, 4) reported TCP poses
    n_points: int
    right: Observed | None = None
    target_points: np.ndarray | None = None  # (k, 3) target frame, known geometry

    @property
    def n_views(self) -> int:
        return len(self.T_base_tcp)


@dataclass(frozen=True)
class BAModel:
    """What is estimated, and the robot-pose prior."""

    left: CameraSpec = field(default_factory=CameraSpec)
    right: CameraSpec | None = None
    pose_sigma: tuple[float, float] | None = None  # (rad, m) 1-sigma per view; None: exact
    prior_scale_px: float = 1.0  # pixel noise that puts the prior in pixel units


@dataclass(frozen=True)
class CameraState:
    K: np.ndarray  # 3x3
    dist: np.ndarray  # (5,) k1, k2, p1, p2, k3


@dataclass(frozen=True)
class BAState:
    """A full set of parameter values."""

    camera: CameraState
    R_camera_tcp: np.ndarray
    t_camera_tcp: np.ndarray
    points_base: np.ndarray | None = None  # (k, 3)
    T_base_target: np.ndarray | None = None  # 4x4 with a known target
    corrections: np.ndarray | None = None  # (n, 6): rotvec (rad), translation (m)
    right: CameraState | None = None
    R_right_left: np.ndarray | None = None
    t_right_left: np.ndarray | None = None

    def T_camera_tcp(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_camera_tcp
        T[:3, 3] = self.t_camera_tcp
        return T

    def scene_points_base(self, data: BAData) -> np.ndarray:
        """The scene points in the base frame (the target's, mapped by its pose)."""
        if self.points_base is not None:
            return self.points_base
        assert self.T_base_target is not None and data.target_points is not None
        T = self.T_base_target
        return data.target_points @ T[:3, :3].T + T[:3, 3]

    def T_base_camera(self, data: BAData) -> np.ndarray:
        """Each view's camera pose in the base frame, corrections applied, ``(n, 4, 4)``."""
        T_tcp_base = corrected_tcp_from_base(data.T_base_tcp, self.corrections)
        return np.linalg.inv(self.T_camera_tcp() @ T_tcp_base)


def corrected_tcp_from_base(T_base_tcp: np.ndarray, corrections: np.ndarray | None) -> np.ndarray:
    """``C_i T_tcp_base_i``: the reported poses inverted, each view's correction applied."""
    T_tcp_base = np.linalg.inv(T_base_tcp)
    if corrections is None:
        return T_tcp_base
    # C_i = (exp([phi_i]_x), rho_i): y = R(phi_i) x_tcp + rho_i
    C = RigidTransform.from_components(corrections[:, 3:], Rotation.from_rotvec(corrections[:, :3]))
    return C.as_matrix() @ T_tcp_base


@dataclass(frozen=True)
class Problem:
    """Observations flattened for the bundle adjustment, with their track ids."""

    data: BAData
    track_ids: list[str]  # scene point index -> track id
    dropped_tracks: list[str]  # seen in fewer than MIN_VIEWS_PER_POINT views


def flatten_observations(obs: Observations, track_ids: list[str] | None = None) -> Problem:
    """All tracks seen in at least two views (left camera; the right too for stereo)."""
    counts: dict[str, int] = {}
    for view in obs.views:
        for tid in view.points:
            counts[tid] = counts.get(tid, 0) + 1
    ids = obs.track_ids if track_ids is None else track_ids
    keep = [t for t in ids if counts.get(t, 0) >= rth.MIN_VIEWS_PER_POINT]
    dropped = [t for t in ids if counts.get(t, 0) < rth.MIN_VIEWS_PER_POINT]
    index = {t: j for j, t in enumerate(keep)}

    def observed(right: bool) -> Observed:
        uv, vi, pj = [np.zeros((0, 2))], [np.zeros(0, dtype=int)], [np.zeros(0, dtype=int)]
        for i, view in enumerate(obs.views):
            pts = (view.points_right or {}) if right else view.points
            n = len(pts)
            # each view's tracks in one pass: their indices (-1: not kept) and pixels
            j = np.fromiter(map(index.get, pts, itertools.repeat(-1)), dtype=int, count=n)
            p = np.fromiter(itertools.chain.from_iterable(pts.values()), float, 2 * n)
            kept = j >= 0
            uv.append(p.reshape(n, 2)[kept])
            pj.append(j[kept])
            vi.append(np.full(int(kept.sum()), i))
        return Observed(np.concatenate(uv), np.concatenate(vi), np.concatenate(pj))

    right = observed(True) if obs.rig == "stereo" else None
    data = BAData(observed(False), obs.T_base_tcp_all(), len(keep), right)
    return Problem(data, keep, dropped)
