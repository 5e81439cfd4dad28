"""Universal Robots e-series kinematics: forward kinematics, inverse kinematics
and joint limits, from the published Denavit-Hartenberg parameters.

Frames: ``T_base_tcp`` maps TCP-frame coordinates (the tool flange, no tool
offset) to base-frame ones, the frame of ``ur_rtde``'s ``getActualTCPPose()``
with a zero TCP offset. Joints ``q`` in radians, base to wrist 3.

Standard DH convention: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

_ALPHA = (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0)
_TWO_PI = 2 * np.pi


@dataclass(frozen=True)
class URModel:
    """One UR model: DH ``d`` and ``a`` (metres), joint limits (rad), reach (m)."""

    name: str
    d: tuple[float, float, float, float, float, float]
    a: tuple[float, float, float, float, float, float]
    q_min: tuple[float, ...] = (-_TWO_PI, -_TWO_PI, -np.pi, -_TWO_PI, -_TWO_PI, -_TWO_PI)
    q_max: tuple[float, ...] = (_TWO_PI, _TWO_PI, np.pi, _TWO_PI, _TWO_PI, _TWO_PI)
    max_joint_speed: float = np.pi  # rad/s, the e-series' base and shoulder limit

    @property
    def reach(self) -> float:
        return abs(self.a[1]) + abs(self.a[2]) + abs(self.d[3]) + abs(self.d[5])


# Universal Robots' published DH parameters for the e-series. Elbow limited to
# +-180 degrees (self-collision), all other joints +-360 degrees.
UR_MODELS: dict[str, URModel] = {
    "ur3e": URModel(
        "ur3e",
        (0.15185, 0, 0, 0.13105, 0.08535, 0.0921),
        (0, -0.24355, -0.2132, 0, 0, 0),
        max_joint_speed=np.pi,
    ),
    "ur5e": URModel("ur5e", (0.1625, 0, 0, 0.1333, 0.0997, 0.0996), (0, -0.425, -0.3922, 0, 0, 0)),
    "ur10e": URModel(
        "ur10e",
        (0.1807, 0, 0, 0.17415, 0.11985, 0.11655),
        (0, -0.6127, -0.57155, 0, 0, 0),
        max_joint_speed=2 * np.pi / 3,
    ),
    "ur16e": URModel(
        "ur16e",
        (0.1807, 0, 0, 0.17415, 0.11985, 0.11655),
        (0, -0.4784, -0.36, 0, 0, 0),
        max_joint_speed=2 * np.pi / 3,
    ),
}


def get_model(name: str) -> URModel:
    """The model named ``name`` (case-insensitive, e.g. ``UR5e``); KeyError names the choices."""
    key = name.lower()
    if key not in UR_MODELS:
        raise KeyError(f"unknown robot model {name!r}; known: {sorted(UR_MODELS)}")
    return UR_MODELS[key]


def forward(model: URModel, q: np.ndarray | list[float]) -> np.ndarray:
    """``T_base_tcp`` (4x4) of joint angles ``q``."""
    T = np.eye(4)
    for theta, d, a, alpha in zip(q, model.d, model.a, _ALPHA, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        T = T @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
    return T


def within_limits(model: URModel, q: np.ndarray | list[float]) -> bool:
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= np.asarray(model.q_min)) and np.all(q <= np.asarray(model.q_max)))


# Typical UR configurations (elbow up, wrist down) used as IK starting points.
_SEEDS = (
    (0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
    (0.0, -1.0, 2.0, -2.5, -1.57, 0.0),
    (1.57, -1.57, 1.57, -1.57, -1.57, 0.0),
    (-1.57, -1.57, 1.57, -1.57, -1.57, 0.0),
    (0.0, -2.0, -1.57, 0.0, 1.57, 0.0),
    (3.14, -1.57, 1.57, -1.57, -1.57, 0.0),
)

IK_TOLERANCE = 1e-9
"""Position (m) and rotation (rad) error below which an IK solution is exact."""


def _pose_error(q: np.ndarray, model: URModel, T_goal: np.ndarray) -> np.ndarray:
    T = forward(model, q)
    dR = Rotation.from_matrix(T_goal[:3, :3].T @ T[:3, :3]).as_rotvec()
    return np.concatenate([T[:3, 3] - T_goal[:3, 3], dR])


def inverse(
    model: URModel, T_base_tcp: np.ndarray, q_near: np.ndarray | list[float] | None = None
) -> np.ndarray | None:
    """Joint angles reaching ``T_base_tcp`` within joint limits, nearest to ``q_near``
    among the solutions found; ``None`` when the pose is out of reach.

    Damped least squares from ``q_near`` and typical configurations; every
    solution is checked by forward kinematics to :data:`IK_TOLERANCE`.
    """
    if np.linalg.norm(T_base_tcp[:3, 3]) > model.reach + 0.05:
        return None
    starts = [] if q_near is None else [np.asarray(q_near, dtype=float)]
    starts += [np.asarray(s) for s in _SEEDS]
    lo, hi = np.asarray(model.q_min), np.asarray(model.q_max)
    best: np.ndarray | None = None
    for q0 in starts:
        sol = least_squares(
            _pose_error,
            np.clip(q0, lo, hi),
            args=(model, T_base_tcp),
            bounds=(lo, hi),
            xtol=1e-15,
            ftol=1e-15,
            gtol=1e-15,
            max_nfev=200,
        )
        if np.max(np.abs(sol.fun)) > IK_TOLERANCE:
            continue
        q = sol.x
        if q_near is None:
            return q
        if best is None or np.linalg.norm(q - q_near) < np.linalg.norm(best - q_near):
            best = q
        if np.linalg.norm(q - q_near) < 1.0:
            return q
    return best
