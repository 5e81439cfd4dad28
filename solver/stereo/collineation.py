"""The collineation between two projective reconstructions and seed 001's closed forms.

Seed 001 (Csurka, Demirdjian, Ruf, Horaud), sections 3-5: a rigid stereo rig
reconstructs the scene projectively before and after a motion; the two
reconstructions are related by a 4x4 collineation ``H12 ~ H_PE^-1 D12 H_PE``
(eq. (6)) similar to the rigid motion. Its real Jordan factorization gives
``K K^T`` of the left camera in closed form:

- :func:`estimate_collineation`: ``H12`` by a normalised linear method, then
  the normalisation by ``sign(trace) det^(1/4)`` (section 3). The linear
  system is written in image errors of both cameras, solved both ways and
  averaged. The algebraic 4-D error ``M2 x (H M1)`` weights the fourth
  coordinate by the arbitrary scale of the projective frame (in simulation,
  rescaling it changed the error of ``K`` by 2-4x); the image errors do not
  depend on it, and per motion they gave 10-35 % less error than the best
  scaling of the 4-D form (7.5 cm baseline, 1 px). Mismatched tracks are
  dropped by sampling;
- :func:`jordan_vectors`: ``cos(theta)`` from the trace, ``u1, u2`` from the
  8x8 system of section 4.2, ``u3`` (and ``u4``) the right singular vectors of
  ``H12 - I`` of its smallest singular values;
- :func:`eq22_dual_conic` (general motion, four-parameter camera) and
  :func:`eq25_dual_conic` (planar motion, or any motion, with a known aspect
  ratio; the misprints of docs/seed_notes.md corrected);
- :func:`intrinsics_from_dual_conic`: ``K`` upper triangular with ``K33 = 1``
  by a Cholesky factorization of ``K K^T``.

Frames: projective points are 4-vectors ``(x, y, 1, rho)`` of the canonical
frame of :mod:`solver.stereo.epipolar` (``P = [I|0]``, so ``(x, y)`` is the left image
point in normalised coordinates). ``H12`` maps points of reconstruction 1 to
those of reconstruction 2. The collineation is computed, and analysed, in a
frame where ``rho`` is centred and scaled (:func:`rho_normalisation`): a
change of the fourth coordinate only, so ``H12``'s eigenvalues and the first
three components of its eigenvectors -- all that eqs. (20)-(25) use -- are
those of the canonical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from solver.stereo import thresholds as th


def rho_normalisation(*point_sets: np.ndarray) -> np.ndarray:
    """4x4 ``T`` centring the fourth coordinate of projective points ``(k, 4)`` (third
    coordinate 1) and scaling it to unit RMS, from all sets pooled: the frame in which
    ``H12`` is estimated and factorized."""
    rho = np.concatenate([M[:, 3] for M in point_sets])
    centre = float(np.mean(rho))
    scale = float(np.sqrt(np.mean((rho - centre) ** 2)))
    return _rho_transform(np.array([0.0, 0.0, centre]), scale)


def rho_decorrelation(*point_sets: np.ndarray) -> np.ndarray:
    """4x4 ``T`` that removes from the fourth coordinate the part that is an affine
    function of the image point (a choice of the canonical frame's ``a``, seed 001
    section 3) and scales the rest to unit RMS. What is left depends on depth only, so
    the frame is close to an affine one whatever the baseline: the frame in which the
    singular values of ``H12 - I`` are judged (motion type, conditioning)."""
    M = np.concatenate(point_sets)
    c, *_ = np.linalg.lstsq(M[:, :3], M[:, 3], rcond=None)
    return _rho_transform(c, float(np.sqrt(np.mean((M[:, 3] - M[:, :3] @ c) ** 2))))


def _rho_transform(c: np.ndarray, scale: float) -> np.ndarray:
    """``rho -> (rho - c . (x, y, 1)) / scale``, the other coordinates unchanged."""
    scale = scale if scale > 0 else 1.0
    T = np.eye(4)
    T[3, :3] = -np.asarray(c) / scale
    T[3, 3] = 1.0 / scale
    return T


_P_LEFT = np.hstack([np.eye(3), np.zeros((3, 1))])


def project(P: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Image points ``(k, 2)`` of projective points ``(k, 4)`` through ``P`` (3x4)."""
    x = M @ P.T
    return x[:, :2] / x[:, 2:3]


def collineation_system(M1: np.ndarray, M2: np.ndarray, P_right: np.ndarray) -> np.ndarray:
    """Rows of ``A vec(H) = 0`` (row-major ``vec``) for ``M2 ~ H M1``, points ``(k, 4)``:
    for both images of reconstruction 2 (``x = P M2``, with ``P = [I|0]`` and
    ``P_right``), ``(x_i P_3 - P_i) H M1 = 0``, ``i = 1, 2``. Four equations per point,
    each an image-plane error (normalised coordinates) times a depth-like factor."""
    rows = []
    for P in (_P_LEFT, P_right):
        x = project(P, M2)
        for i in range(2):
            c = x[:, i : i + 1] * P[2] - P[i]
            rows.append((c[:, :, None] * M1[:, None, :]).reshape(-1, 16))
    return np.concatenate(rows)


def linear_collineation(
    M1: np.ndarray, M2: np.ndarray, P_right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The linear solution of :func:`collineation_system` and the system's singular
    values relative to the largest."""
    _, s, Vt = np.linalg.svd(collineation_system(M1, M2, P_right), full_matrices=False)
    return Vt[-1].reshape(4, 4), s / s[0]


def normalise_collineation(H: np.ndarray) -> np.ndarray:
    """Section 3: ``H / (sign(trace(H)) det(H)^(1/4))``, so that ``H`` has the
    eigenvalues of the rigid motion. ``det(H) <= 0`` cannot come from a motion:
    returned unscaled (the caller rejects it)."""
    d = float(np.linalg.det(H))
    if not d > 0:
        return H
    return H / (np.sign(np.trace(H)) * d**0.25)


@dataclass(frozen=True)
class Collineation:
    """``H12`` in the rho-normalised frame ``T`` (``H_canonical = T^-1 H T``)."""

    H: np.ndarray  # normalised (section 3)
    T: np.ndarray  # rho normalisation shared by both reconstructions
    inliers: np.ndarray  # (k,) bool: points used
    residuals_px: np.ndarray  # (k,) symmetric transfer residuals
    system_singular_values: np.ndarray  # of the forward linear system, relative
    judged_singular_values: np.ndarray  # of H12 - I in the rho-decorrelated frame


def transfer_residuals(
    H: np.ndarray, M1: np.ndarray, M2: np.ndarray, P_right: np.ndarray
) -> np.ndarray:
    """Symmetric transfer error per point (normalised image units): RMS over the left and
    right images of view 2 of ``H M1`` against ``M2``, and of view 1 of ``H^-1 M2``
    against ``M1``."""
    err = []
    for A, B in ((M1 @ H.T, M2), (M2 @ np.linalg.inv(H).T, M1)):
        for P in (_P_LEFT, P_right):
            err.append(project(P, A) - project(P, B))
    return np.sqrt(np.mean(np.concatenate(err, axis=1) ** 2, axis=1) * 2.0)


def symmetric_collineation(
    N1: np.ndarray, N2: np.ndarray, P_right: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The linear system of :func:`collineation_system` solved both ways, ``N2 ~ H N1``
    and ``N1 ~ G N2``, and the normalised ``H`` and ``G^-1`` averaged (the symmetric
    transfer error, to first order); with the forward system's singular values."""
    H, s = linear_collineation(N1, N2, P_right)
    G, _ = linear_collineation(N2, N1, P_right)
    H, G = normalise_collineation(H), normalise_collineation(G)
    if np.linalg.det(H) > 0 and np.linalg.det(G) > 0:
        H = normalise_collineation(H + np.linalg.inv(G))
    return H, s


def _lmeds_inliers(
    N1: np.ndarray, N2: np.ndarray, P_right: np.ndarray, px_per_unit: float, seed: int
) -> np.ndarray:
    """Minimal 5-point samples of the forward linear system, scored by the median
    transfer residual (LMedS); the inliers of the best sample."""
    k = len(N1)
    rng = np.random.default_rng(seed)
    n = th.MIN_POINTS_COLLINEATION
    idx = np.argsort(rng.uniform(size=(th.H_SAMPLES, k)), axis=1)[:, :n]
    rows = collineation_system(N1, N2, P_right).reshape(4, k, 16)
    A = rows[:, idx].transpose(1, 2, 0, 3).reshape(th.H_SAMPLES, 4 * n, 16)
    _, vecs = np.linalg.eigh(np.einsum("mki,mkj->mij", A, A))  # null vectors of the samples
    Hs = vecs[:, :, 0].reshape(-1, 4, 4)
    X = np.einsum("mij,kj->mki", Hs, N1)
    err = []
    for P in (_P_LEFT, P_right):
        x = X @ P.T
        err.append(x[..., :2] / x[..., 2:3] - project(P, N2))
    r = np.sqrt(np.sum(np.concatenate(err, axis=2) ** 2, axis=2)) * px_per_unit
    med = np.median(r, axis=1)
    best = int(np.argmin(med))
    return r[best] <= max(th.H_OUTLIER_FACTOR * med[best], th.H_OUTLIER_FLOOR_PX)


def estimate_collineation(
    M1: np.ndarray,
    M2: np.ndarray,
    P_right: np.ndarray,
    px_per_unit: float = 1.0,
    robust: bool = True,
    seed: int = 0,
) -> Collineation:
    """``H12`` with ``M2 ~ H12 M1`` by a normalised linear method.

    ``M1``, ``M2`` ``(k, 4)`` are the two reconstructions of the same ``k``
    points (third coordinate 1), ``P_right`` the right camera of the frame. In
    the rho-normalised frame (:func:`rho_normalisation`) the linear image-error
    system is solved both ways (:func:`symmetric_collineation`). Robustness to
    tracking mismatches: if a point's symmetric transfer residual exceeds
    ``H_SUSPECT_FACTOR`` times the median and ``H_OUTLIER_FLOOR_PX``
    (``px_per_unit`` converts), the inliers are taken from 5-point samples
    scored by their median residual (``H_OUTLIER_FACTOR``), and the fit
    repeated on them until they no longer change.
    """
    T = rho_normalisation(M1, M2)
    N1, N2 = M1 @ T.T, M2 @ T.T
    P_right_n = P_right @ np.linalg.inv(T)
    k = len(M1)
    inliers = np.ones(k, dtype=bool)
    H, s = symmetric_collineation(N1, N2, P_right_n)
    r = transfer_residuals(H, N1, N2, P_right_n) * px_per_unit
    if robust and k >= th.MIN_POINTS_ROBUST_COLLINEATION:
        limit = max(th.H_SUSPECT_FACTOR * float(np.median(r)), th.H_OUTLIER_FLOOR_PX)
        if np.any(r > limit):
            inliers = _lmeds_inliers(N1, N2, P_right_n, px_per_unit, seed)
            for _ in range(th.H_OUTLIER_ITERATIONS):
                if inliers.sum() < th.MIN_POINTS_COLLINEATION:
                    break
                H, s = symmetric_collineation(N1[inliers], N2[inliers], P_right_n)
                r = transfer_residuals(H, N1, N2, P_right_n) * px_per_unit
                limit = max(
                    th.H_OUTLIER_FACTOR * float(np.median(r[inliers])), th.H_OUTLIER_FLOOR_PX
                )
                new = r <= limit
                if np.array_equal(new, inliers) or new.sum() < th.MIN_POINTS_COLLINEATION:
                    break
                inliers = new
                H, s = symmetric_collineation(N1[inliers], N2[inliers], P_right_n)
    T_judge = rho_decorrelation(M1[inliers], M2[inliers]) @ np.linalg.inv(T)
    H_judge = T_judge @ H @ np.linalg.inv(T_judge)
    return Collineation(
        H,
        T,
        inliers,
        r,
        s,
        np.linalg.svd(H_judge - np.eye(4), compute_uv=False),
    )


# --------------------------------------------------------------------------- Jordan factorization


@dataclass(frozen=True)
class JordanVectors:
    """The vectors of a real Jordan factorization of a normalised ``H12`` (section 4.2)."""

    cos_theta: float  # (trace(H12) - 2) / 2, unclipped
    angle_deg: float
    u1: np.ndarray  # 4-vectors; (u1, u2) span the rotation plane's eigenspace
    u2: np.ndarray
    u3: np.ndarray  # right singular vector of H12 - I of the smallest singular value
    u4: np.ndarray  # ... of the second smallest
    singular_values: np.ndarray  # of H12 - I, descending
    rotation_system_singular_values: np.ndarray  # of the 8x8 system, relative, descending


def jordan_vectors(H: np.ndarray) -> JordanVectors:
    """Section 4.2: ``cos(theta) = (trace(H) - 2) / 2``, ``sin(theta) >= 0``; ``(u1, u2)``
    the null vector of ``[[H - cI, -sI], [sI, H - cI]]`` (its null space is
    two-dimensional, ``(u1, u2)`` and ``(u2, -u1)``: either is valid, docs/seed_notes.md);
    ``u3``, ``u4`` rows of ``V^T`` of ``H - I`` (docs/seed_notes.md)."""
    c = (np.trace(H) - 2.0) / 2.0
    c_clip = float(np.clip(c, -1.0, 1.0))
    s = float(np.sqrt(1.0 - c_clip**2))
    eye = np.eye(4)
    B = np.block([[H - c_clip * eye, -s * eye], [s * eye, H - c_clip * eye]])
    _, s8, Vt8 = np.linalg.svd(B)
    u12 = Vt8[-1]
    _, sv, Vt = np.linalg.svd(H - eye)
    return JordanVectors(
        float(c),
        float(np.degrees(np.arccos(c_clip))),
        u12[:4],
        u12[4:],
        Vt[3],
        Vt[2],
        sv,
        s8 / s8[0],
    )


# --------------------------------------------------------------------------- closed forms


@dataclass(frozen=True)
class ClosedForm:
    """``K K^T`` (``A``, with ``A33 = 1``) of one motion and the parameters it took."""

    A: np.ndarray
    tau: float
    sigma: float
    mu: float | None  # eq. (25) only
    degenerate: bool  # the exact 0/0 of an axis in a camera coordinate plane


def _m_n(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (25)'s ``m^j = u1^j u1^3 + u2^j u2^3`` and ``n^j = u1^j u2^3 - u1^3 u2^j``
    (``j = 1, 2, 3``; also the quantities of eq. (22))."""
    m = u1[:3] * u1[2] + u2[:3] * u2[2]
    n = u1[:3] * u2[2] - u1[2] * u2[:3]
    return m, n


def _g(b: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``g^j = b^3 m^j - b^j m^3`` (``j = 1, 2``), the factors of eq. (22)'s denominator."""
    return b[2] * m[:2] - b[:2] * m[2]


def _dual_conic(u1: np.ndarray, u2: np.ndarray, b: np.ndarray, tau: float, sigma: float):
    """Eq. (20) / (23): ``A = tau (u1 u1^T + u2 u2^T) + sigma b b^T`` (first three
    components; ``b = u3`` for a general motion, ``u3 + mu u4`` for a planar one)."""
    return tau * (np.outer(u1[:3], u1[:3]) + np.outer(u2[:3], u2[:3])) + sigma * np.outer(
        b[:3], b[:3]
    )


def eq22_dual_conic(u1: np.ndarray, u2: np.ndarray, u3: np.ndarray) -> ClosedForm:
    """Eq. (22) of seed 001 (general motion, zero skew), as printed:

    ``sigma = - prod_j (u1^j u2^3 - u1^3 u2^j) /
    prod_j (u3^3 (u1^j u1^3 + u2^j u2^3) - u3^j ((u1^3)^2 + (u2^3)^2))``, ``j = 1, 2``;
    ``tau = (1 - sigma (u3^3)^2) / ((u1^3)^2 + (u2^3)^2)``.

    Both products vanish when the rotation axis lies in the camera's x-z or y-z
    plane (the zero-skew constraint then says nothing): flagged ``degenerate``.
    """
    m, n = _m_n(u1, u2)
    g = _g(u3, m)
    num, den = n[0] * n[1], g[0] * g[1]
    scale_n = float(np.sum(n[:2] ** 2))
    scale_g = float(np.sum(g**2))
    degenerate = abs(num) <= th.DEGENERATE_RELATIVE * scale_n and abs(
        den
    ) <= th.DEGENERATE_RELATIVE * max(scale_g, np.finfo(float).tiny)
    sigma = -num / den if den != 0 else float("nan")
    tau = (1.0 - sigma * u3[2] ** 2) / m[2] if m[2] != 0 else float("nan")
    return ClosedForm(
        _dual_conic(u1, u2, u3, tau, sigma), float(tau), float(sigma), None, degenerate
    )


def eq25_dual_conic(
    u1: np.ndarray, u2: np.ndarray, u3: np.ndarray, u4: np.ndarray, k: float
) -> ClosedForm:
    """Eq. (25) of seed 001 (planar motion; zero skew and known aspect ratio ``k``).

    ``mu`` as printed:
    ``mu = -(k^2 n^1 g^1(u3) + n^2 g^2(u3)) / (k^2 n^1 g^1(u4) + n^2 g^2(u4))`` with
    ``g^j(u) = u^3 m^j - u^j m^3``. With ``b = u3 + mu u4`` the constraints (24)
    (third one corrected, docs/seed_notes.md: ``k^2 (A11 - A13^2) = A22 - A23^2``) give
    ``g(b) = t (n^2, -k^2 n^1)`` and ``sigma = 1 / (k t)^2``: this is the printed
    ``sigma`` with its misprint corrected, written with ``t`` the least-squares
    coefficient of ``g(b)`` on ``(n^2, -k^2 n^1)`` so that it is never 0/0 for a level
    camera (docs/seed_notes.md). ``tau = (1 - sigma (u3^3 + mu u4^3)^2) / m^3`` as printed.
    The printed form is :func:`eq25_sigma_printed` (a cross-check).
    """
    m, n = _m_n(u1, u2)
    w = np.array([n[1], -(k**2) * n[0]])
    num = -(k**2 * n[0] * _g(u3, m)[0] + n[1] * _g(u3, m)[1])
    den = k**2 * n[0] * _g(u4, m)[0] + n[1] * _g(u4, m)[1]
    scale = float(np.linalg.norm(w)) * float(np.linalg.norm(_g(u4, m)) + np.linalg.norm(_g(u3, m)))
    degenerate = float(w @ w) <= th.DEGENERATE_RELATIVE * float(np.sum(m[:2] ** 2) + m[2] ** 2)
    degenerate |= abs(den) <= th.DEGENERATE_RELATIVE * max(scale, np.finfo(float).tiny)
    mu = num / den if den != 0 else float("nan")
    b = u3 + mu * u4
    ww = float(w @ w)
    t = float(_g(b, m) @ w) / ww if ww > 0 else float("nan")
    sigma = 1.0 / (k * t) ** 2 if t != 0 else float("inf")
    tau = (1.0 - sigma * b[2] ** 2) / m[2] if m[2] != 0 else float("nan")
    return ClosedForm(
        _dual_conic(u1, u2, b, tau, sigma), float(tau), float(sigma), float(mu), degenerate
    )


def eq25_sigma_printed(
    u1: np.ndarray,
    u2: np.ndarray,
    u3: np.ndarray,
    u4: np.ndarray,
    k: float,
    corrected: bool = True,
) -> float:
    """Eq. (25)'s ``sigma`` in the paper's own form. As printed the first two terms of
    the denominator have ``m^1`` and ``m^2`` (with their ``u4`` partners) exchanged
    (docs/seed_notes.md: ~100 % error); ``corrected`` gives ``k m^3 (u3^1 (u4^3 m^2 - u4^2
    m^3) - u3^2 (u4^3 m^1 - u4^1 m^3) + u3^3 (u4^2 m^1 - u4^1 m^2)) = -k m^3 det(u3, u4,
    m)``, exact on planar motions: a cross-check of :func:`eq25_dual_conic`."""
    m, n = _m_n(u1, u2)
    num = (
        k**2 * m[2] * n[0] * u4[0]
        + m[2] * n[1] * u4[1]
        - u4[2] * (m[0] * n[0] * k**2 + m[1] * n[1])
    )
    i, j = (1, 0) if corrected else (0, 1)
    den = (
        k
        * m[2]
        * (
            u3[0] * (u4[2] * m[i] - u4[i] * m[2])
            - u3[1] * (u4[2] * m[j] - u4[j] * m[2])
            + u3[2] * (u4[1] * m[0] - u4[0] * m[1])
        )
    )
    return float((num / den) ** 2)


def intrinsics_from_dual_conic(A: np.ndarray) -> np.ndarray | None:
    """Step 5: ``K`` upper triangular with positive diagonal and ``K33 = 1`` such that
    ``K K^T = A / A33`` (a Cholesky factorization of the index-reversed matrix), or
    ``None`` when ``A`` is not positive definite."""
    if not np.all(np.isfinite(A)) or A[2, 2] <= 0:
        return None
    A = (A + A.T) / (2.0 * A[2, 2])
    J = np.eye(3)[::-1]
    try:
        L = np.linalg.cholesky(J @ A @ J)
    except np.linalg.LinAlgError:
        return None
    K = J @ L @ J
    return K / K[2, 2]
