"""Refuse, never clamp: the UR driver's checks of a motion before it is sent.

Each check raises :class:`MotionError` naming what is wrong (a pose that is
not 6 finite numbers, a ``moveJ`` joint speed or acceleration outside
``(0, cap]``, a target or a ``moveJ`` path outside the workspace box of
:class:`MotionLimits`; a ``moveL``'s speed and acceleration are
:meth:`MotionLimits.motion_problem`'s);
none changes the motion asked for. The controller's IK is asked by the arm
itself (:meth:`drivers.ur.URArm.inverse_kinematics`).

Frames: poses are ``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]`` form;
``T_flange_tcp`` is the controller's TCP offset.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from drivers.interfaces import MotionError
from planner.kinematics import URModel, forward
from planner.limits import MotionLimits

JOINT_PATH_SAMPLES = 20
"""Points of a ``moveJ`` path (linear in joint space) checked against the workspace box."""


def pose_distance(a: list[float] | np.ndarray, b: list[float] | np.ndarray) -> tuple[float, float]:
    """Translation (m) and rotation angle (rad) between two UR poses."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    dp = float(np.linalg.norm(pa[:3] - pb[:3]))
    angle = (Rotation.from_rotvec(pa[3:]).inv() * Rotation.from_rotvec(pb[3:])).magnitude()
    return dp, float(angle)


def fmt(values: Any) -> str:
    """``[0.1000, ...]``: a pose or joint vector in a message."""
    return "[" + ", ".join(f"{float(v):.4f}" for v in values) + "]"


def check_vector(values: Any, what: str) -> list[float]:
    """``values`` as 6 floats, or :class:`MotionError` if they are not 6 finite numbers."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (6,) or not np.all(np.isfinite(arr)):
        raise MotionError(f"{what} must be 6 finite numbers, got {values!r}")
    return [float(v) for v in arr]


def check_caps(speed: float, acc: float, max_speed: float, max_acc: float, unit: str) -> None:
    """Speed and acceleration inside ``(0, cap]`` (``unit``: m/s or rad/s)."""
    if not (math.isfinite(speed) and 0 < speed <= max_speed):
        raise MotionError(f"speed {speed} {unit} is outside (0, {max_speed}] {unit}")
    if not (math.isfinite(acc) and 0 < acc <= max_acc):
        raise MotionError(f"acceleration {acc} {unit}^2 is outside (0, {max_acc}] {unit}^2")


def check_in_box(limits: MotionLimits, target: list[float]) -> None:
    """The target position inside the workspace box."""
    if not limits.contains(target):
        raise MotionError(
            f"target position {fmt(target[:3])} m is outside the workspace box "
            f"{list(limits.workspace_min)}..{list(limits.workspace_max)}"
        )


def check_joint_path(
    model: URModel,
    T_flange_tcp: np.ndarray,
    limits: MotionLimits,
    start: np.ndarray,
    joints: list[float],
) -> None:
    """Every sampled TCP position of the joint-space line ``start`` -> ``joints`` in the box."""
    for s in np.linspace(0.0, 1.0, JOINT_PATH_SAMPLES + 1)[1:]:
        T = forward(model, start + s * (np.asarray(joints) - start)) @ T_flange_tcp
        if not limits.contains(T[:3, 3]):
            raise MotionError(
                f"moveJ to {fmt(joints)} takes the TCP to {fmt(T[:3, 3])} m "
                f"({100 * s:.0f}% of the way), outside the workspace box"
            )
