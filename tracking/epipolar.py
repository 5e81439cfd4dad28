"""Geometric outlier rejection: matches off the epipolar geometry fitted robustly to them."""

from __future__ import annotations

import numpy as np

from solver.stereo.epipolar import robust_fundamental

MIN_EPIPOLAR_MATCHES = 15
"""Fewer matches than this between two views are not tested against each other:
the 8-point samples of a robust fit need several times their size."""


def epipolar_inliers(
    pts_a: np.ndarray, pts_b: np.ndarray, threshold_px: float
) -> tuple[np.ndarray, np.ndarray | None]:
    """Matches within ``threshold_px`` (Sampson distance) of the epipolar geometry
    fitted robustly to them (:func:`solver.stereo.epipolar.robust_fundamental`: LMedS on
    normalised 8-point samples, polished), and ``F`` (``x_b^T F x_a = 0``); all
    inliers and ``None`` when there are too few matches to decide.

    A scene dominated by one plane (or parallel planes) leaves the epipole weakly
    determined: a mismatch displaced like the parallax of another epipole then
    passes. The test is a safeguard; the solvers' residual tests decide last.
    """
    n = len(pts_a)
    if n < MIN_EPIPOLAR_MATCHES:
        return np.ones(n, bool), None
    estimate = robust_fundamental(np.asarray(pts_a, float), np.asarray(pts_b, float))
    return np.abs(estimate.residuals_px) <= threshold_px, estimate.F


def epipolar_distance(F: np.ndarray, pts_a: np.ndarray, pts_b: np.ndarray) -> np.ndarray:
    """Symmetric distance (px) of matches to their epipolar lines (``x_b^T F x_a = 0``)."""
    a = np.column_stack([pts_a, np.ones(len(pts_a))])
    b = np.column_stack([pts_b, np.ones(len(pts_b))])
    lb = a @ F.T  # lines in image b
    la = b @ F  # lines in image a
    r = np.abs(np.sum(b * lb, axis=1))
    return 0.5 * (r / np.hypot(lb[:, 0], lb[:, 1]) + r / np.hypot(la[:, 0], la[:, 1]))
