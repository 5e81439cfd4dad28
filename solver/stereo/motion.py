"""Seed 001 for one rigid motion of the rig: from two projective reconstructions to ``K``.

The collineation ``H12`` between view ``i``'s and view ``j``'s reconstruction
(section 3, :mod:`solver.stereo.collineation`), its checks (section 7: a small
rotation, an ill-conditioned ``H12``, an axis in a camera coordinate plane),
the motion type from the singular values of ``H12 - I`` (section 4.2), and
the closed form, eq. (22) or eq. (25), with its own checks (``tau <= 0``,
``sigma <= 0``, ``K K^T`` not positive definite). ``K`` in OpenCV's
convention (pixels, ``v`` down), mapped back from Hartley-normalised
coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from solver.stereo import thresholds as th
from solver.stereo.collineation import (
    ClosedForm,
    Collineation,
    JordanVectors,
    eq22_dual_conic,
    eq25_dual_conic,
    estimate_collineation,
    intrinsics_from_dual_conic,
    jordan_vectors,
)
from solver.stereo.epipolar import CanonicalFrame

PARAMETERS = ("alpha", "k", "u0", "v0")


@dataclass
class MotionEstimate:
    """One camera's closed form for one motion, and why it is (not) trusted."""

    points: int
    reasons: list[str] = field(default_factory=list)
    angle_deg: float | None = None
    motion_type: str | None = None  # "general" | "planar"
    singular_values: np.ndarray | None = None  # of H12 - I (rho-normalised frame)
    closed_form: ClosedForm | None = None
    formula: str | None = None
    K: np.ndarray | None = None  # pixels
    axis_camera: np.ndarray | None = None  # unit rotation axis in this camera's frame
    excluded_points: int = 0
    conditioning: dict[str, Any] = field(default_factory=dict)

    @property
    def valid(self) -> bool:
        return not self.reasons and self.K is not None

    def parameters(self) -> dict[str, float]:
        assert self.K is not None
        return describe_K(self.K)

    def diagnostics(self) -> dict[str, Any]:
        cf = self.closed_form
        d: dict[str, Any] = {
            "valid": self.valid,
            "reasons": list(self.reasons),
            "points": self.points,
            "excluded_points": self.excluded_points,
            "angle_deg": self.angle_deg,
            "motion_type": self.motion_type,
            "singular_values_H_minus_I": self.singular_values,
            "formula": self.formula,
            "tau": None if cf is None else cf.tau,
            "sigma": None if cf is None else cf.sigma,
            "mu": None if cf is None else cf.mu,
            "axis_camera": self.axis_camera,
            "conditioning": self.conditioning,
        }
        if self.K is not None:
            d["estimate"] = describe_K(self.K)
        return d


def describe_K(K: np.ndarray) -> dict[str, Any]:
    """Seed 001's parameters (eq. (3)) of an upper triangular ``K`` with ``K33 = 1``."""
    return {
        "K": K.tolist(),
        "alpha": float(K[0, 0]),
        "k": float(K[1, 1] / K[0, 0]),
        "u0": float(K[0, 2]),
        "v0": float(K[1, 2]),
    }


def motion_type(singular_values: np.ndarray) -> str:
    """Section 4.2: two small singular values of ``H12 - I`` -> planar, one -> general."""
    s = singular_values
    return "planar" if s[2] <= th.PLANAR_MOTION_RATIO * s[0] else "general"


@dataclass(frozen=True)
class MotionGeometry:
    """The collineation of one motion in one camera's canonical frame, before any formula."""

    collineation: Collineation | None
    jordan: JordanVectors | None
    points: int


def motion_geometry(
    M1: np.ndarray, M2: np.ndarray, frame: CanonicalFrame, px_per_unit: float
) -> MotionGeometry:
    """Steps 3 and 4 for one pair of reconstructions ``(k, 4)`` of the same points."""
    k = len(M1)
    if k < th.MIN_POINTS_COLLINEATION:
        return MotionGeometry(None, None, k)
    col = estimate_collineation(M1, M2, frame.P_right, px_per_unit)
    return MotionGeometry(col, jordan_vectors(col.H), k)


def check_collineation(
    col: Collineation, J: JordanVectors, formula: str
) -> tuple[str, dict[str, Any], list[str]]:
    """Section 7's conditioning checks of one collineation: the motion type, the measures
    and the reasons to reject it before any closed form."""
    s = col.judged_singular_values
    kind = motion_type(s)
    s_sys = col.system_singular_values
    eigenvalues = np.linalg.eigvals(col.H)
    cond: dict[str, Any] = {
        "judged_singular_values": s,
        "fixed_point_gap": float(s[3] / s[2]) if kind == "general" else float(s[2] / s[1]),
        "collineation_second_smallest": float(s_sys[-2]),
        "collineation_nullspace_gap": float(s_sys[-1] / s_sys[-2]) if s_sys[-2] > 0 else 1.0,
        "trace": float(np.trace(col.H)),
        "determinant": float(np.linalg.det(col.H)),
        "eigenvalue_modulus_deviation": float(np.max(np.abs(np.abs(eigenvalues) - 1.0))),
    }
    reasons = []
    if int(col.inliers.sum()) < th.MIN_POINTS_COLLINEATION:
        reasons.append("insufficient_points")
    if (
        cond["collineation_second_smallest"] < th.DEGENERATE_RELATIVE
        or cond["collineation_nullspace_gap"] > th.COLLINEATION_GAP_MAX
    ):
        reasons.append("planar_points")
    if (
        not cond["determinant"] > 0
        or not -th.TRACE_TOLERANCE <= cond["trace"] <= 4 + th.TRACE_TOLERANCE
        or cond["eigenvalue_modulus_deviation"] > th.EIGENVALUE_MODULUS_TOLERANCE
        or cond["fixed_point_gap"] > th.EIGENVECTOR_GAP_MAX
    ):
        reasons.append("ill_conditioned")
    if J.angle_deg < th.MIN_ROTATION_DEG:
        reasons.append("small_rotation")
    if formula == "eq22" and kind == "planar":
        reasons.append("planar_motion")
    return kind, cond, reasons


def closed_form_estimate(
    geo: MotionGeometry, frame: CanonicalFrame, formula: str, k_prior: float | None
) -> MotionEstimate:
    """Steps 4-5 for one motion and one camera: checks, eq. (22) or (25), ``K`` in pixels."""
    est = MotionEstimate(geo.points, formula=formula)
    col, J = geo.collineation, geo.jordan
    if col is None or J is None:
        est.reasons.append("insufficient_points")
        return est
    used = int(col.inliers.sum())
    est.points, est.excluded_points = used, geo.points - used
    est.angle_deg, est.singular_values = J.angle_deg, J.singular_values
    est.motion_type, est.conditioning, est.reasons = check_collineation(col, J, formula)
    if formula == "eq25":
        if k_prior is None:
            est.reasons.append("missing_prior")
            return est
        cf = eq25_dual_conic(J.u1, J.u2, J.u3, J.u4, k_prior)
        b = J.u3 + cf.mu * J.u4
    else:
        cf = eq22_dual_conic(J.u1, J.u2, J.u3)
        b = J.u3
    est.closed_form = cf
    if cf.degenerate:
        est.reasons.append("axis_in_camera_plane")
        return est
    if not np.isfinite(cf.tau) or cf.tau <= 0:
        est.reasons.append("tau_not_positive")
    if not np.isfinite(cf.sigma) or cf.sigma <= 0:
        est.reasons.append("sigma_not_positive")
    K_n = intrinsics_from_dual_conic(cf.A)
    if K_n is None:
        est.reasons.append("dual_conic_not_positive_definite")
        return est
    # The rotation axis in the camera frame: b ~ K r (eqs. (20), (23)).
    axis = np.linalg.solve(K_n, b[:3])
    axis /= np.linalg.norm(axis)
    est.axis_camera = axis
    to_plane_deg = np.degrees(np.arcsin(np.minimum(np.abs(axis), 1.0)))  # to x=0, y=0, z=0
    if formula == "eq22":
        near_plane = min(to_plane_deg[0], to_plane_deg[1]) < th.MIN_AXIS_PLANE_DEG
    else:  # eq. (25) is 0/0 only for an axis along the optical axis (in both planes)
        near_plane = 90.0 - to_plane_deg[2] < th.MIN_AXIS_PLANE_DEG
    if near_plane:
        est.reasons.append("axis_in_camera_plane")
    est.K = np.linalg.solve(frame.T_left, K_n)
    return est
