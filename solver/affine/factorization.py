"""Seed 000, step 1: affine shape and motion by factorization (section 5.1, eq. (21)).

The centred ``2n x k`` measurement matrix ``sigma = A S`` is factored by a
rank-3 SVD (Tomasi-Kanade); the origin of the affine frame is the centroid of
the points, whose projections are the image centroids (eq. (19)). Tracks
whose residual against the per-view affine cameras (eq. (20)) is far above the
others' are mismatches and are excluded. Image ``v`` points down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.affine import thresholds as th


@dataclass(frozen=True)
class AffineFactorization:
    """Affine shape and motion (seed 000, eq. (21)): ``p_ji = N_i S_j + n_i``."""

    N: np.ndarray  # (n, 2, 3) the per-view affine cameras N_i
    n: np.ndarray  # (n, 2) the per-view image origins n_i (image centroids, eq. (19))
    S: np.ndarray  # (k, 3) affine shape in the scene-centred affine frame
    singular_values: np.ndarray  # of the centred 2n x k measurement matrix
    residual_rms_px: float  # RMS of the rank-3 fit over all entries


def affine_factorization(uv: np.ndarray) -> AffineFactorization:
    """Tomasi-Kanade factorization of the centred ``2n x k`` measurement matrix.

    Seed 000, section 5.1, eq. (21): ``sigma = A S`` solved by a rank-3 SVD;
    the origin of the affine frame is the centroid of the points, whose
    projections are the image centroids (eq. (19)). ``uv`` is ``(n, k, 2)``.
    """
    n_views, k, _ = uv.shape
    n_i = uv.mean(axis=1)
    W = (uv - n_i[:, None, :]).transpose(0, 2, 1).reshape(2 * n_views, k)
    U, s, Vt = np.linalg.svd(W, full_matrices=False)
    root = np.sqrt(s[:3])
    N_stack = U[:, :3] * root
    S = Vt[:3].T * root
    resid = W - N_stack @ S.T
    return AffineFactorization(
        N_stack.reshape(n_views, 2, 3), n_i, S, s, float(np.sqrt(np.mean(resid**2)))
    )


def track_residuals(uv: np.ndarray, fact: AffineFactorization) -> np.ndarray:
    """RMS residual (px) of every track ``(k,)`` against the views' affine cameras,
    its affine coordinates fitted by least squares (eq. (20): ``S_j = B^+ sigma_j``)."""
    n_views, k, _ = uv.shape
    N_stack = fact.N.reshape(2 * n_views, 3)
    W = (uv - fact.n[:, None, :]).transpose(0, 2, 1).reshape(2 * n_views, k)
    S, *_ = np.linalg.lstsq(N_stack, W, rcond=None)
    return np.sqrt(np.mean((W - N_stack @ S) ** 2, axis=0))


def robust_factorization(uv: np.ndarray) -> tuple[AffineFactorization, np.ndarray, np.ndarray]:
    """Factorization with mismatched tracks found by their residual and excluded.

    Refit on the inliers, reclassify every track against the new fit, until the
    inlier set is stable. Returns the inlier fit, the inlier mask ``(k,)`` and
    every track's residual (px) against that fit.
    """
    k = uv.shape[1]
    inliers = np.ones(k, dtype=bool)
    fact = affine_factorization(uv)
    r = track_residuals(uv, fact)
    for _ in range(th.OUTLIER_MAX_ITERATIONS):
        limit = max(th.OUTLIER_MIN_RESIDUAL_PX, th.OUTLIER_RESIDUAL_FACTOR * float(np.median(r)))
        new = r <= limit
        if new.sum() < th.MIN_COMPLETE_TRACKS_AFFINE or np.array_equal(new, inliers):
            break
        inliers = new
        fact = affine_factorization(uv[:, inliers])
        r = track_residuals(uv, fact)
    return fact, inliers, r


def perspective_residual_ratio(singular_values: np.ndarray, n_views: int, k: int) -> float | None:
    """Per-entry RMS residual of the rank-3 fit over that of a rank-6 fit.

    About 1 for pixel noise alone, well above 1 when a structured (perspective)
    residual is present. ``None`` when there are too few views or tracks.
    """
    m = 2 * n_views
    dof3, dof6 = (m - 3) * (k - 4), (m - 6) * (k - 7)
    if dof6 <= 0:
        return None
    s2 = singular_values**2
    var3, var6 = s2[3:].sum() / dof3, s2[6:].sum() / dof6
    if var6 <= 0:
        return None
    return float(np.sqrt(var3 / var6))
