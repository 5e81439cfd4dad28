"""Motion limits: what every motion of an arm or a head is checked against before it is sent.

The drivers refuse a motion outside these limits (never clamp it); the planner
plans within them. :class:`MotionLimits` are a plan request's limits
(:class:`solver.documents.plan_request.PlanLimits`: their defaults and bounds are
written there once) with the workspace test; :class:`PanTiltLimits` bound a
pan-tilt head's angles and speeds.

Bounds no limits can leave, whoever states them (a plan request, the
configuration's ``[motion]``, an HTTP request's speed): a tool speed in
[:data:`MIN_SPEED`, :data:`MAX_SPEED`] m/s, an acceleration in
[:data:`MIN_ACCELERATION`, :data:`MAX_ACCELERATION`] m/s^2, and a workspace box
with ``workspace_min < workspace_max`` on every axis. They are checked in one
place, :meth:`MotionLimits.checked` (the plan request's schema), and a move's
own speed and acceleration by :meth:`MotionLimits.motion_problem` (between the
floors and these limits' caps).

Units: metres and m/s, m/s^2 for an arm's TCP (base frame); radians and rad/s
for a head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from solver.documents.plan_request import (
    MAX_ACCELERATION,
    MAX_SPEED,
    MIN_ACCELERATION,
    MIN_SPEED,
    PlanLimits,
    validate_limits,
)

__all__ = [
    "MAX_ACCELERATION",
    "MAX_SPEED",
    "MIN_ACCELERATION",
    "MIN_SPEED",
    "MotionLimits",
    "PanTiltLimits",
]


@dataclass(frozen=True)
class MotionLimits(PlanLimits):
    """Caps applied to every motion, checked before it is sent."""

    def checked(self, where: str = "") -> MotionLimits:
        """These limits, refused with a :class:`~solver.documents.plan_request.PlanError`
        naming the field (after ``where``) when one is outside the bounds of the module
        docstring or the box is not a box."""
        return MotionLimits.of(validate_limits(self, where))

    def motion_problem(self, speed: float, acceleration: float) -> str | None:
        """Why a linear move at ``speed`` (m/s) and ``acceleration`` (m/s^2) may not be
        sent: one outside [:data:`MIN_SPEED`, ``max_speed``] or [:data:`MIN_ACCELERATION`,
        ``max_acceleration``]; None when both are inside."""
        for name, value, low, high, unit in (
            ("speed", speed, MIN_SPEED, self.max_speed, "m/s"),
            ("acceleration", acceleration, MIN_ACCELERATION, self.max_acceleration, "m/s^2"),
        ):
            if not math.isfinite(value):
                return f"{name} {value} {unit} is not a finite number"
            if value < low:
                return f"{name} {value} {unit} is below the floor ({low} {unit})"
            if value > high:
                return f"{name} {value} {unit} is above the caps (max_{name} {high} {unit})"
        return None

    @classmethod
    def of(cls, limits: PlanLimits) -> MotionLimits:
        """The limits a plan request states, as the planner and the drivers apply them."""
        if isinstance(limits, cls):
            return limits
        return cls(
            limits.max_speed, limits.max_acceleration, limits.workspace_min, limits.workspace_max
        )

    def contains(self, pose: list[float] | tuple[float, ...] | np.ndarray) -> bool:
        """Whether the position of ``pose`` (or a point) is inside the workspace box."""
        p = np.asarray(pose, dtype=float)[:3]
        return bool(np.all(p >= self.workspace_min) and np.all(p <= self.workspace_max))


@dataclass(frozen=True)
class PanTiltLimits:
    """Angle ranges (rad) and speed caps (rad/s) allowed for a head."""

    pan: tuple[float, float] = (-np.pi, np.pi)
    tilt: tuple[float, float] = (-np.pi / 2, np.pi / 2)
    max_pan_speed: float = np.deg2rad(30.0)
    max_tilt_speed: float = np.deg2rad(30.0)

    def violation(self, pan: float, tilt: float) -> str | None:
        """Why ``(pan, tilt)`` is outside the limits, or None."""
        for name, value, (lo, hi) in (("pan", pan, self.pan), ("tilt", tilt, self.tilt)):
            if not lo <= value <= hi:
                return (
                    f"{name} {np.degrees(value):.3f} deg outside "
                    f"[{np.degrees(lo):.3f}, {np.degrees(hi):.3f}] deg"
                )
        return None

    def intersect(self, other: PanTiltLimits) -> PanTiltLimits:
        """The tighter of two sets of limits (configuration and the unit's own)."""
        return PanTiltLimits(
            (max(self.pan[0], other.pan[0]), min(self.pan[1], other.pan[1])),
            (max(self.tilt[0], other.tilt[0]), min(self.tilt[1], other.tilt[1])),
            min(self.max_pan_speed, other.max_pan_speed),
            min(self.max_tilt_speed, other.max_tilt_speed),
        )
