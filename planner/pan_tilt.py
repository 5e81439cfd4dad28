"""What a pan-tilt head can give as calibration motion, and its kinematics.

Seed 000 (section 1) names active heads as the other kind of controlled
motion besides a robot hand. A pan-tilt unit turns the camera about two axes
only: the pan axis, fixed in the head's base, and the tilt axis, carried by
the pan stage. Every pose it reaches is a rotation about the pan axis after a
rotation about the tilt axis; when the two axes meet in one point ``c`` (the
usual head design), every relative motion ``B_1i`` is a rotation about that
same point. Seed 000's eq. (10) then loses rank (docs/seed_notes.md, "Scale"): the
camera's rotation relative to the mount and its affine intrinsics are still
determined, the metric scale is not. Where the camera sits relative to the
axes does not change this (the fixed point moves with it); what makes the
scale observable is axes that do not meet (a tilt axis offset from the pan
axis, or a head carried on a moving base). :func:`plan_pan_tilt` says which
case a planned set of positions is in, with the numbers that show it, by the
same motion test the affine solver applies (:func:`solver.affine.analyse_motions`
and the constants of :mod:`solver.affine.thresholds`).

Kinematics (product of exponentials): with ``S(w, q, a)`` the rigid motion
rotating by ``a`` about the axis through ``q`` with unit direction ``w``,

    T_base_tcp(pan, tilt) = S(w_pan, q_pan, pan) S(w_tilt, q_tilt, tilt) T_base_tcp_home

where both axes and ``T_base_tcp_home`` (the mount frame at pan = tilt = 0)
are expressed in the head's base frame at the home position. The "TCP" of a
head is its camera mounting plate, so poses are directly comparable with an
arm's ``T_base_tcp`` and the same observation format and solvers apply.
Angles in radians, lengths in metres, poses in UR's ``[x, y, z, rx, ry, rz]``.
Default frame (FLIR/Directed Perception convention): base ``z`` up along the
pan axis, positive pan turns left (counter-clockwise seen from above), the
camera looks along base ``+x`` at home, positive tilt raises it (so the tilt
axis points along base ``-y``); the mount frame at home has OpenCV camera
axes (``z`` forward, ``x`` right, ``y`` down), so a camera mounted square on
the plate has ``T_camera_tcp`` close to the identity.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from planner.limits import PanTiltLimits
from solver.affine import MotionAnalysis, analyse_motions
from solver.affine import thresholds as th
from solver.poses import matrix_to_pose, motion_tcp1_to_tcpi

IK_ROTATION_TOL_RAD = 1.0e-3
"""A pose is within a head's reach when the closest pan/tilt orientation is
within this angle of it: about one position step of a PTU-D46 (185.1428
arcsec = 0.9e-3 rad per pan position), the finest move the head can make."""

IK_POSITION_TOL_M = 1.0e-3
"""... and the mount origin within this distance: a 1 mm discrepancy is a
head-geometry error an order above what a factory drawing gets wrong, and an
order below the smallest calibration motion (a 2 degree step at 5 cm)."""

ZERO_TRANSLATION_M = 1.0e-9
"""Motions whose translations are all below this are pure rotations about the
mount origin (the camera plate exactly at the axes' intersection): round-off
in the 4x4 products is ~1e-16 m, and the relative fixed-point residual of
:func:`solver.affine.analyse_motions` is then round-off over round-off, so the
planner decides this case on the absolute size."""

SCALE_MARGINAL_RESIDUAL = 0.2
"""Below this fixed-point residual (but above the solver's
``SCALE_FIXED_POINT_TOL``) a plan is ``ok`` with a reason saying the scale is
weakly observable. Measured (tests/test_pan_tilt_planner.py's scene: 12
positions over +-15 deg pan and +-10 deg tilt, a 5 x 4 x 4 cm object at 0.5 m,
an affine camera, 0.5 px, 30 trials): axes 5 mm / 1 cm / 3 cm / 10 cm apart
give residuals 0.08 / 0.16 / 0.37 / 0.53 and median scale errors 18 % / 8.6 %
/ 2.8 % / 0.8 %; 0.2 separates the cases worse than about 5 %."""

AXES_MEET_TOL_M = 1.0e-4
"""Pan and tilt axes closer than this (common perpendicular) are reported as
meeting; the motion test below decides the verdict, this only words it."""

D46_TILT_HEIGHT_M = 0.0
"""Default distance of the tilt axis above the pan origin. Zero puts the base
frame origin at the axes' intersection; any value gives the same motions up to
a change of base frame, so it only matters when a head is mounted elsewhere."""

D46_CAMERA_OFFSET_M = (0.0, 0.0, 0.05)
"""Default mount origin relative to the tilt axis (base frame at home): a
camera plate 5 cm above the tilt axis, as on a D46 with its top mount."""


@dataclass(frozen=True, eq=False)
class PanTiltGeometry:
    """Axes of a pan-tilt head and its mount frame at home, in the base frame."""

    pan_axis_base: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    pan_point_base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tilt_axis_base: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    tilt_point_base: np.ndarray = field(default_factory=lambda: np.zeros(3))
    T_base_tcp_home: np.ndarray = field(default_factory=lambda: np.eye(4))

    def __post_init__(self) -> None:
        for name in ("pan_axis_base", "tilt_axis_base"):
            w = np.asarray(getattr(self, name), dtype=float)
            norm = float(np.linalg.norm(w))
            if w.shape != (3,) or norm < 1e-9:
                raise ValueError(f"{name} must be a non-zero 3-vector, got {w.tolist()}")
            object.__setattr__(self, name, w / norm)
        for name in ("pan_point_base", "tilt_point_base"):
            q = np.asarray(getattr(self, name), dtype=float)
            if q.shape != (3,):
                raise ValueError(f"{name} must be a 3-vector, got {q.tolist()}")
            object.__setattr__(self, name, q)
        T = np.asarray(self.T_base_tcp_home, dtype=float)
        if T.shape != (4, 4):
            raise ValueError(f"T_base_tcp_home must be 4x4, got shape {T.shape}")
        object.__setattr__(self, "T_base_tcp_home", T)

    def axes_distance(self) -> float:
        """Length of the common perpendicular of the pan and tilt axes (m)."""
        w1, w2 = self.pan_axis_base, self.tilt_axis_base
        d = self.tilt_point_base - self.pan_point_base
        n = np.cross(w1, w2)
        if np.linalg.norm(n) < 1e-12:  # parallel axes
            return float(np.linalg.norm(np.cross(d, w1)))
        return float(abs(d @ n) / np.linalg.norm(n))

    def to_document(self) -> dict[str, Any]:
        return {
            "pan_axis_base": self.pan_axis_base.tolist(),
            "pan_point_base": self.pan_point_base.tolist(),
            "tilt_axis_base": self.tilt_axis_base.tolist(),
            "tilt_point_base": self.tilt_point_base.tolist(),
            "T_base_tcp_home": self.T_base_tcp_home.tolist(),
        }


def head_geometry(
    tilt_height: float = D46_TILT_HEIGHT_M,
    axis_offset: float = 0.0,
    camera_offset: Sequence[float] = D46_CAMERA_OFFSET_M,
) -> PanTiltGeometry:
    """The default frame of the module docstring: a tilt axis ``tilt_height`` above
    the pan origin and ``axis_offset`` in front of the pan axis (0 = the axes
    meet), and the mount origin ``camera_offset`` from the tilt axis."""
    tilt_point = np.array([axis_offset, 0.0, tilt_height])
    T_home = np.eye(4)
    # Columns: mount x (image right) = base -y, y (image down) = base -z, z = base +x.
    T_home[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T_home[:3, 3] = tilt_point + np.asarray(camera_offset, dtype=float)
    return PanTiltGeometry(tilt_point_base=tilt_point, T_base_tcp_home=T_home)


def axis_motion(axis: np.ndarray, point: np.ndarray, angle: float) -> np.ndarray:
    """``S(w, q, a)``: rotation by ``angle`` about the axis through ``point``
    along unit ``axis``, as a 4x4 transform (``t = (I - R) q``)."""
    T = np.eye(4)
    R = Rotation.from_rotvec(np.asarray(axis) * angle).as_matrix()
    T[:3, :3] = R
    T[:3, 3] = (np.eye(3) - R) @ point
    return T


def forward(geometry: PanTiltGeometry, pan: float, tilt: float) -> np.ndarray:
    """``T_base_tcp`` of the mount at ``(pan, tilt)`` radians (product of exponentials)."""
    g = geometry
    return (
        axis_motion(g.pan_axis_base, g.pan_point_base, pan)
        @ axis_motion(g.tilt_axis_base, g.tilt_point_base, tilt)
        @ g.T_base_tcp_home
    )


def _rotation_angle(w: np.ndarray, u: np.ndarray, v: np.ndarray) -> float:
    """Paden-Kahan subproblem 1: the angle about unit ``w`` taking ``u`` to ``v``
    (their components orthogonal to ``w``)."""
    u_p = u - w * (w @ u)
    v_p = v - w * (w @ v)
    return float(np.arctan2(w @ np.cross(u_p, v_p), u_p @ v_p))


@dataclass(frozen=True)
class HeadSolution:
    """The pan/tilt closest to a pose, and how far the pose is from the head's reach."""

    pan: float
    tilt: float
    rotation_error_rad: float
    position_error_m: float

    @property
    def reachable(self) -> bool:
        return (
            self.rotation_error_rad <= IK_ROTATION_TOL_RAD
            and self.position_error_m <= IK_POSITION_TOL_M
        )


def inverse(geometry: PanTiltGeometry, T_base_tcp: np.ndarray) -> HeadSolution:
    """Pan and tilt for a mount pose, in closed form from its orientation.

    ``M = R R_home^T = Rot(w_pan, pan) Rot(w_tilt, tilt)``: ``M w_tilt`` is
    ``w_tilt`` turned by ``pan`` about ``w_pan``, and ``M^T w_pan`` is
    ``w_pan`` turned by ``-tilt`` about ``w_tilt`` (two subproblem-1 solves).
    The errors compare the forward kinematics of the result with the pose.
    """
    g = geometry
    M = T_base_tcp[:3, :3] @ g.T_base_tcp_home[:3, :3].T
    pan = _rotation_angle(g.pan_axis_base, g.tilt_axis_base, M @ g.tilt_axis_base)
    tilt = -_rotation_angle(g.tilt_axis_base, g.pan_axis_base, M.T @ g.pan_axis_base)
    T_fk = forward(g, pan, tilt)
    rot_err = float(Rotation.from_matrix(T_fk[:3, :3].T @ T_base_tcp[:3, :3]).magnitude())
    pos_err = float(np.linalg.norm(T_fk[:3, 3] - T_base_tcp[:3, 3]))
    return HeadSolution(pan, tilt, rot_err, pos_err)


@dataclass
class PanTiltPlan:
    """Head positions, their mount poses, and what they can calibrate.

    Same fields and document as the arm planner's ``Plan`` (contracts), plus
    the angles, so a routine can run it on a head driven as an arm.
    """

    angles: list[tuple[float, float]]
    poses: list[list[float]]
    verdict: str
    reasons: list[str]
    predicted: dict[str, Any]

    def to_document(self) -> dict[str, Any]:
        return {
            "angles": [list(a) for a in self.angles],
            "poses": self.poses,
            "verdict": self.verdict,
            "reasons": self.reasons,
            "predicted": self.predicted,
        }


def plan_pan_tilt(
    geometry: PanTiltGeometry,
    angles: Sequence[tuple[float, float]] | np.ndarray,
    limits: PanTiltLimits | None = None,
) -> PanTiltPlan:
    """The mount poses of planned ``(pan, tilt)`` positions and a verdict.

    Verdicts, the first that applies: ``unreachable`` (a position outside the
    limits), ``insufficient_views`` (fewer than seed 000's three positions),
    ``degenerate_motion`` (condition (i) of seed 000, section 4: a single
    rotation axis, e.g. pan only), ``scale_unobservable`` (all motions fix one
    point: the axes meet, or nearly), ``ok``.
    """
    angles_arr = np.asarray(angles, dtype=float).reshape(-1, 2)
    angle_list = [(float(p), float(t)) for p, t in angles_arr]
    T = np.stack([forward(geometry, p, t) for p, t in angle_list]) if angle_list else None
    poses = [matrix_to_pose(Ti) for Ti in T] if T is not None else []
    d_axes = geometry.axes_distance()
    predicted: dict[str, Any] = {"axes_distance_m": d_axes, "positions": len(angle_list)}

    def result(verdict: str, reasons: list[str]) -> PanTiltPlan:
        return PanTiltPlan(angle_list, poses, verdict, reasons, predicted)

    if limits is not None:
        outside = [(i, limits.violation(p, t)) for i, (p, t) in enumerate(angle_list)]
        reasons = [f"position {i}: {why}" for i, why in outside if why is not None]
        if reasons:
            return result("unreachable", reasons)
    if len(angle_list) < th.MIN_VIEWS_AFFINE:
        return result(
            "insufficient_views",
            [f"{len(angle_list)} positions; seed 000 needs at least {th.MIN_VIEWS_AFFINE}"],
        )
    # The motions B_1i and seed 000's conditions on them (as solver.affine tests them).
    B = motion_tcp1_to_tcpi(T)
    motions = analyse_motions(B[:, :3, :3], B[:, :3, 3])
    predicted.update(_motion_summary(B, motions))
    return result(*_judge_motions(B, motions, d_axes, predicted))


def _motion_summary(B: np.ndarray, motions: MotionAnalysis) -> dict[str, Any]:
    """What the motions ``B_1i`` show of seed 000's conditions, JSON-ready."""
    rotvecs = Rotation.from_matrix(B[1:, :3, :3]).as_rotvec()
    return {
        "rotation_angles_deg": motions.angles_deg.tolist(),
        "rotation_axes_tcp": [
            (r / np.linalg.norm(r)).tolist() if np.linalg.norm(r) > 0 else None for r in rotvecs
        ],
        "max_axis_angle_deg": motions.max_axis_angle_deg,
        "max_screw_fraction": motions.screw_fraction,
        "fixed_point_residual": motions.fixed_point_residual,
        "max_translation_m": float(np.linalg.norm(B[1:, :3, 3], axis=1).max()),
        "fixed_point_tcp1": (
            motions.fixed_point.tolist() if motions.fixed_point is not None else None
        ),
    }


def _judge_motions(
    B: np.ndarray, motions: MotionAnalysis, d_axes: float, predicted: dict[str, Any]
) -> tuple[str, list[str]]:
    """The verdict on the motions (seed 000, section 4) and its reasons; ``predicted``
    gets the scale lever when the scale is observable."""
    if motions.max_axis_angle_deg < th.MIN_AXIS_ANGLE_DEG:
        return "degenerate_motion", [
            f"the rotation axes span {motions.max_axis_angle_deg:.2f} deg "
            f"(< {th.MIN_AXIS_ANGLE_DEG} deg): one axis only (seed 000, section 4, "
            "condition (i)); combine pan and tilt"
        ]
    pure_rotations = bool(np.all(np.linalg.norm(B[1:, :3, 3], axis=1) < ZERO_TRANSLATION_M))
    if pure_rotations or motions.fixed_point_residual < th.SCALE_FIXED_POINT_TOL:
        q = motions.fixed_point
        where = (
            "the pan and tilt axes meet"
            if d_axes < AXES_MEET_TOL_M
            else f"the axes are only {d_axes * 1000:.1f} mm apart"
        )
        return "scale_unobservable", [
            f"every motion is a rotation about one point ({where}; the point is "
            f"{np.linalg.norm(q):.3f} m from the mount, residual "
            f"{0.0 if pure_rotations else motions.fixed_point_residual:.2g} < "
            f"{th.SCALE_FIXED_POINT_TOL}): the "
            "rotation and affine intrinsics are determined, the metric scale is not; "
            "offset the tilt axis from the pan axis or carry the head on an arm"
        ]
    # How much translation is left once the best common rotation centre is removed:
    # the lever that fixes the scale (docs/seed_notes.md, "Scale").
    A = np.vstack([np.eye(3) - Ri for Ri in B[1:, :3, :3]])
    lever = (A @ motions.fixed_point - np.concatenate(B[1:, :3, 3])).reshape(-1, 3)
    predicted["scale_lever_m"] = float(np.sqrt(np.mean(np.sum(lever**2, axis=1))))
    if motions.fixed_point_residual >= SCALE_MARGINAL_RESIDUAL:
        return "ok", []
    return "ok", [
        f"scale weakly observable: residual {motions.fixed_point_residual:.2f} < "
        f"{SCALE_MARGINAL_RESIDUAL} (a {predicted['scale_lever_m'] * 1000:.1f} mm lever; "
        f"axes {d_axes * 1000:.1f} mm apart); expect a scale error of several percent "
        "at 0.5 px: offset the axes further or widen the motions"
    ]


def spread_angles(
    n_views: int, pan_span: float = np.deg2rad(30.0), tilt_span: float = np.deg2rad(20.0)
) -> list[tuple[float, float]]:
    """``n_views`` positions around home, alternating pan and tilt so that every
    pair of motions has distinct axes: home first, then points on an ellipse of
    half-axes ``pan_span / 2`` and ``tilt_span / 2``."""
    if n_views < 1:
        raise ValueError(f"n_views must be >= 1, got {n_views}")
    out = [(0.0, 0.0)]
    for k in range(n_views - 1):
        a = 2.0 * np.pi * k / max(n_views - 1, 1)
        out.append((0.5 * pan_span * np.cos(a), 0.5 * tilt_span * np.sin(a)))
    return out
