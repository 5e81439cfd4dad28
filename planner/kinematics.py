"""Universal Robots e-series kinematics: forward kinematics, inverse kinematics,
joint limits and straight-line (``moveL``) path feasibility, from the published
Denavit-Hartenberg parameters.

Frames: ``T_base_tcp`` maps TCP-frame coordinates (the tool flange, no tool
offset) to base-frame ones, the frame of ``ur_rtde``'s ``getActualTCPPose()``
with a zero TCP offset. Joints ``q`` in radians, base to wrist 3.

Standard DH convention: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``.

Inverse kinematics is closed form (the classic decomposition of a UR arm: the
base angle from the wrist centre, the wrist angles as ZYZ Euler angles of the
flange in frame 1, then the planar three-link elbow), giving up to eight
solutions; each is checked by forward kinematics and, where round-off near a
singularity leaves it short of :data:`IK_TOLERANCE`, polished by damped least
squares.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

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


def _dh(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """One standard DH link transform ``Rz(theta) Tz(d) Tx(a) Rx(alpha)``."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def _rigid_inverse(T: np.ndarray) -> np.ndarray:
    """The inverse of a rigid transform ``[R t; 0 1]``: ``[R^T -R^T t; 0 1]``."""
    inv = np.eye(4)
    inv[:3, :3] = T[:3, :3].T
    inv[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return inv


def forward(model: URModel, q: np.ndarray | list[float]) -> np.ndarray:
    """``T_base_tcp`` (4x4) of joint angles ``q``."""
    T = np.eye(4)
    for theta, d, a, alpha in zip(q, model.d, model.a, _ALPHA, strict=True):
        T = T @ _dh(theta, d, a, alpha)
    return T


def within_limits(model: URModel, q: np.ndarray | list[float]) -> bool:
    q = np.asarray(q, dtype=float)
    return bool(np.all(q >= np.asarray(model.q_min)) and np.all(q <= np.asarray(model.q_max)))


# Typical UR configurations (elbow up, wrist down); the first is the reference
# configuration when no nearby joint position is given.
_SEEDS = (
    (0.0, -1.57, 1.57, -1.57, -1.57, 0.0),
    (0.0, -1.0, 2.0, -2.5, -1.57, 0.0),
    (1.57, -1.57, 1.57, -1.57, -1.57, 0.0),
    (-1.57, -1.57, 1.57, -1.57, -1.57, 0.0),
    (0.0, -2.0, -1.57, 0.0, 1.57, 0.0),
    (3.14, -1.57, 1.57, -1.57, -1.57, 0.0),
)

HOME_JOINTS = (np.pi, -np.pi / 2, np.pi / 2, -np.pi / 2, -np.pi / 2, 0.0)
"""Elbow up, wrist down: the configuration a cell starts from when only its TCP
pose is known (the IK solution of the start pose nearest to it is taken)."""

IK_TOLERANCE = 1e-9
"""Position (m) and rotation (rad) error below which an IK solution is exact."""

_WRIST_SINGULAR = 1e-12
"""|sin(q5)| below which the wrist is singular (joints 4 and 6 aligned)."""


def _pose_error(q: np.ndarray, model: URModel, T_goal: np.ndarray) -> np.ndarray:
    T = forward(model, q)
    dR = Rotation.from_matrix(T_goal[:3, :3].T @ T[:3, :3]).as_rotvec()
    return np.concatenate([T[:3, 3] - T_goal[:3, 3], dR])


def _polish(model: URModel, q0: np.ndarray, T_goal: np.ndarray) -> np.ndarray | None:
    """Damped least squares from ``q0`` within joint limits; ``None`` if it stays inexact."""
    lo, hi = np.asarray(model.q_min), np.asarray(model.q_max)
    sol = least_squares(
        _pose_error,
        np.clip(q0, lo, hi),
        args=(model, T_goal),
        bounds=(lo, hi),
        xtol=1e-15,
        ftol=1e-15,
        gtol=1e-15,
        max_nfev=200,
    )
    return sol.x if np.max(np.abs(sol.fun)) <= IK_TOLERANCE else None


def inverse_all(
    model: URModel, T_base_tcp: np.ndarray, q6_singular: float = 0.0
) -> list[np.ndarray]:
    """Every closed-form IK solution (up to 8) of ``T_base_tcp``, angles in ``(-pi, pi]``,
    not yet checked against joint limits or polished.

    The wrist centre ``p05 = p06 - d6 z6`` fixes ``q1`` (its distance to the
    plane of joints 2-4 must be ``d4``: two solutions); the flange rotation in
    frame 1 is ``Rz(q2+q3+q4) Ry(-q5) Rz(q6)``, ZYZ Euler angles (two signs of
    ``q5``); the origin of frame 3 then fixes the planar elbow ``q2, q3`` (two
    solutions) and ``q4``. At a wrist singularity ``q6`` is set to ``q6_singular``.
    """
    d1, _, _, d4, d5, d6 = model.d
    a2, a3 = model.a[1], model.a[2]
    p05 = T_base_tcp[:3, 3] - d6 * T_base_tcp[:3, 2]
    r = math.hypot(p05[0], p05[1])
    if r < abs(d4):
        return []
    psi = math.atan2(p05[1], p05[0])
    offset = math.asin(d4 / r)
    solutions = []
    for q1 in (psi + offset, psi + math.pi - offset):
        T16 = _rigid_inverse(_dh(q1, d1, 0.0, _ALPHA[0])) @ T_base_tcp
        for phi, q5, q6 in _wrist_angles(T16[:3, :3], q6_singular):
            T14 = T16 @ _rigid_inverse(_dh(q5, d5, 0.0, _ALPHA[4]) @ _dh(q6, d6, 0.0, 0.0))
            x, y = T14[0, 3], T14[1, 3]
            c3 = (x * x + y * y - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-12:
                continue
            for q3 in (math.acos(min(1.0, max(-1.0, c3))), -math.acos(min(1.0, max(-1.0, c3)))):
                q2 = math.atan2(y, x) - math.atan2(a3 * math.sin(q3), a2 + a3 * math.cos(q3))
                q = np.array([q1, q2, q3, phi - q2 - q3, q5, q6])
                solutions.append(np.pi - np.mod(np.pi - q, _TWO_PI))
    return solutions


def _wrist_angles(R16: np.ndarray, q6_singular: float) -> list[tuple[float, float, float]]:
    """``(q2+q3+q4, q5, q6)`` with ``R16 = Rz(phi) Ry(-q5) Rz(q6)`` for both signs of ``q5``.

    The IK equations of the wrist, read off the third row and column of
    ``R16`` (``cos q5 = R16[2, 2]``); taken from the entries directly rather
    than through a generic ZYZ conversion so that they stay exact up to the
    singularity ``sin q5 = 0``, where only ``phi -+ q6`` is defined and ``q6``
    is set to ``q6_singular``.
    """
    s5 = math.hypot(R16[0, 2], R16[1, 2])
    c5 = float(R16[2, 2])
    if s5 < _WRIST_SINGULAR:
        sign = 1.0 if c5 > 0 else -1.0  # R16 = Rz(phi + sign q6) up to round-off
        phi = math.atan2(R16[1, 0], R16[0, 0]) - sign * q6_singular
        return [(phi, 0.0 if c5 > 0 else math.pi, q6_singular)]
    out = []
    for sign in (1.0, -1.0):  # sin(-q5) = sign * s5
        phi = math.atan2(sign * R16[1, 2], sign * R16[0, 2])
        q6 = math.atan2(sign * R16[2, 1], -sign * R16[2, 0])
        out.append((phi, -math.atan2(sign * s5, c5), q6))
    return out


def _nearest_equivalents(model: URModel, q: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
    """Solutions ``q`` ``(k, 6)`` with each joint moved by a multiple of 2 pi to the angle
    nearest ``q_ref`` within its limits; the solutions where some joint has no such
    angle in its range are dropped."""
    copies = q[:, :, None] + _TWO_PI * np.arange(-2, 3)  # (k, 6, 5)
    lo, hi = np.asarray(model.q_min)[:, None], np.asarray(model.q_max)[:, None]
    inside = (copies >= lo) & (copies <= hi)
    distance = np.where(inside, np.abs(copies - np.asarray(q_ref)[:, None]), np.inf)
    nearest = np.take_along_axis(copies, np.argmin(distance, axis=2)[:, :, None], axis=2)
    return nearest[:, :, 0][inside.any(axis=2).all(axis=1)]


def inverse(
    model: URModel, T_base_tcp: np.ndarray, q_near: np.ndarray | list[float] | None = None
) -> np.ndarray | None:
    """Joint angles reaching ``T_base_tcp`` within joint limits, nearest to ``q_near``
    (default: a typical elbow-up, wrist-down configuration) among all solutions;
    ``None`` when the pose is out of reach.

    Closed form (:func:`inverse_all`, complete: no closed-form solution within
    the limits means none exists), the nearest solution verified by forward
    kinematics to :data:`IK_TOLERANCE` and polished by least squares if
    round-off near a singularity leaves it short (the next nearest is tried if
    polishing fails).
    """
    shoulder = np.array([0.0, 0.0, model.d[0]])
    if np.linalg.norm(T_base_tcp[:3, 3] - shoulder) > sum(map(abs, model.a + model.d[3:])):
        return None  # farther from the shoulder than the stretched arm
    q_ref = np.asarray(_SEEDS[0] if q_near is None else q_near, dtype=float)
    solutions = inverse_all(model, T_base_tcp, q6_singular=float(q_ref[5]))
    if not solutions:
        return None
    candidates = _nearest_equivalents(model, np.stack(solutions), q_ref)
    distances = np.linalg.norm(candidates - q_ref, axis=1)
    best, best_distance = None, math.inf
    for k in np.argsort(distances, kind="stable"):
        if distances[k] >= best_distance:
            break  # sorted: none of the rest is nearer
        cand = candidates[k]
        if np.max(np.abs(forward(model, cand) - T_base_tcp)) > IK_TOLERANCE:
            cand = _polish(model, cand, T_base_tcp)
            if cand is None:
                continue
        distance = float(np.linalg.norm(cand - q_ref))
        if distance < best_distance:
            best, best_distance = cand, distance
    return best


def configuration(model: URModel, q: np.ndarray | list[float]) -> tuple[int, int, int]:
    """The IK branch of ``q``: shoulder, elbow and wrist signs (each +1 or -1).

    Shoulder: which of the two base angles of :func:`inverse_all` (the arm on
    one side of the wrist centre or the other); elbow: the sign of ``q3``;
    wrist: the sign of ``sin q5``. A straight-line move between poses of
    different branches must pass a singularity.
    """
    q = np.asarray(q, dtype=float)
    T = forward(model, q)
    p05 = T[:3, 3] - model.d[5] * T[:3, 2]
    psi = math.atan2(p05[1], p05[0])
    shoulder = 1 if math.cos(q[0] - psi) >= 0 else -1
    return shoulder, 1 if math.sin(q[2]) >= 0 else -1, 1 if math.sin(q[4]) >= 0 else -1


# --------------------------------------------------------------------------- straight-line moves

PATH_STEP_M = 0.03
"""Spacing (m, rotations converted with :data:`ROTATION_LEVER_ARM_M`) of the
points of a straight-line path checked by inverse kinematics."""

ROTATION_LEVER_ARM_M = 0.10
"""A tool rotation of one radian counts as a translation of this many metres (a
point 10 cm from the flange moves at the linear speed cap)."""

MAX_JOINT_STEP_RAD = 0.5
"""Largest joint change between two checked path points: more means the linear
path passes a singularity or flips configuration, where a real controller stops
with a protective stop."""


@dataclass(frozen=True)
class LinearPath:
    """A straight-line (``moveL``) TCP path checked point by point in joint space."""

    joints: list[np.ndarray] = field(default_factory=list)  # at every checked point
    distance: float = 0.0  # m, the larger of translation and lever-arm rotation
    failure: str | None = None  # why the path is infeasible; None if it is feasible

    @property
    def feasible(self) -> bool:
        return self.failure is None


def linear_path(
    model: URModel, T_start: np.ndarray, q_start: np.ndarray, T_goal: np.ndarray
) -> LinearPath:
    """Check the straight-line path from ``T_start`` (joints ``q_start``) to ``T_goal``:
    position interpolated linearly, orientation by slerp, every
    :data:`PATH_STEP_M` solved by IK from the previous point, no joint jumping
    more than :data:`MAX_JOINT_STEP_RAD` between points."""
    dp = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
    rotations = Rotation.from_matrix(np.stack([T_start[:3, :3], T_goal[:3, :3]]))
    angle = float((rotations[0].inv() * rotations[1]).magnitude())
    distance = max(dp, angle * ROTATION_LEVER_ARM_M)
    steps = max(1, math.ceil(distance / PATH_STEP_M))
    s_all = np.linspace(0.0, 1.0, steps + 1)[1:]
    R_all = Slerp([0.0, 1.0], rotations)(s_all).as_matrix()
    q = np.asarray(q_start, dtype=float)
    joints = []
    for s, R in zip(s_all, R_all, strict=True):
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = (1 - s) * T_start[:3, 3] + s * T_goal[:3, 3]
        q_next = inverse(model, T, q)
        where = "the target" if s == 1.0 else f"the path point at {100 * s:.0f}% of the way"
        if q_next is None:
            return LinearPath(joints, distance, f"{where} is out of reach within the joint limits")
        if np.max(np.abs(q_next - q)) > MAX_JOINT_STEP_RAD:
            return LinearPath(
                joints,
                distance,
                f"the path passes a singularity or a configuration change near {where}",
            )
        joints.append(q_next)
        q = q_next
    return LinearPath(joints, distance)


def motion_duration(distance: float, speed: float, acceleration: float) -> float:
    """Time (s) of a trapezoidal (or triangular) speed profile over ``distance`` (m)."""
    if distance <= 0:
        return 0.0
    d_ramp = speed * speed / acceleration  # accelerating plus decelerating distance
    if distance >= d_ramp:
        return distance / speed + speed / acceleration
    return 2.0 * math.sqrt(distance / acceleration)


def start_branch_joints(
    model: URModel, T_base_tcp: np.ndarray, q_start: np.ndarray
) -> np.ndarray | None:
    """The joints reaching ``T_base_tcp`` continuously from ``q_start``: on the start's IK
    branch (a move to another branch passes a singularity) and with no joint more than
    half a turn from the start's. :func:`inverse` wraps a joint that
    would pass its +-360 degree limit by a full turn (the solution nearest ``q_start``
    within the limits); no move from the start reaches that one without turning the
    joint the long way round, so it counts as out of reach. ``None`` if there is none."""
    q = inverse(model, T_base_tcp, q_start)
    if q is None or configuration(model, q) != configuration(model, q_start):
        return None
    return q if np.all(np.abs(q - q_start) < np.pi) else None
