"""Seed 000, section 4: what the robot motions alone say about uniqueness.

(i) two distinct rotation axes, (ii) a translation not orthogonal to its axis;
and the stronger scale test of docs/seed_notes.md: when all motions are rotations
about axes through one point, eq. (10) loses rank and the metric scale is
unobservable. Motions are ``B_1i = T_i^-1 T_1`` (TCP-1 to TCP-i coordinates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from solver.affine import thresholds as th


@dataclass(frozen=True)
class MotionAnalysis:
    """What the robot motions alone say about seed 000's uniqueness condition."""

    angles_deg: np.ndarray  # rotation angle of every B_1i, i >= 2
    max_axis_angle_deg: float  # widest angle between two rotation axes (lines)
    screw_fraction: float  # largest |t . axis| / |t| over rotating motions
    fixed_point_residual: float  # relative residual of t_i = (I - R_i) q
    fixed_point: np.ndarray | None  # that q, in TCP-1 coordinates (m)


def analyse_motions(R: np.ndarray, t: np.ndarray) -> MotionAnalysis:
    """Seed 000, section 4: (i) two distinct rotation axes, (ii) a translation not
    orthogonal to its axis; and the stronger scale test of docs/seed_notes.md (all
    motions rotations about axes through one point)."""
    # the motions' rotations are products of the poses' own (orthonormal to round-off):
    # scipy's orthonormality check would cost 35 us of the 50 (issue 14)
    rotvecs = Rotation.from_matrix(R[1:], assume_valid=True).as_rotvec()
    angles = np.linalg.norm(rotvecs, axis=1)
    rotating = angles > np.deg2rad(th.MIN_ROTATION_DEG)
    axes = rotvecs[rotating] / angles[rotating, None]
    max_axis = 0.0
    if len(axes) >= 2:
        cos = np.clip(np.abs(axes @ axes.T), 0.0, 1.0)
        max_axis = float(np.degrees(np.arccos(cos.min())))
    t_rot = t[1:][rotating]
    t_norm = np.linalg.norm(t_rot, axis=1)
    moving = t_norm > 0
    screw = float(
        np.max(np.abs(np.sum(axes * t_rot, axis=1))[moving] / t_norm[moving], initial=0.0)
    )
    # t_i = (I - R_i) q for one q and every motion <=> all motions fix q.
    A = (np.eye(3) - R[1:]).reshape(-1, 3)
    b = t[1:].reshape(-1)
    q, *_ = np.linalg.lstsq(A, b, rcond=None)
    norm_b = float(np.linalg.norm(b))
    # translations of a micron or less are no translation at all: q = 0 is a fixed point
    fp_resid = float(np.linalg.norm(A @ q - b) / norm_b) if norm_b > th.NO_TRANSLATION_M else 0.0
    return MotionAnalysis(np.degrees(angles), max_axis, screw, fp_resid, q)
