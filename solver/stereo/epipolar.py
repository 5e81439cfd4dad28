"""Epipolar geometry of a stereo rig and its canonical projective reconstruction.

Step 1 and 2 of seed 001's method (section 3): the fundamental matrix from the
left/right matches of all views (the rig is rigid, so one ``F`` serves every
view), estimated by the normalised 8-point algorithm, made robust to
mismatches by sampling with least-median-of-squares scoring, and polished by
least squares on the Sampson distances of the inliers; then the canonical
cameras ``P = [I|0]``, ``P' = [[e']x F + e' a^T | e']`` and the linear
triangulation of each match into the rig's projective frame.

Conventions (docs/seed_notes.md): ``x_right^T F x_left = 0``; the right epipole
``e'`` satisfies ``F^T e' = 0``. Image points are pixels (``u`` right, ``v``
down); the canonical frame is built in Hartley-normalised image coordinates
(:func:`hartley_normalisation`, isotropic, so zero skew and the aspect ratio
are preserved) with a unit-norm ``F`` -- in raw pixels the closed form of
seed 001 loses ~7 digits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from solver.stereo import thresholds as th


def hartley_normalisation(points: np.ndarray) -> np.ndarray:
    """The 3x3 similarity ``T`` moving ``points`` ``(k, 2)`` to zero mean and a mean
    distance of sqrt(2) from the origin (Hartley's normalisation, isotropic)."""
    centre = points.mean(axis=0)
    mean_dist = float(np.mean(np.linalg.norm(points - centre, axis=1)))
    s = np.sqrt(2.0) / mean_dist if mean_dist > 0 else 1.0
    return np.array([[s, 0.0, -s * centre[0]], [0.0, s, -s * centre[1]], [0.0, 0.0, 1.0]])


def homogeneous(points: np.ndarray) -> np.ndarray:
    """``(k, 2)`` to ``(k, 3)`` with a last coordinate of 1."""
    return np.column_stack([points, np.ones(len(points))])


def apply_homography(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``T`` (3x3) applied to inhomogeneous ``points`` ``(..., 2)``."""
    h = points @ T[:2, :2].T + T[:2, 2]
    w = points @ T[2, :2] + T[2, 2]
    return h / w[..., None]


def rank2(F: np.ndarray) -> np.ndarray:
    """The nearest rank-2 matrix(es) in Frobenius norm; works on stacks ``(..., 3, 3)``."""
    U, s, Vt = np.linalg.svd(F)
    s[..., 2] = 0.0
    return (U * s[..., None, :]) @ Vt


def eight_point_system(xl_n: np.ndarray, xr_n: np.ndarray) -> np.ndarray:
    """Rows ``x_right (x) x_left`` of ``A vec(F) = 0`` (row-major ``vec``), ``(..., k, 9)``."""
    hl = np.concatenate([xl_n, np.ones((*xl_n.shape[:-1], 1))], axis=-1)
    hr = np.concatenate([xr_n, np.ones((*xr_n.shape[:-1], 1))], axis=-1)
    return (hr[..., :, None] * hl[..., None, :]).reshape(*xl_n.shape[:-1], 9)


def eight_point(x_left: np.ndarray, x_right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised 8-point algorithm: ``F`` (unit norm, rank 2) from ``k >= 8`` matches
    ``(k, 2)`` in pixels, and the singular values of the normalised system (their
    second smallest says whether ``F`` is determined)."""
    Tl, Tr = hartley_normalisation(x_left), hartley_normalisation(x_right)
    A = eight_point_system(apply_homography(Tl, x_left), apply_homography(Tr, x_right))
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    F = Tr.T @ rank2(Vt[-1].reshape(3, 3)) @ Tl
    return F / np.linalg.norm(F), s / s[0]


def sampson_distance(F: np.ndarray, x_left: np.ndarray, x_right: np.ndarray) -> np.ndarray:
    """Signed Sampson distance (pixels, first-order geometric error) of each match to ``F``;
    ``F`` may be a stack ``(m, 3, 3)``, giving ``(m, k)``."""
    hl, hr = homogeneous(x_left), homogeneous(x_right)
    Fx = hl @ np.swapaxes(F, -1, -2)  # rows F x_left
    Ftx = hr @ F  # rows F^T x_right
    num = np.sum(hr * Fx, axis=-1)
    den = np.sqrt(Fx[..., 0] ** 2 + Fx[..., 1] ** 2 + Ftx[..., 0] ** 2 + Ftx[..., 1] ** 2)
    return num / np.where(den > 0, den, np.inf)


@dataclass(frozen=True)
class FundamentalEstimate:
    """``F`` and what it rests on."""

    F: np.ndarray  # 3x3, unit Frobenius norm, rank 2, x_right^T F x_left = 0
    inliers: np.ndarray  # (k,) bool over the matches
    residuals_px: np.ndarray  # (k,) Sampson distances of every match to F
    system_singular_values: np.ndarray  # of the normalised 8-point system over the inliers
    robust_sigma_px: float
    samples: int


def _sample_count(n: int) -> int:
    good = (1.0 - th.RANSAC_MAX_OUTLIER_FRACTION) ** th.MIN_MATCHES_F
    needed = np.log(1.0 - th.RANSAC_CONFIDENCE) / np.log(1.0 - good)
    return int(min(th.RANSAC_MAX_SAMPLES, max(1, np.ceil(needed)), max(1, n * (n - 1))))


def robust_fundamental(
    x_left: np.ndarray, x_right: np.ndarray, seed: int = 0, polish: bool = True
) -> FundamentalEstimate:
    """``F`` from matches ``(k, 2)`` with mismatches among them.

    Random 8-point samples scored by the median squared Sampson distance
    (LMedS), inliers within ``F_INLIER_SIGMAS`` robust standard deviations,
    the normalised 8-point algorithm on the inliers, then a least-squares
    polish of the Sampson distances (:func:`polish_fundamental`), the inliers
    re-classified against the polished ``F``. ``seed`` makes the sampling
    repeatable (no global random state).
    """
    k = len(x_left)
    if k < th.MIN_MATCHES_F:
        raise ValueError(f"need at least {th.MIN_MATCHES_F} matches for F, got {k}")
    Tl, Tr = hartley_normalisation(x_left), hartley_normalisation(x_right)
    A_all = eight_point_system(apply_homography(Tl, x_left), apply_homography(Tr, x_right))
    n_samples = _sample_count(k) if k > th.MIN_MATCHES_F else 1
    rng = np.random.default_rng(seed)
    idx = np.argsort(rng.uniform(size=(n_samples, k)), axis=1)[:, : th.MIN_MATCHES_F]
    _, _, Vt = np.linalg.svd(A_all[idx])
    F_n = rank2(Vt[:, -1].reshape(-1, 3, 3))
    F_s = Tr.T @ F_n @ Tl
    med = np.median(sampson_distance(F_s, x_left, x_right) ** 2, axis=1)
    best = int(np.argmin(med))
    inliers = _classify(sampson_distance(F_s[best], x_left, x_right), med[best], k)
    F, sv = eight_point(x_left[inliers], x_right[inliers])
    for _ in range(2):
        if polish:
            F = polish_fundamental(F, x_left[inliers], x_right[inliers])
        r = sampson_distance(F, x_left, x_right)
        new = _classify(r, float(np.median(r[inliers] ** 2)), int(inliers.sum()))
        if np.array_equal(new, inliers) or new.sum() < th.MIN_MATCHES_F:
            break
        inliers = new
        F, sv = eight_point(x_left[inliers], x_right[inliers])
    r = sampson_distance(F, x_left, x_right)
    sigma = _robust_sigma(float(np.median(r[inliers] ** 2)), int(inliers.sum()))
    return FundamentalEstimate(F, inliers, r, sv, sigma, n_samples)


def _robust_sigma(median_sq: float, n: int) -> float:
    """LMedS scale estimate (Rousseeuw) from the median squared residual of ``n`` matches."""
    return 1.4826 * (1.0 + 5.0 / max(n - th.MIN_MATCHES_F + 1, 1)) * float(np.sqrt(median_sq))


def _classify(residuals: np.ndarray, median_sq: float, n: int) -> np.ndarray:
    limit = max(th.F_INLIER_SIGMAS * _robust_sigma(median_sq, n), th.F_INLIER_FLOOR_PX)
    return np.abs(residuals) <= limit


def polish_fundamental(F: np.ndarray, x_left: np.ndarray, x_right: np.ndarray) -> np.ndarray:
    """Least-squares polish: minimise the Sampson distances over rank-2 matrices
    ``F = U diag(1, s, 0) V^T`` (7 parameters, ``U``, ``V`` as rotation vectors),
    in Hartley-normalised coordinates. Exact data do not move."""
    Tl, Tr = hartley_normalisation(x_left), hartley_normalisation(x_right)
    xl_n, xr_n = apply_homography(Tl, x_left), apply_homography(Tr, x_right)
    F_n = np.linalg.inv(Tr).T @ F @ np.linalg.inv(Tl)
    U, s, Vt = np.linalg.svd(F_n)
    # The third singular vectors multiply a zero singular value: flipping them is free.
    U[:, 2] *= np.sign(np.linalg.det(U))
    Vt[2] *= np.sign(np.linalg.det(Vt))
    x0 = np.concatenate(
        [Rotation.from_matrix(U).as_rotvec(), Rotation.from_matrix(Vt.T).as_rotvec(), [s[1] / s[0]]]
    )

    def compose(x: np.ndarray) -> np.ndarray:
        U_ = Rotation.from_rotvec(x[:3]).as_matrix()
        V_ = Rotation.from_rotvec(x[3:6]).as_matrix()
        return (U_ * np.array([1.0, x[6], 0.0])) @ V_.T

    def residuals(x: np.ndarray) -> np.ndarray:
        return sampson_distance(compose(x), xl_n, xr_n)

    if np.max(np.abs(residuals(x0))) < 1e-12:
        return F
    sol = least_squares(residuals, x0, method="lm", xtol=1e-12, ftol=1e-12)
    F_out = Tr.T @ compose(sol.x) @ Tl
    return F_out / np.linalg.norm(F_out)


# --------------------------------------------------------------------------- canonical frame


def epipoles(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(e, e')`` unit 3-vectors with ``F e = 0`` and ``F^T e' = 0``."""
    U, _, Vt = np.linalg.svd(F)
    return Vt[2], U[:, 2]


def cross_matrix(v: np.ndarray) -> np.ndarray:
    """``[v]x``, the matrix of ``w -> v x w``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def canonical_cameras(F: np.ndarray, a: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Seed 001, section 3: ``P = [I|0]`` and ``P' = [[e']x F + e' a^T | e']`` (``a = 0``
    by default: any ``a`` is a change of projective basis)."""
    _, e_right = epipoles(F)
    a = np.zeros(3) if a is None else np.asarray(a, float)
    P = np.hstack([np.eye(3), np.zeros((3, 1))])
    P_right = np.hstack([cross_matrix(e_right) @ F + np.outer(e_right, a), e_right[:, None]])
    return P, P_right


def triangulate(
    P: np.ndarray, P_right: np.ndarray, x_left: np.ndarray, x_right: np.ndarray
) -> np.ndarray:
    """Linear (DLT) triangulation of matches ``(k, 2)`` into projective points ``(k, 4)``,
    scaled so that their third coordinate is 1 (with ``P = [I|0]`` the first three are
    then the left image point)."""
    rows = np.stack(
        [
            x_left[:, :1] * P[2] - P[0],
            x_left[:, 1:] * P[2] - P[1],
            x_right[:, :1] * P_right[2] - P_right[0],
            x_right[:, 1:] * P_right[2] - P_right[1],
        ],
        axis=1,
    )
    rows /= np.linalg.norm(rows, axis=2, keepdims=True)
    _, _, Vt = np.linalg.svd(rows)
    M = Vt[:, -1]
    return M / M[:, 2:3]


@dataclass(frozen=True)
class CanonicalFrame:
    """The rig's projective frame in Hartley-normalised image coordinates."""

    T_left: np.ndarray  # pixels -> normalised left image coordinates
    T_right: np.ndarray  # ... right
    F_n: np.ndarray  # unit-norm F in normalised coordinates
    P: np.ndarray  # [I|0]
    P_right: np.ndarray  # [[e']x F_n | e']

    def reconstruct(self, x_left: np.ndarray, x_right: np.ndarray) -> np.ndarray:
        """Projective points ``(k, 4)`` of pixel matches ``(k, 2)``."""
        return triangulate(
            self.P,
            self.P_right,
            apply_homography(self.T_left, x_left),
            apply_homography(self.T_right, x_right),
        )

    def swapped(self) -> CanonicalFrame:
        """The same rig with the roles of the two cameras exchanged (``F -> F^T``)."""
        return canonical_frame(self.F_n.T, self.T_right, self.T_left, normalised=True)


def canonical_frame(
    F: np.ndarray, T_left: np.ndarray, T_right: np.ndarray, normalised: bool = False
) -> CanonicalFrame:
    """The canonical cameras of ``F`` (pixels, or normalised if ``normalised``) in the
    image normalisations ``T_left``, ``T_right``."""
    F_n = F if normalised else np.linalg.inv(T_right).T @ F @ np.linalg.inv(T_left)
    F_n = F_n / np.linalg.norm(F_n)
    P, P_right = canonical_cameras(F_n)
    return CanonicalFrame(T_left, T_right, F_n, P, P_right)
