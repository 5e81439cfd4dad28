"""Seed 000's method and its verdict: the steps of :mod:`solver.affine` in the paper's order.

1. affine shape and motion by factorization (section 5.1, eq. (21),
   :mod:`solver.affine.factorization`);
2. the Euclidean upgrade ``Y1`` from eq. (9) (:mod:`solver.affine.eq9`) and
   eq. (10) (:mod:`solver.affine.eq10`);
3. ``P_j = Y1^-1 S_j`` (eq. (11)), ``M = M1 Y1`` (eq. (7)) and the
   decomposition ``N = A R_2x3`` (eq. (5), :mod:`solver.affine.lq`).

Each step refuses with the verdict its diagnostic implies (the thresholds of
:mod:`solver.affine.thresholds`). Frames: ``T_base_tcp`` of view *i* is
``T_i``; the motion ``B_1i = T_i^-1 T_1`` maps TCP-frame coordinates of view 1
to those of view *i*; the camera model in the TCP frame is ``p = N x_tcp + n``.
:func:`solve_affine` wraps :func:`solve_affine_arrays` for parsed observations
and returns a ``motioncal.result/1`` document.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from solver.affine import thresholds as th
from solver.affine.eq9 import solve_eq9
from solver.affine.eq10 import Eq10Form, solve_eq10
from solver.affine.factorization import (
    AffineFactorization,
    perspective_residual_ratio,
    robust_factorization,
)
from solver.affine.lq import lq_decomposition
from solver.affine.motions import MotionAnalysis, analyse_motions
from solver.documents.observations import Observations, complete_tracks
from solver.documents.result import make_result
from solver.poses import motion_tcp1_to_tcpi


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


def known_motions(
    T_base_tcp: np.ndarray, diag: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, MotionAnalysis]:
    """The known motions ``B_1i = T_i^-1 T_1`` (rotations, translations), and what
    they alone imply (section 4), recorded in ``diag``."""
    B = motion_tcp1_to_tcpi(T_base_tcp)
    R, t = B[:, :3, :3], B[:, :3, 3]
    motions = analyse_motions(R, t)
    diag["motions"] = {
        "rotation_angles_deg": motions.angles_deg.tolist(),
        "max_axis_angle_deg": motions.max_axis_angle_deg,
        "max_screw_fraction": motions.screw_fraction,
        "fixed_point_residual": motions.fixed_point_residual,
    }
    return R, t, motions


def factorize(
    uv: np.ndarray, diag: dict[str, Any]
) -> tuple[AffineFactorization, np.ndarray, np.ndarray, str | None]:
    """Step 1: affine shape and motion, mismatches excluded (eq. (21)); the fit,
    the inlier mask, every track's residual, and the refusal (too few inliers,
    a planar scene) or ``None``."""
    fact, inliers, track_rms = robust_factorization(uv)
    k_in = int(inliers.sum())
    s = fact.singular_values
    diag["factorization_singular_values"] = s[: min(len(s), 8)].tolist()
    diag["planar_ratio"] = float(s[2] / s[1]) if s[1] > 0 else 0.0
    diag["affine_rms_px"] = fact.residual_rms_px
    diag["inlier_tracks"] = k_in
    if k_in < th.MIN_COMPLETE_TRACKS_AFFINE:
        return fact, inliers, track_rms, "insufficient_points"
    if diag["planar_ratio"] < th.PLANAR_SINGULAR_RATIO:
        return fact, inliers, track_rms, "planar_scene"
    return fact, inliers, track_rms, None


def eq9_step(
    fact: AffineFactorization, R: np.ndarray, diag: dict[str, Any], warnings: list[str]
) -> tuple[np.ndarray, str | None]:
    """Step 2a: eq. (9), ``X1`` up to scale; and the refusal when its null space
    is not one-dimensional (``degenerate_motion``) or ``None``."""
    X1_unit, s9 = solve_eq9(fact.N, R)
    diag["eq9_singular_values"] = s9.tolist()
    diag["eq9_nullspace_gap"] = float(s9[-1] / s9[-2]) if s9[-2] > 0 else 1.0
    diag["eq9_second_smallest_relative"] = float(s9[-2] / s9[0]) if s9[0] > 0 else 0.0
    if diag["eq9_second_smallest_relative"] < th.EQ9_SECOND_SMALLEST_MIN:
        return X1_unit, "degenerate_motion"
    if diag["eq9_second_smallest_relative"] < th.EQ9_WEAK_MOTION_WARNING:
        warnings.append("weak_motion_conditioning")
    return X1_unit, None


def eq10_step(
    fact: AffineFactorization,
    X1_unit: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    eq10: Eq10Form,
    diag: dict[str, Any],
    warnings: list[str],
) -> tuple[float, np.ndarray, float]:
    """Step 2b: eq. (10), ``(mu, x1)`` and the system's condition number; with the
    printed form, the substituted one's sign of ``mu`` as a cross-check."""
    mu, x1, s10 = solve_eq10(fact.N, fact.n, X1_unit, R, t, eq10)
    cond = float(s10[0] / s10[-1]) if s10[-1] > 0 else float("inf")
    diag["eq10_singular_values"] = s10.tolist()
    diag["eq10_condition"] = cond
    diag["mu"] = mu
    if eq10 == "paper":
        # Cross-check (docs/seed_notes.md): on a perspective camera the printed form's mu can
        # change sign, which rolls the result by 180 degrees about the optical axis.
        mu_substituted = solve_eq10(fact.N, fact.n, X1_unit, R, t, "substituted")[0]
        diag["mu_substituted"] = mu_substituted
        if np.sign(mu_substituted) != np.sign(mu):
            warnings.append("eq10_paper_form_flipped")
    return mu, x1, cond


def euclidean_camera(
    fact: AffineFactorization, X1: np.ndarray, x1: np.ndarray, diag: dict[str, Any]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Step 3: ``Y1``, the Euclidean points (eq. (11)) and the camera ``M = M1 Y1``
    (eq. (7)): ``(points, N, n)``, and whether ``N`` has rank 2."""
    points = np.linalg.solve(X1, (fact.S - x1).T).T
    N_cam = fact.N[0] @ X1
    n_cam = fact.N[0] @ x1 + fact.n[0]
    s_cam = np.linalg.svd(N_cam, compute_uv=False)
    diag["camera_singular_ratio"] = float(s_cam[1] / s_cam[0]) if s_cam[0] > 0 else 0.0
    return points, N_cam, n_cam, diag["camera_singular_ratio"] >= th.CAMERA_RANK_MIN


def euclidean_rms(
    points: np.ndarray,
    N_cam: np.ndarray,
    n_cam: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    uv_inliers: np.ndarray,
) -> float:
    """RMS (px) of the Euclidean model's reprojection ``p_ji = N (R_i P_j + t_i) + n``,
    computed as ``(N R_i) P_j + (N t_i + n)``: one product for every view's points."""
    n_views = len(R)
    NR = (N_cam @ R).reshape(2 * n_views, 3)  # the rows of every view's N R_i
    offset = (t @ N_cam.T + n_cam).reshape(2 * n_views, 1)  # N t_i + n
    reproj = NR @ points.T + offset - uv_inliers.transpose(0, 2, 1).reshape(2 * n_views, -1)
    return float(np.sqrt(np.mean(reproj**2)))


def solve_affine_arrays(
    uv: np.ndarray, T_base_tcp: np.ndarray, eq10: Eq10Form = "substituted"
) -> AffineSolution:
    """Seed 000's method on complete tracks ``uv (n, k, 2)`` and poses ``(n, 4, 4)``:
    the steps in the paper's order, each refusal with the verdict it implies."""
    n_views, k = uv.shape[:2]
    diag: dict[str, Any] = {"views": n_views, "complete_tracks": k, "eq10_form": eq10}
    if n_views < th.MIN_VIEWS_AFFINE:
        return AffineSolution("insufficient_views", diagnostics=diag)
    if k < th.MIN_COMPLETE_TRACKS_AFFINE:
        return AffineSolution("insufficient_points", diagnostics=diag)
    R, t, motions = known_motions(T_base_tcp, diag)
    if motions.max_axis_angle_deg < th.MIN_AXIS_ANGLE_DEG:
        return AffineSolution("degenerate_motion", diagnostics=diag)
    fact, inliers, track_rms, refusal = factorize(uv, diag)
    if refusal is not None:
        return AffineSolution(refusal, diagnostics=diag, inliers=inliers)
    warnings: list[str] = []
    X1_unit, refusal = eq9_step(fact, R, diag, warnings)
    if refusal is not None:
        return AffineSolution(refusal, warnings, diag, inliers=inliers)
    mu, x1, cond = eq10_step(fact, X1_unit, R, t, eq10, diag, warnings)
    if motions.fixed_point_residual < th.SCALE_FIXED_POINT_TOL or cond > th.SCALE_CONDITION_MAX:
        return AffineSolution("scale_unobservable", warnings, diag, inliers=inliers)
    points, N_cam, n_cam, rank2 = euclidean_camera(fact, mu * X1_unit, x1, diag)
    if not rank2:
        return AffineSolution("degenerate_camera", warnings, diag, inliers=inliers)
    A, R_camera_tcp = lq_decomposition(N_cam)  # eq. (5)
    k_in = diag["inlier_tracks"]
    uv_inliers = uv if k_in == k else uv[:, inliers]
    diag["euclidean_rms_px"] = euclidean_rms(points, N_cam, n_cam, R, t, uv_inliers)
    if _perspective_effects(diag, fact.singular_values, n_views, k_in):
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
    n_tracks = len(set().union(*(v.points for v in obs.views)))  # obs.track_ids, unsorted
    T = obs.T_base_tcp_all()
    sol = solve_affine_arrays(uv, T, eq10)
    diag = sol.diagnostics
    diag["tracks"] = n_tracks
    diag["dropped_incomplete"] = n_tracks - len(ids)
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
        poses = [v.tcp_pose for v in obs.views]
        return make_result("affine", sol.verdict, sol.warnings, diag, tcp_poses=poses)
    assert sol.A is not None and sol.R_camera_tcp is not None and sol.points_tcp1 is not None
    assert sol.n is not None and sol.inliers is not None
    inlier_ids = [ids[j] for j in np.flatnonzero(sol.inliers)]
    points = sol.points_tcp1.tolist()  # one conversion, not one per point
    return make_result(
        "affine",
        "ok",
        sol.warnings,
        diag,
        intrinsics=describe_intrinsics(sol.A, sol.n),
        hand_eye={"R_camera_tcp": sol.R_camera_tcp.tolist()},
        points_tcp=dict(zip(inlier_ids, points, strict=True)),
    )
