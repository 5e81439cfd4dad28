"""Seed 001 (Csurka, Demirdjian, Ruf, Horaud): self-calibration of a stereo rig from its motions.

The intrinsics of both cameras of a rigid stereo pair, with no target and no
robot poses, from one or more rigid motions of the rig, in closed form:

1. ``F`` from all left/right matches of all views, robust to mismatches, or a
   given ``F`` (:mod:`solver.stereo.epipolar`);
2. per view a projective reconstruction in the canonical frame
   ``P = [I|0]``, ``P' = [[e']x F | e']`` in Hartley-normalised coordinates;
3. per pair of views (consecutive ones, seed 001's ``H_i,i+1``, or every
   pair, the default) the collineation ``H12`` and its normalisation
   (section 3; :mod:`solver.stereo.collineation`);
4. the motion type from the singular values of ``H12 - I`` (section 4.2):
   general -> eq. (22), four-parameter camera (zero skew); planar -> eq. (25),
   three-parameter camera with the aspect ratio of the ``priors``. Eq. (25)
   also solves general motions exactly (``formula="eq25"``);
5. ``K`` by Cholesky of ``K K^T`` (upper triangular, ``K33 = 1``), mapped back
   to pixels (``K = T^-1 K_n``); the right camera the same way with the roles
   of the two cameras exchanged (``F -> F^T``);
6. invalid motions rejected with their reasons (``tau <= 0``, ``sigma <= 0``,
   ``K K^T`` not positive definite, a small rotation, an axis in a camera
   coordinate plane, an ill-conditioned ``H12``: section 7) and the valid ones
   combined by the median of each parameter.

Frames: each camera's ``K`` in OpenCV's convention (pixels, origin at the
centre of the top-left pixel, ``v`` down). Motions are between views ``i`` and
``j`` of the observations, ``H12`` mapping view ``i``'s reconstruction to
view ``j``'s. ``x_right^T F x_left = 0``.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from solver.documents.observations import ObservationError, Observations
from solver.documents.result import make_result
from solver.stereo import thresholds as th
from solver.stereo.epipolar import (
    CanonicalFrame,
    canonical_frame,
    hartley_normalisation,
    rank2,
    robust_fundamental,
    sampson_distance,
)
from solver.stereo.motion import (
    PARAMETERS,
    MotionEstimate,
    MotionGeometry,
    closed_form_estimate,
    describe_K,
    motion_geometry,
    motion_type,
)

Formula = Literal["auto", "eq22", "eq25"]
PairChoice = Literal["consecutive", "all"]
FORMULAS = ("auto", "eq22", "eq25")
PAIRS = ("consecutive", "all")
CAMERAS = ("left", "right")


METHOD_NAMES = {"eq22": "stereo-general", "eq25": "stereo-planar"}


@dataclass(frozen=True)
class StereoMatches:
    """The stereo pairs of every view, flattened: ``view[m]``, ``track[m]``, pixels."""

    view: np.ndarray  # (m,) int
    track: list[str]
    x_left: np.ndarray  # (m, 2)
    x_right: np.ndarray  # (m, 2)


def stereo_matches(obs: Observations) -> StereoMatches:
    """Every (view, track) seen by both cameras."""
    view, track, xl, xr = [], [], [], []
    for i, v in enumerate(obs.views):
        for tid, uv_r in (v.points_right or {}).items():
            view.append(i)
            track.append(tid)
            xl.append(v.points[tid])
            xr.append(uv_r)
    return StereoMatches(
        np.asarray(view, dtype=int),
        track,
        np.asarray(xl, float).reshape(-1, 2),
        np.asarray(xr, float).reshape(-1, 2),
    )


def view_pairs(n_views: int, pairs: str) -> list[tuple[int, int]]:
    """Consecutive views ``(i, i+1)`` (seed 001's ``H_i,i+1``) or every pair ``i < j``."""
    if pairs == "consecutive":
        return [(i, i + 1) for i in range(n_views - 1)]
    return [(i, j) for i in range(n_views) for j in range(i + 1, n_views)]


def _given_F(F: Any, warnings: list[str]) -> np.ndarray:
    """A user's ``F``, checked: 3x3, finite, rank 2 (projected to rank 2 if nearly so)."""
    what = "F: expected a non-zero 3x3 matrix of finite numbers"
    try:
        F = np.asarray(F, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what}, got {F!r}") from None
    if F.shape != (3, 3) or not np.all(np.isfinite(F)) or not np.any(F):
        raise ValueError(f"{what}, got {F.tolist()!r}")
    s = np.linalg.svd(F, compute_uv=False)
    if s[1] <= 1e-12 * s[0]:
        raise ValueError("F: rank below 2, not a fundamental matrix")
    if s[2] > 1e-9 * s[0]:
        warnings.append("given_F_rank_corrected")
        F = rank2(F)
    return F / np.linalg.norm(F)


# --------------------------------------------------------------------------- the method


def combine(estimates: list[MotionEstimate]) -> dict[str, Any] | None:
    """Step 6: the median of each parameter over the valid motions, and its spread."""
    valid = [e.parameters() for e in estimates if e.valid]
    if not valid:
        return None
    med = {p: float(np.median([v[p] for v in valid])) for p in PARAMETERS}
    K = np.array(
        [[med["alpha"], 0.0, med["u0"]], [0.0, med["k"] * med["alpha"], med["v0"]], [0.0, 0.0, 1.0]]
    )
    out = describe_K(K)
    out["motions_used"] = len(valid)
    out["spread"] = {
        p: float(1.4826 * np.median([abs(v[p] - med[p]) for v in valid])) for p in PARAMETERS
    }
    return out


def _check_options(obs: Observations, formula: str, pairs: str, options: dict[str, Any]) -> None:
    """The options and the rig, checked; an error that names the option otherwise."""
    if options:
        raise ValueError(f"unknown option(s) for the stereo method: {sorted(options)}")
    if formula not in FORMULAS:
        raise ValueError(f"formula: expected one of {list(FORMULAS)}, got {formula!r}")
    if pairs not in PAIRS:
        raise ValueError(f"pairs: expected one of {list(PAIRS)}, got {pairs!r}")
    if obs.rig != "stereo":
        raise ObservationError("rig", f"the stereo method needs a stereo rig, got {obs.rig!r}")


def epipolar_geometry(
    sm: StereoMatches, F: Any, seed: int, diag: dict[str, Any], warnings: list[str]
) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """Step 1: ``F`` (given, or estimated robustly) and the inlier matches;
    ``(F, inliers, None)`` or ``(None, None, refusal)``."""
    if F is not None:
        F_px = _given_F(F, warnings)
        r = sampson_distance(F_px, sm.x_left, sm.x_right)
        sigma = 1.4826 * float(np.median(np.abs(r))) if len(r) else 0.0
        inliers = np.abs(r) <= max(th.F_INLIER_SIGMAS * sigma, th.F_INLIER_FLOOR_PX)
        diag["F"] = {"source": "given", "robust_sigma_px": sigma}
    else:
        if len(sm.track) < th.MIN_MATCHES_F:
            return None, None, "insufficient_points"
        est = robust_fundamental(sm.x_left, sm.x_right, seed=seed)
        F_px, r, inliers = est.F, est.residuals_px, est.inliers
        second = float(est.system_singular_values[-2])
        diag["F"] = {
            "source": "estimated",
            "robust_sigma_px": est.robust_sigma_px,
            "samples": est.samples,
            "system_second_smallest_relative": second,
        }
        if second < th.PLANAR_MATCHES_RATIO:
            return None, None, "planar_scene"
    diag["F"]["matrix"] = F_px
    diag["F"]["inliers"] = int(inliers.sum())
    diag["F"]["rms_sampson_px"] = (
        float(np.sqrt(np.mean(r[inliers] ** 2))) if inliers.any() else None
    )
    diag["mismatched_pairs"] = [
        {"view": int(sm.view[m]), "track": sm.track[m], "sampson_px": float(r[m])}
        for m in np.flatnonzero(~inliers)
    ]
    if diag["mismatched_pairs"]:
        warnings.append("mismatched_pairs_excluded")
    if inliers.sum() < th.MIN_POINTS_COLLINEATION:
        return None, None, "insufficient_points"
    return F_px, inliers, None


def projective_reconstructions(
    sm: StereoMatches, F_px: np.ndarray, inliers: np.ndarray, n_views: int
) -> tuple[dict[str, CanonicalFrame], dict[str, float], dict[str, list[dict[str, np.ndarray]]]]:
    """Step 2: the canonical frames (left, and right with the roles exchanged), their
    pixels per normalised unit, and every view's reconstruction by track, per camera."""
    Tl = hartley_normalisation(sm.x_left[inliers])
    Tr = hartley_normalisation(sm.x_right[inliers])
    frames = {"left": canonical_frame(F_px, Tl, Tr)}
    frames["right"] = frames["left"].swapped()
    px_per_unit = {"left": 1.0 / Tl[0, 0], "right": 1.0 / Tr[0, 0]}
    recon: dict[str, list[dict[str, np.ndarray]]] = {c: [] for c in CAMERAS}
    for i in range(n_views):
        sel = np.flatnonzero((sm.view == i) & inliers)
        tracks = [sm.track[m] for m in sel]
        for cam, (a, b) in (("left", (sm.x_left, sm.x_right)), ("right", (sm.x_right, sm.x_left))):
            M = frames[cam].reconstruct(a[sel], b[sel]) if len(sel) else np.zeros((0, 4))
            recon[cam].append(dict(zip(tracks, M, strict=True)))
    return frames, px_per_unit, recon


PairMotion = tuple[tuple[int, int], list[str], dict[str, MotionGeometry]]
"""A pair of views ``(i, j)``, the tracks they share, each camera's motion geometry."""


def pair_motions(
    recon: dict[str, list[dict[str, np.ndarray]]],
    frames: dict[str, CanonicalFrame],
    px_per_unit: dict[str, float],
    n_views: int,
    pairs: str,
) -> list[PairMotion]:
    """Step 3: the collineation ``H12`` of every pair of views, per camera."""
    motions = []
    for i, j in view_pairs(n_views, pairs):
        shared = [t for t in recon["left"][i] if t in recon["left"][j]]
        geo = {}
        for cam in CAMERAS:
            M1 = np.array([recon[cam][i][t] for t in shared]).reshape(-1, 4)
            M2 = np.array([recon[cam][j][t] for t in shared]).reshape(-1, 4)
            geo[cam] = motion_geometry(M1, M2, frames[cam], px_per_unit[cam])
        motions.append(((i, j), shared, geo))
    return motions


def choose_formula(motions: list[PairMotion], formula: str, diag: dict[str, Any]) -> str:
    """Step 4: the motion types (section 4.2) and the formula: ``auto`` takes eq. (25)
    when most rotating motions are planar, else eq. (22)."""
    types = [
        motion_type(g["left"].collineation.judged_singular_values)
        for _, _, g in motions
        if g["left"].collineation is not None and g["left"].jordan.angle_deg >= th.MIN_ROTATION_DEG
    ]
    chosen = formula
    if formula == "auto":
        chosen = "eq25" if types and types.count("planar") > len(types) / 2 else "eq22"
    diag["formula"] = chosen
    diag["motion_types"] = {"general": types.count("general"), "planar": types.count("planar")}
    return chosen


def aspect_priors(
    obs: Observations, chosen: str, diag: dict[str, Any], warnings: list[str]
) -> dict[str, float | None] | None:
    """Each camera's known aspect ratio ``k = fy/fx``; ``None`` when eq. (25) needs it
    and it is not given (the right one defaults to the left's, with a warning)."""
    k_prior = {"left": obs.priors.aspect_ratio, "right": obs.priors.aspect_ratio_right}
    if chosen == "eq25" and k_prior["right"] is None and k_prior["left"] is not None:
        k_prior["right"] = k_prior["left"]
        warnings.append("aspect_ratio_right_assumed_equal_to_left")
    if chosen == "eq25" and k_prior["left"] is None:
        diag["missing_prior"] = "priors.aspect_ratio (eq. (25) needs the aspect ratio k = fy/fx)"
        return None
    return k_prior


def motion_estimates(
    motions: list[PairMotion],
    frames: dict[str, CanonicalFrame],
    chosen: str,
    k_prior: dict[str, float | None],
    diag: dict[str, Any],
) -> dict[str, list[MotionEstimate]]:
    """Steps 4-5: the closed form per motion and camera, with its checks."""
    estimates: dict[str, list[MotionEstimate]] = {c: [] for c in CAMERAS}
    motion_diag = []
    for (i, j), shared, geo in motions:
        entry: dict[str, Any] = {"views": [i, j], "shared_points": len(shared)}
        for cam in CAMERAS:
            e = closed_form_estimate(geo[cam], frames[cam], chosen, k_prior[cam])
            estimates[cam].append(e)
            entry[cam] = e.diagnostics()
        motion_diag.append(entry)
    diag["motions"] = motion_diag
    return estimates


def combined_result(
    name: str, estimates: dict[str, list[MotionEstimate]], diag: dict[str, Any], warnings: list[str]
) -> dict[str, Any]:
    """Step 6: the valid motions combined per camera; the result document."""
    combined = {cam: combine(estimates[cam]) for cam in CAMERAS}
    diag["motions_used"] = {cam: sum(e.valid for e in estimates[cam]) for cam in CAMERAS}
    diag["motions_rejected"] = {cam: sum(not e.valid for e in estimates[cam]) for cam in CAMERAS}
    diag["rejection_reasons"] = {
        cam: dict(Counter(r for e in estimates[cam] for r in e.reasons)) for cam in CAMERAS
    }
    if any(e.excluded_points for cam in CAMERAS for e in estimates[cam]):
        warnings.append("tracks_excluded")
    if any(diag["motions_rejected"].values()):
        warnings.append("motions_rejected")
    left, right = combined["left"], combined["right"]
    if left is None or right is None:
        return make_result(name, _rejection_verdict(estimates), warnings, diag)
    if min(left["motions_used"], right["motions_used"]) == 1:
        warnings.append("single_motion")
    intrinsics = {"model": "pinhole", "left": left, "right": right}
    return make_result(name, "ok", warnings, diag, intrinsics=intrinsics)


def solve_stereo(
    obs: Observations,
    formula: str = "auto",
    F: np.ndarray | None = None,
    pairs: str = "all",
    seed: int = 0,
    **options: Any,
) -> dict[str, Any]:
    """Seed 001's closed form on parsed stereo observations: a ``motioncal.result/1``.

    ``formula``: ``"auto"`` (eq. (22) for general motions, eq. (25) when most
    motions are planar), ``"eq22"`` or ``"eq25"`` (for every motion; needs the
    ``aspect_ratio`` prior). ``F``: a known fundamental matrix
    (``x_right^T F x_left = 0``, pixels) instead of estimating it. ``pairs``:
    the motions used, between consecutive views or every pair of views.
    ``seed``: the robust F estimate's sampling.
    """
    _check_options(obs, formula, pairs, options)
    warnings: list[str] = []
    n_views = len(obs.views)
    diag: dict[str, Any] = {"views": n_views, "formula_requested": formula, "pairs": pairs}
    name = METHOD_NAMES["eq25" if formula == "eq25" else "eq22"]
    if n_views < th.MIN_VIEWS_STEREO:
        return make_result(name, "insufficient_views", warnings, diag)
    sm = stereo_matches(obs)
    diag["stereo_matches"] = len(sm.track)
    F_px, inliers, refusal = epipolar_geometry(sm, F, seed, diag, warnings)
    if F_px is None or inliers is None:
        return make_result(name, refusal or "insufficient_points", warnings, diag)
    frames, px_per_unit, recon = projective_reconstructions(sm, F_px, inliers, n_views)
    motions = pair_motions(recon, frames, px_per_unit, n_views, pairs)
    chosen = choose_formula(motions, formula, diag)
    name = METHOD_NAMES[chosen]
    k_prior = aspect_priors(obs, chosen, diag, warnings)
    if k_prior is None:
        return make_result(name, "missing_prior", warnings, diag)
    estimates = motion_estimates(motions, frames, chosen, k_prior, diag)
    return combined_result(name, estimates, diag, warnings)


def _rejection_verdict(estimates: dict[str, list[MotionEstimate]]) -> str:
    """Every motion of a camera was rejected: a specific verdict when one reason explains
    all of them (no points, coplanar points), else ``no_valid_motion``."""
    reasons = [set(e.reasons) for cam in CAMERAS for e in estimates[cam]]
    if not reasons:
        return "insufficient_views"
    for reason, verdict in (
        ("insufficient_points", "insufficient_points"),
        ("planar_points", "planar_scene"),
    ):
        if all(reason in r for r in reasons):
            return verdict
    return "no_valid_motion"
