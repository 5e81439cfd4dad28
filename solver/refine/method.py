"""The perspective refinement as a solver method: :func:`solve_refine`.

Closed form (:mod:`solver.refine.start`), then the bundle adjustment with the
distortion model chosen (:mod:`solver.refine.distortion`), then the result
document (:mod:`solver.refine.result`). Refuses with a verdict when the robot
poses are missing or there are too few views or points.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from typing import Any

import numpy as np

from solver.affine import Eq10Form
from solver.documents.observations import Observations
from solver.documents.result import make_result
from solver.factory_prior import FactoryRig
from solver.refine import thresholds as rth
from solver.refine.distortion import fit_model
from solver.refine.factory import factory_comparison, held_model, mark_prior, prior_state
from solver.refine.initialise import collapsed_view
from solver.refine.model import BAModel, CameraSpec, flatten_observations
from solver.refine.optimiser import Engine, JacobianKind
from solver.refine.pose_prior import fit_pose_prior
from solver.refine.progress import Progress, ProgressEvent
from solver.refine.result import refinement_result
from solver.refine.start import initial_state, initial_state_factory, initial_state_stereo


def camera_spec(obs: Observations, right: bool = False) -> CameraSpec:
    """What the priors allow to estimate: skew unless ``zero_skew``; fy tied to
    fx when the aspect ratio is given."""
    p = obs.priors
    aspect = p.aspect_ratio_right if right else p.aspect_ratio
    return CameraSpec(estimate_skew=not p.zero_skew, aspect_ratio=aspect)


def pose_prior(robot_pose_sigma: tuple[float, float] | str | None) -> tuple[float, float] | None:
    """``(rad, m)`` from ``(deg, mm)``; ``"default"`` uses the named defaults; ``None``
    or ``"exact"`` treats the reported robot poses as exact."""
    if robot_pose_sigma is None or robot_pose_sigma == "exact":
        return None
    if robot_pose_sigma == "default":
        robot_pose_sigma = (rth.ROBOT_POSE_SIGMA_DEG, rth.ROBOT_POSE_SIGMA_MM)
    if isinstance(robot_pose_sigma, str):
        raise ValueError(
            f"robot_pose_sigma: expected 'exact', 'default' or (deg, mm), got {robot_pose_sigma!r}"
        )
    deg, mm = robot_pose_sigma
    if not (deg > 0 and mm > 0):
        raise ValueError(f"robot_pose_sigma: expected two positive numbers, got {robot_pose_sigma}")
    return float(np.radians(deg)), float(mm) / 1000.0


def distortion_coverage(uv: np.ndarray, image_size: tuple[int, int]) -> float:
    """How far out the observed points reach: their largest distance from the image
    centre over the half-diagonal (lens distortion grows with the cube of it)."""
    w, h = image_size
    centre = np.array([(w - 1) / 2.0, (h - 1) / 2.0])
    return float(np.max(np.linalg.norm(uv - centre, axis=1)) / np.hypot(w / 2.0, h / 2.0))


def _distortion_observability(
    ddiag: dict[str, Any], uv: np.ndarray, image_size: tuple[int, int]
) -> list[str]:
    """``distortion_unobservable`` when the model has no distortion and the points
    stay within a central disc where a lens's distortion cannot be told apart from
    the focal length: the distortion is then fixed at zero, not measured."""
    coverage = distortion_coverage(uv, image_size)
    ddiag["coverage"] = coverage
    if ddiag.get("model") != "none" or coverage >= rth.DISTORTION_OBSERVABLE_COVERAGE:
        return []
    ddiag["fixed"] = (
        f"zero: the points reach {coverage:.0%} of the image's half-diagonal, where "
        "distortion is not observable (views that spread them over the image measure it)"
    )
    return ["distortion_unobservable"]


def _refusal(
    method: str,
    verdict: str,
    diag: dict[str, Any],
    warnings: list[str] | None = None,
    reasons: list[str] | None = None,
) -> dict[str, Any]:
    return make_result(method, verdict, warnings or [], diag, reasons=reasons)


def exclude_collapsed_views(obs: Observations) -> tuple[Observations, list[dict[str, Any]]]:
    """``obs`` with the points of collapsed views removed
    (:func:`solver.refine.initialise.collapsed_view`: every point at one pixel, which no
    camera explains), and the list of what was removed and why.

    The views themselves stay (their robot poses, the view-1 TCP frame of the
    points, the per-view diagnostics keep their indices); only their image
    points go: of both cameras of a stereo rig when either collapses (seed
    001's closed form pairs each left point with its right one).
    """
    suspects = _narrow_views([v.points for v in obs.views])
    if any(v.points_right for v in obs.views):
        suspects |= _narrow_views([v.points_right or {} for v in obs.views])
    views, excluded = [], []
    for i, view in enumerate(obs.views):
        left = right = None
        if i in suspects:
            left = collapsed_view(np.array(list(view.points.values()), dtype=float))
            if view.points_right:
                right = collapsed_view(np.array(list(view.points_right.values()), dtype=float))
        for camera, why in (("left", left), ("right", right)):
            if why is not None:
                excluded.append({"view": i, "camera": camera, **why})
        if left is not None or right is not None:
            view = replace(view, points={}, points_right={} if obs.rig == "stereo" else None)
        views.append(view)
    if not excluded:
        return obs, []
    return replace(obs, views=tuple(views)), excluded


def _narrow_views(points: list[dict[str, tuple[float, float]]]) -> set[int]:
    """The views whose points' RMS spread about their centroid is within round-off of
    ``MIN_VIEW_SPREAD_PX`` or below, all views in one pass: the only ones
    :func:`~solver.refine.initialise.collapsed_view` can find collapsed (it decides)."""
    counts = np.array([len(p) for p in points])
    uv = np.fromiter(
        itertools.chain.from_iterable(itertools.chain.from_iterable(p.values() for p in points)),
        dtype=float,
        count=2 * int(counts.sum()),
    ).reshape(-1, 2)
    view = np.repeat(np.arange(len(points)), counts)
    n = np.maximum(counts, 1)[:, None]
    centre = np.stack([np.bincount(view, uv[:, a], len(points)) for a in (0, 1)], axis=1) / n
    spread2 = np.bincount(view, np.sum((uv - centre[view]) ** 2, axis=1), len(points)) / n[:, 0]
    narrow = spread2 <= (rth.MIN_VIEW_SPREAD_PX * (1 + 1e-6)) ** 2
    return set(np.flatnonzero(narrow & (counts >= 2)).tolist())


def _pose_prior_warnings(estimate: dict[str, Any]) -> list[str]:
    """The warning of a robot-pose error the data put above the arm's specification."""
    return ["robot_pose_error_above_prior"] if estimate.get("above_prior") else []


def solve_refine(
    obs: Observations,
    init: str = "auto",
    distortion: str = "auto",
    robot_pose_sigma: tuple[float, float] | str | None = "default",
    depth_m: float = 0.5,
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    eq10: Eq10Form = "substituted",
    method_name: str = "refine",
    max_nfev: int = rth.MAX_EVALUATIONS,
    engine: Engine = "schur",
    progress: Progress | None = None,
    factory: FactoryRig | None = None,
    **stereo_options: Any,
) -> dict[str, Any]:
    """Closed form, then the bundle adjustment; a ``motioncal.result/1`` document.

    ``init``: ``auto`` (seed 000's closed form, :mod:`solver.refine.initialise` where it
    refuses), ``affine`` or ``initialise``. ``distortion``: a key of
    :data:`DISTORTION_MODELS` or ``auto``. ``robot_pose_sigma``: ``"default"``
    (per-view pose corrections with a Gaussian prior whose width is estimated from
    the data, :mod:`solver.refine.pose_prior`, starting from the UR-level sigmas of
    :mod:`solver.refine.thresholds`), ``(deg, mm)`` for a fixed width, or
    ``None`` / ``"exact"`` to take the reported poses as exact. ``depth_m``: the
    assumed scene depth that turns the affine magnification into a focal length;
    ``eq10`` the form of seed 000's eq. (10) in the affine initialisation. A
    stereo rig (with robot poses) starts from seed 001's closed form,
    ``stereo_options`` (``formula``, ``F``) passed to it.
    ``max_nfev``: evaluations per optimisation stage; ``engine``: the optimiser
    (:data:`solver.refine.optimiser.Engine`); ``progress``: called with a
    :class:`~solver.refine.progress.ProgressEvent` per stage and iteration.
    ``factory``: a known camera (an OAK's factory calibration at our image size) the
    refinement starts from instead of the closed form, and, for the parameters its
    ``sigma`` names, a prior (:mod:`solver.refine.factory`).
    """
    report = progress or (lambda event: None)
    if stereo_options and obs.rig != "stereo":
        raise ValueError(f"unknown option(s) for a mono rig: {sorted(stereo_options)}")
    checked = _checked_problem(obs, method_name)
    if isinstance(checked, dict):
        return checked  # a refusal: the views or points cannot carry a refinement
    obs, problem, diag, warnings = checked
    data = problem.data
    report(ProgressEvent("start"))
    start = (init, depth_m, eq10, factory)
    state, verdict, diag["initialisation"] = _start(obs, problem, *start, **stereo_options)
    if state is None:
        why = [f"the closed form the refinement starts from refused: {verdict}"]
        return _refusal(method_name, verdict, diag, warnings, why)
    right = camera_spec(obs, right=True) if obs.rig == "stereo" else None
    model = BAModel(camera_spec(obs), right, pose_prior(robot_pose_sigma))
    how = (engine, progress)
    fit = (jacobian, lsmr_tol, max_nfev, *how)
    prior = None
    if robot_pose_sigma == "default":
        outcome, model, ddiag, prior = fit_pose_prior(data, model, state, distortion, robust, fit)
    else:
        outcome, model, ddiag = fit_model(data, model, state, distortion, robust, *fit)
    diag["distortion_selection"] = ddiag
    warnings = [*warnings, *_distortion_observability(ddiag, data.left.uv, obs.image_size)]
    if prior is not None:
        diag["robot_pose_prior"] = prior
        warnings = [*warnings, *_pose_prior_warnings(prior)]
    free_model, sigmas = model, None
    if factory is not None and factory.sigma and outcome.converged:
        state, sigmas = prior_state(outcome, factory)
        model = held_model(model)
        outcome, model, _ = fit_model(
            data, model, state, distortion, robust, jacobian, lsmr_tol, max_nfev, *how
        )
    report(ProgressEvent("uncertainty"))
    result = refinement_result(method_name, obs, problem, outcome, model, diag, warnings)
    if factory is not None:
        _mark_factory(result, factory, free_model, sigmas)
    return result


def _checked_problem(
    obs: Observations, method_name: str
) -> dict[str, Any] | tuple[Observations, Any, dict[str, Any], list[str]]:
    """The refinement's problem (collapsed views left out) with its diagnostics and
    warnings, or the refusal of observations without robot poses or with too few
    views or points (:data:`~solver.refine.thresholds.MIN_VIEWS_REFINE`,
    :data:`~solver.refine.thresholds.MIN_POINTS_REFINE`)."""
    missing = [i for i, v in enumerate(obs.views) if v.tcp_pose is None]
    if missing:
        diag0 = {"missing": f"views{missing[:5]}.tcp_pose (the refinement needs the robot poses)"}
        return _refusal(method_name, "missing_prior", diag0)
    obs, excluded = exclude_collapsed_views(obs)
    warnings = ["views_excluded"] if excluded else []
    problem = flatten_observations(obs)
    data = problem.data
    diag: dict[str, Any] = {
        "views": data.n_views,
        "points": data.n_points,
        "excluded_views": excluded,
        "tcp_poses": [list(v.tcp_pose) for v in obs.views if v.tcp_pose is not None],
    }
    diag["views_with_points"] = seen = len(np.unique(data.left.view))
    if seen < rth.MIN_VIEWS_REFINE:
        return _refusal(method_name, "insufficient_views", diag, warnings)
    if data.n_points < rth.MIN_POINTS_REFINE:
        return _refusal(method_name, "insufficient_points", diag, warnings)
    return obs, problem, diag, warnings


def _start(
    obs: Observations,
    problem: Any,
    init: str,
    depth_m: float,
    eq10: Eq10Form,
    factory: FactoryRig | None,
    **stereo_options: Any,
) -> tuple[Any, str, dict[str, Any]]:
    """The refinement's starting state, its verdict and diagnostics: from a factory
    calibration when one is given, else seed 001's closed form for a stereo rig, else
    seed 000's (:mod:`solver.refine.start`)."""
    if factory is not None:
        return initial_state_factory(obs, problem, factory)
    if obs.rig == "stereo":
        return initial_state_stereo(obs, problem, **stereo_options)
    return initial_state(obs, problem, init, depth_m, eq10)


def _mark_factory(
    result: dict[str, Any], factory: FactoryRig, free_model: Any, sigmas: Any
) -> None:
    """A factory start said in ``result``: ``start``, the comparison with the factory
    values and, where a prior was given, which parameters it set."""
    result["start"] = "factory"
    result["diagnostics"]["factory_comparison"] = factory_comparison(result, factory)
    if factory.sigma:
        mark_prior(result, free_model, sigmas)
