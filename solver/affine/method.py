"""Seed 000 (Horaud, Christy, Mohr): an uncalibrated affine camera on a robot hand.

From tracked image points and known robot motions to the affine intrinsics,
the hand-eye rotation and a Euclidean reconstruction, all linear:

1. affine shape and motion by factorization (section 5.1, eq. (21));
2. the Euclidean upgrade ``Y1`` from eq. (9) (the ``6(n-1) x 9`` homogeneous
   system, eq. (22)) and eq. (10) (the ``2(n-1) x 4`` system for ``(mu, x1)``);
3. ``P_j = Y1^-1 S_j`` (eq. (11)), ``M = M1 Y1`` (eq. (7)) and the
   decomposition ``N = A R_2x3`` (eq. (5); an LQ, see SEED_NOTES.md).

Frames: ``T_base_tcp`` of view *i* is ``T_i``; the motion ``B_1i = T_i^-1 T_1``
maps TCP-frame coordinates of view 1 to those of view *i*. The camera model in
the TCP frame is ``p = N x_tcp + n`` with ``N = A R_2x3``, so the rows of
``R_camera_tcp`` are ``r1, r2, r1 x r2``. Image ``v`` points down.

Pure functions of arrays; :func:`solve_affine` wraps them for parsed
observations and returns a ``motioncal.result/1`` document.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from solver import thresholds as th
from solver.observations import Observations, complete_tracks, motion_tcp1_to_tcpi
from solver.result import make_result

Eq10Form = Literal["substituted", "paper"]


# --------------------------------------------------------------------------- step 1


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


def _perspective_effects(diag: dict[str, Any], s: np.ndarray, n_views: int, k: int) -> bool:
    """Warning ``perspective_effects``: the affine residual is well above the
    factorization's noise floor. Two measures, either one decides:

    - the Euclidean affine model (known motions, eq. (8)) against the free
      rank-3 factorization: pixel noise alone gives 1.07-1.09, a 1500 px
      pinhole camera on seed 000's scene 3-50 (simulation, 0-2 px);
    - the rank-3 against the rank-6 per-entry residual of the factorization.
    """
    ratio_tail = perspective_residual_ratio(s, n_views, k)
    affine_rms = diag["affine_rms_px"]
    ratio_model = diag["euclidean_rms_px"] / affine_rms if affine_rms > 0 else 1.0
    diag["perspective_residual_ratio"] = ratio_tail
    diag["euclidean_to_affine_rms_ratio"] = ratio_model
    if max(affine_rms, diag["euclidean_rms_px"]) <= th.EXACT_RESIDUAL_PX:
        return False
    return ratio_model > th.PERSPECTIVE_RESIDUAL_RATIO or (
        ratio_tail is not None and ratio_tail > th.PERSPECTIVE_RESIDUAL_RATIO
    )


# --------------------------------------------------------------------------- step 2


def eq9_system(N: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The stacked ``6(n-1) x 9`` matrix of eq. (9) (the paper's eq. (22) system).

    ``N_1 X_1 R_i = N_i X_1`` vectorised column-major:
    ``(R_i^T kron N_1 - I_3 kron N_i) vec(X_1) = 0`` (SEED_NOTES.md).
    ``N`` is ``(n, 2, 3)``, ``R`` the motions' rotations ``(n, 3, 3)`` with
    ``R[0] = I``.
    """
    # kron(R^T, N1)[2a+b, 3c+d] = R[c, a] N1[b, d];  kron(I, Ni)[2a+b, 3c+d] = I[a, c] Ni[b, d]
    m = len(N) - 1
    first = np.einsum("ica,bd->iabcd", R[1:], N[0])
    second = np.einsum("ac,ibd->iabcd", np.eye(3), N[1:])
    return (first - second).reshape(6 * m, 9)


def solve_eq9(N: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``X_1`` up to scale (unit Frobenius norm) from eq. (9) by SVD; and the
    system's singular values (descending)."""
    A = eq9_system(N, R)
    # the thin SVD has the same s and Vt when A has 9 rows or more, and is ~40x faster
    # (a full U is 6(n-1) x 6(n-1); multithreaded OpenBLAS takes ~9 ms for it at 20 views)
    _, s, Vt = np.linalg.svd(A, full_matrices=A.shape[0] < A.shape[1])
    return Vt[-1].reshape(3, 3, order="F"), s


def eq10_system(
    N: np.ndarray,
    n: np.ndarray,
    X1_unit: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    form: Eq10Form = "substituted",
) -> tuple[np.ndarray, np.ndarray]:
    """The ``2(n-1) x 4`` system of eq. (10) and its right-hand side.

    ``form="paper"``: eq. (10) as printed,
    ``mu N_1 X t_i + (N_1 - N_i) x_1 = n_i - n_1``, unknowns ``(mu, x_1)``.

    ``form="substituted"`` (SEED_NOTES.md): with eq. (9) substituted,
    ``N_i x_1 = N_i X_1 c = N_1 X_1 R_i c`` where ``x_1 = X_1 c``, so
    ``mu N_1 X (t_i + (I - R_i) c) = n_i - n_1``, unknowns ``(mu, mu c)``:
    only ``N_1``, ``X_1`` and the known motions appear, which is what keeps the
    sign of ``mu`` right on a perspective camera.
    """
    NX = N[0] @ X1_unit
    first = (t[1:] @ NX.T)[:, :, None]  # N_1 X t_i, (m, 2, 1)
    if form == "paper":
        second = N[0][None] - N[1:]
    else:
        second = NX[None] - np.einsum("ab,ibc->iac", NX, R[1:])
    B = np.concatenate([first, second], axis=2).reshape(-1, 4)
    return B, (n[1:] - n[0]).reshape(-1)


def solve_eq10(
    N: np.ndarray,
    n: np.ndarray,
    X1_unit: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    form: Eq10Form = "substituted",
) -> tuple[float, np.ndarray, np.ndarray]:
    """``(mu, x_1)`` of eq. (10) by least squares; and the singular values of the
    system with its columns scaled to unit norm (for its condition number)."""
    B, b = eq10_system(N, n, X1_unit, R, t, form)
    col = np.linalg.norm(B, axis=0)
    col[col == 0] = 1.0
    sol_scaled, *_ = np.linalg.lstsq(B / col, b, rcond=None)
    sol = sol_scaled / col
    s = np.linalg.svd(B / col, compute_uv=False)
    mu = float(sol[0])
    # substituted form: sol[1:] = mu c, and x_1 = X_1 c = mu X1_unit c
    x1 = sol[1:] if form == "paper" else X1_unit @ sol[1:]
    return mu, x1, s


# --------------------------------------------------------------------------- step 3


def lq_decomposition(N: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``N = A R_2x3`` with ``A`` lower triangular, positive diagonal (eq. (5)).

    Seed 000 calls it a QR decomposition; it is an LQ, done as a QR of ``N^T``
    (SEED_NOTES.md). Signs are fixed by flipping whole rows of ``R_2x3``.
    Returns ``A`` (2x2) and the rotation ``[r1; r2; r1 x r2]`` (3x3).
    """
    Q, Rt = np.linalg.qr(N.T)
    A, R23 = Rt.T, Q.T
    signs = np.sign(np.diag(A))
    signs[signs == 0] = 1.0
    A = A * signs  # flips columns of A ...
    R23 = R23 * signs[:, None]  # ... and the matching rows of R
    return A, np.vstack([R23, np.cross(R23[0], R23[1])])


# --------------------------------------------------------------------------- motions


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
    orthogonal to its axis; and the stronger scale test of SEED_NOTES.md (all
    motions rotations about axes through one point)."""
    rotvecs = Rotation.from_matrix(R[1:]).as_rotvec()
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


# --------------------------------------------------------------------------- the method


@dataclass
class AffineSolution:
    """Everything the affine method computed; ``verdict`` says what can be trusted."""

    verdict: str
    warnings: list[str] = field(default_factory=list)
    diagnostics: dict[str, Any] = field(default_factory=dict)
    A: np.ndarray | None = None  # 2x2 lower triangular, N = A R_2x3
    R_camera_tcp: np.ndarray | None = None
    n: np.ndarray | None = None  # image of the TCP-1 origin
    points_tcp1: np.ndarray | None = None  # (k_inliers, 3)
    inliers: np.ndarray | None = None  # (k,) bool over the complete tracks


def solve_affine_arrays(
    uv: np.ndarray, T_base_tcp: np.ndarray, eq10: Eq10Form = "substituted"
) -> AffineSolution:
    """Seed 000's method on complete tracks ``uv (n, k, 2)`` and poses ``(n, 4, 4)``."""
    n_views, k = uv.shape[:2]
    diag: dict[str, Any] = {"views": n_views, "complete_tracks": k, "eq10_form": eq10}
    if n_views < th.MIN_VIEWS_AFFINE:
        return AffineSolution("insufficient_views", diagnostics=diag)
    if k < th.MIN_COMPLETE_TRACKS_AFFINE:
        return AffineSolution("insufficient_points", diagnostics=diag)

    # The known motions B_1i = T_i^-1 T_1, and what they alone imply (section 4).
    B = motion_tcp1_to_tcpi(T_base_tcp)
    R, t = B[:, :3, :3], B[:, :3, 3]
    motions = analyse_motions(R, t)
    diag["motions"] = {
        "rotation_angles_deg": motions.angles_deg.tolist(),
        "max_axis_angle_deg": motions.max_axis_angle_deg,
        "max_screw_fraction": motions.screw_fraction,
        "fixed_point_residual": motions.fixed_point_residual,
    }
    if motions.max_axis_angle_deg < th.MIN_AXIS_ANGLE_DEG:
        return AffineSolution("degenerate_motion", diagnostics=diag)

    # Step 1: affine shape and motion, mismatches excluded (eq. (21)).
    fact, inliers, track_rms = robust_factorization(uv)
    k_in = int(inliers.sum())
    s = fact.singular_values
    diag["factorization_singular_values"] = s[: min(len(s), 8)].tolist()
    diag["planar_ratio"] = float(s[2] / s[1]) if s[1] > 0 else 0.0
    diag["affine_rms_px"] = fact.residual_rms_px
    diag["inlier_tracks"] = k_in
    warnings: list[str] = []
    if k_in < th.MIN_COMPLETE_TRACKS_AFFINE:
        return AffineSolution("insufficient_points", diagnostics=diag, inliers=inliers)
    if diag["planar_ratio"] < th.PLANAR_SINGULAR_RATIO:
        return AffineSolution("planar_scene", diagnostics=diag, inliers=inliers)

    # Step 2a: eq. (9), X1 up to scale.
    X1_unit, s9 = solve_eq9(fact.N, R)
    diag["eq9_singular_values"] = s9.tolist()
    diag["eq9_nullspace_gap"] = float(s9[-1] / s9[-2]) if s9[-2] > 0 else 1.0
    diag["eq9_second_smallest_relative"] = float(s9[-2] / s9[0]) if s9[0] > 0 else 0.0
    if diag["eq9_second_smallest_relative"] < th.EQ9_SECOND_SMALLEST_MIN:
        return AffineSolution("degenerate_motion", warnings, diag, inliers=inliers)
    if diag["eq9_second_smallest_relative"] < th.EQ9_WEAK_MOTION_WARNING:
        warnings.append("weak_motion_conditioning")

    # Step 2b: eq. (10), (mu, x1).
    mu, x1, s10 = solve_eq10(fact.N, fact.n, X1_unit, R, t, eq10)
    cond = float(s10[0] / s10[-1]) if s10[-1] > 0 else float("inf")
    diag["eq10_singular_values"] = s10.tolist()
    diag["eq10_condition"] = cond
    diag["mu"] = mu
    if eq10 == "paper":
        # Cross-check (SEED_NOTES.md): on a perspective camera the printed form's mu can
        # change sign, which rolls the result by 180 degrees about the optical axis.
        mu_substituted = solve_eq10(fact.N, fact.n, X1_unit, R, t, "substituted")[0]
        diag["mu_substituted"] = mu_substituted
        if np.sign(mu_substituted) != np.sign(mu):
            warnings.append("eq10_paper_form_flipped")
    if motions.fixed_point_residual < th.SCALE_FIXED_POINT_TOL or cond > th.SCALE_CONDITION_MAX:
        return AffineSolution("scale_unobservable", warnings, diag, inliers=inliers)

    # Step 3: Y1, the Euclidean points (eq. (11)), M = M1 Y1 (eq. (7)), N = A R (eq. (5)).
    X1 = mu * X1_unit
    points = np.linalg.solve(X1, (fact.S - x1).T).T
    N_cam = fact.N[0] @ X1
    n_cam = fact.N[0] @ x1 + fact.n[0]
    s_cam = np.linalg.svd(N_cam, compute_uv=False)
    diag["camera_singular_ratio"] = float(s_cam[1] / s_cam[0]) if s_cam[0] > 0 else 0.0
    if diag["camera_singular_ratio"] < th.CAMERA_RANK_MIN:
        return AffineSolution("degenerate_camera", warnings, diag, inliers=inliers)
    A, R_camera_tcp = lq_decomposition(N_cam)

    # The Euclidean model's reprojection: p_ji = N (R_i P_j + t_i) + n.
    x_tcpi = np.einsum("iab,kb->ika", R, points) + t[:, None, :]
    reproj = x_tcpi @ N_cam.T + n_cam - uv[:, inliers]
    diag["euclidean_rms_px"] = float(np.sqrt(np.mean(reproj**2)))
    if _perspective_effects(diag, s, n_views, k_in):
        warnings.append("perspective_effects")
    diag["track_residual_px"] = track_rms
    return AffineSolution("ok", warnings, diag, A, R_camera_tcp, n_cam, points, inliers)


def describe_intrinsics(A: np.ndarray, n: np.ndarray) -> dict[str, Any]:
    """Seed 000's reporting (section 6): ``N = k A' R`` with
    ``A' = [[a/c, 0], [b/c, 1]]``, and the camera class of section 5.3."""
    a, b, c = A[0, 0], A[1, 0], A[1, 1]
    skew = float(b / c)
    return {
        "model": "affine",
        "A": [[float(a / c), 0.0], [skew, 1.0]],
        "k": float(c),
        "aspect_ratio": float(c / a),
        "skew": skew,
        "projection": (
            "weak_perspective" if abs(skew) < th.WEAK_PERSPECTIVE_MAX_SKEW else "paraperspective"
        ),
        "A_px_per_m": A.tolist(),
        "n_px": n.tolist(),
    }


def solve_affine(obs: Observations, eq10: Eq10Form = "substituted") -> dict[str, Any]:
    """Seed 000's method on parsed observations; a ``motioncal.result/1`` document.

    Uses the complete tracks (reporting how many were dropped); the points are
    given in the TCP frame of the first view, in metres. ``aspect_ratio`` is
    ``fy/fx = c/a`` (the priors' convention); the paper's ``A'`` has ``a/c``.
    """
    ids, uv = complete_tracks(obs.views)
    all_ids = obs.track_ids
    T = obs.T_base_tcp_all()
    sol = solve_affine_arrays(uv, T, eq10)
    diag = sol.diagnostics
    diag["tracks"] = len(all_ids)
    diag["dropped_incomplete"] = len(all_ids) - len(ids)
    excluded = []
    if sol.inliers is not None:
        resid = diag.pop("track_residual_px", None)
        for j in np.flatnonzero(~sol.inliers):
            excluded.append(
                {
                    "track": ids[j],
                    "reason": "residual",
                    "residual_px": None if resid is None else float(resid[j]),
                }
            )
    diag.pop("track_residual_px", None)
    diag["excluded_tracks"] = excluded
    if sol.verdict != "ok":
        return make_result("affine", sol.verdict, sol.warnings, diag)
    assert sol.A is not None and sol.R_camera_tcp is not None and sol.points_tcp1 is not None
    assert sol.n is not None and sol.inliers is not None
    inlier_ids = [ids[j] for j in np.flatnonzero(sol.inliers)]
    return make_result(
        "affine",
        "ok",
        sol.warnings,
        diag,
        intrinsics=describe_intrinsics(sol.A, sol.n),
        hand_eye={"R_camera_tcp": sol.R_camera_tcp.tolist()},
        points_tcp={tid: p.tolist() for tid, p in zip(inlier_ids, sol.points_tcp1, strict=True)},
    )
