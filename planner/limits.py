"""Motion limits: what every motion of an arm or a head is checked against before it is sent.

The drivers refuse a motion outside these limits (never clamp it); the planner
plans within them. :class:`MotionLimits` are a plan request's limits
(:class:`solver.documents.plan_request.PlanLimits`: their defaults and bounds are
written there once) with the workspace test; :class:`PanTiltLimits` bound a
pan-tilt head's angles and speeds.

Units: metres and m/s, m/s^2 for an arm's TCP (base frame); radians and rad/s
for a head.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.documents.plan_request import PlanLimits

# Bounds no request may leave (issue 12, finding 8). Defined here by the HTTP half of
# the issue; the configuration's own bounds are to use the same constants.
SPEED_FLOOR_M_S = 1e-3
"""Slowest tool speed a request may ask for: 1 mm/s takes 80 s over a routine's usual
80 mm step, about the longest any step may last; below it a job only looks stuck
(``{"speed": 1e-300}`` sat in ``moving`` until cancelled)."""
SPEED_CEILING_M_S = 1.0
"""Fastest tool speed any request or configuration may set: UR's default safety limit
for the tool is 1.5 m/s; a calibration has no use for more than 1 m/s."""
ACCELERATION_FLOOR_M_S2 = 1e-2
"""Smallest tool acceleration: 1 cm/s^2 reaches the speed floor in 0.1 s, and 0.1 m/s
(the default cap) in 10 s; below it a move is all ramp."""
ACCELERATION_CEILING_M_S2 = 5.0
"""Largest tool acceleration: well under UR's own 15 m/s^2 tool limit, ten times the
default cap."""


@dataclass(frozen=True)
class MotionLimits(PlanLimits):
    """Caps applied to every motion, checked before it is sent."""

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
