"""The optimisation of the refinement: the stages and the outlier handling.

Every stage is Levenberg-Marquardt on the normal equations with the scene
points eliminated by the Schur complement (:mod:`solver.refine.schur`, the
analytic Jacobian of :mod:`solver.refine.jacobian`): the linear loss first and,
when any residual is beyond the outlier limit, Huber's loss (in its smooth,
pseudo-Huber form, see ``thresholds.ROBUST_LOSS``) from that minimum, then a
final linear fit without the mismatches it found.

``engine="scipy"`` keeps the solver before issue 14: ``scipy.optimize.least_squares``
(trust-region reflective with ``lsmr``, ``atol = btol = 1e-12``,
docs/seed_notes.md; MINPACK's Levenberg-Marquardt and IRLS for small problems),
the one that takes finite-difference Jacobians; it gives the same answers
(tests/solver/refine/test_engine_reference.py) 2.6-10x slower (bench/refine_speed.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from solver.camera_model import (
    DIST_TERMS,
    full_dist,
    rotation_derivatives,
)
from solver.refine import thresholds as rth
from solver.refine.jacobian import JacobianBlock, Objective, pixel_residuals
from solver.refine.layout import make_reference, pack, unpack
from solver.refine.model import BAData, BAModel, BAState, CameraSpec, CameraState, Observed
from solver.refine.progress import Progress, ProgressEvent, Stage
from solver.refine.schur import damped_step, normal_equations

JacobianKind = Literal["analytic", "2-point", "3-point"]
Engine = Literal["schur", "scipy"]
"""``schur``: Levenberg-Marquardt on the Schur-reduced normal equations
(:mod:`solver.refine.schur`, the default); ``scipy``: scipy's ``least_squares``
(trust-region reflective with ``lsmr``; MINPACK and IRLS for small problems),
the solver before issue 14, for finite-difference Jacobians and comparisons."""


@dataclass
class StageReport:
    loss: str
    nfev: int
    status: int
    message: str
    cost: float
    rms_px: float
    f_scale: float | None = None
    observations: int = 0


@dataclass
class BAOutcome:
    """The end of :func:`bundle_adjust`."""

    state: BAState
    x: np.ndarray
    objective: Objective
    converged: bool
    stages: list[StageReport]
    inlier_left: np.ndarray  # (m,) bool over data.left
    inlier_right: np.ndarray | None
    robust_sigma_px: float
    data: BAData  # the inlier data of the last fit
    point_index: np.ndarray  # original index of each scene point of ``data``
    points_all: np.ndarray | None  # every original point (dropped ones from the robust stage)


def _loss(r: np.ndarray, loss: str, f_scale: float) -> tuple[float, np.ndarray | None]:
    """The cost ``0.5 sum rho`` of residuals ``r`` and the row scale ``sqrt(rho'(z))``
    (``None`` for the linear loss) of the robust loss, ``z = (r / f_scale)^2``.
    Only scipy's ``soft_l1``: ``rho(z) = 2 f^2 (sqrt(1 + z) - 1)``."""
    if loss == "linear":
        return 0.5 * float(r @ r), None
    if loss != "soft_l1":
        raise ValueError(f"robust loss {loss!r}: only soft_l1 is implemented")
    z = (r / f_scale) ** 2
    return float(f_scale**2 * np.sum(np.sqrt(1.0 + z) - 1.0)), (1.0 + z) ** -0.25


def lm_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    max_nfev: int,
    on_iteration: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, StageReport]:
    """Levenberg-Marquardt on the Schur-reduced normal equations (:mod:`solver.refine.schur`).

    Marquardt's diagonal scaling, Nielsen's damping update; the robust loss by
    re-weighting every iteration (``H = J^T rho' J``, ``g = J^T rho' r``: the
    gradient of the robust cost is exact, so its fixed point is that cost's
    minimum). Stops on a relative cost decrease below ``ftol`` (or, on a rejected
    step, actual and predicted changes both below it: MINPACK's test), a step below
    ``xtol (xtol + |x|)`` (the tolerances of scipy's, ``STEP_TOL`` or
    ``ROBUST_STEP_TOL``), a zero gradient, or after ``max_nfev`` evaluations
    (status 0, not converged).
    """
    tol = rth.STEP_TOL if loss == "linear" else rth.ROBUST_STEP_TOL
    x = x0.copy()
    r, groups = objective.blocks(x)
    cost, scale = _loss(r, loss, f_scale)
    nfev, iteration, damping, nu = 1, 0, rth.LM_INITIAL_DAMPING, 2.0
    cached = False  # whether the objective's cached evaluation is at x
    trust = True  # whether the last trial step was taken (the next is evaluated with its Jacobian)
    status, message = 0, "the maximum number of function evaluations is exceeded"
    while nfev < max_nfev and status == 0:
        ne = normal_equations(objective, r, groups, scale)
        g = ne.gradient()
        if not np.all(np.isfinite(g)):
            status, message = -1, "the gradient is not finite"
            break
        if cost == 0.0 or not np.any(g):
            status, message = 1, "the gradient is zero"
            break
        d = np.clip(ne.diagonal(), rth.LM_MIN_DIAGONAL, None)  # Marquardt's scaling
        while nfev < max_nfev:
            dx = damped_step(ne, damping)
            if np.all(np.isfinite(dx)) and np.linalg.norm(dx) <= tol * (tol + np.linalg.norm(x)):
                status, message = 3, "`xtol` termination condition is satisfied"
                break
            x_new = x + dx
            # after an accepted step the next is most often accepted too: its Jacobian with
            # its residuals (one projection); else the residuals first, the Jacobian only
            # where the step is taken and the fit goes on
            groups_new = None
            if trust:
                r_new, groups_new = objective.blocks(x_new)
            else:
                r_new = objective.residuals(x_new)
            nfev += 1
            cost_new, scale_new = _loss(r_new, loss, f_scale)
            predicted = 0.5 * float(-g @ dx + damping * dx @ (d * dx))
            if np.isfinite(cost_new) and cost_new < cost and predicted > 0:
                ratio = (cost - cost_new) / predicted
                small = cost - cost_new <= tol * cost
                x, r, scale, cost = x_new, r_new, scale_new, cost_new
                damping *= max(rth.LM_MIN_DAMPING_FACTOR, 1.0 - (2.0 * ratio - 1.0) ** 3)
                nu, trust = 2.0, True
                iteration += 1
                if on_iteration is not None:
                    on_iteration(iteration, cost)
                if groups_new is not None:
                    groups = groups_new
                if small:
                    status, message = 2, "`ftol` termination condition is satisfied"
                    cached = True  # the last evaluation is at x
                elif groups_new is None:
                    r, groups = objective.blocks(x)
                break
            trust = False
            if np.isfinite(cost_new) and max(abs(cost - cost_new), predicted) <= tol * cost:
                # MINPACK's ftol test on a rejected step: neither the actual nor the predicted
                # change is above round-off, so no damping will find a decrease
                status, message = 2, "`ftol` termination condition is satisfied"
                break
            damping *= nu
            nu *= 2.0
    if not cached:
        # a rejected trial was evaluated last: the accepted point's evaluation is the one
        # the report, the outlier test and the uncertainty ask for
        objective.remember(x, r, groups)
    return x, _report(objective, x, loss, nfev, status, message, cost, f_scale)


def _report(
    objective: Objective,
    x: np.ndarray,
    loss: str,
    nfev: int,
    status: int,
    message: str,
    cost: float,
    f_scale: float,
) -> StageReport:
    r = objective.residuals(x)[: objective.n_pixel_residuals]
    rms = float(np.sqrt(2 * np.mean(r**2))) if len(r) else 0.0  # per point, like OpenCV's
    return StageReport(
        loss,
        nfev,
        status,
        message,
        cost,
        rms,
        f_scale if loss != "linear" else None,
        objective.n_pixel_residuals // 2,
    )


def _solve_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    opts: StageOptions,
    stage: Stage = "selection",
) -> tuple[np.ndarray, StageReport]:
    """One optimisation stage by the engine of ``opts`` (finite-difference Jacobians
    only by scipy's); progress reported per accepted iteration."""
    if opts.engine == "scipy" or opts.jacobian != "analytic":
        return _scipy_stage(
            objective, x0, loss, f_scale, opts.jacobian, opts.lsmr_tol, opts.max_nfev
        )
    on_iteration = None
    if opts.progress is not None:
        progress = opts.progress
        detail = {"distortion": list(objective.model.left.dist_terms), "loss": loss}

        def on_iteration(i: int, cost: float) -> None:
            progress(ProgressEvent(stage, i, cost, detail))

    return lm_stage(objective, x0, loss, f_scale, opts.max_nfev, on_iteration)


def _scipy_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    jacobian: JacobianKind,
    lsmr_tol: float,
    max_nfev: int,
) -> tuple[np.ndarray, StageReport]:
    """The stage by scipy's ``least_squares`` (the solver before issue 14, kept for the
    finite-difference Jacobians and as the reference of the Schur solver's answers)."""
    tol = rth.STEP_TOL if loss == "linear" else rth.ROBUST_STEP_TOL
    jac: Any = objective.jacobian if jacobian == "analytic" else jacobian
    kwargs: dict[str, Any] = {}
    if jacobian != "analytic":
        kwargs["jac_sparsity"] = objective.jac_sparsity()
    rows, cols = len(objective.residuals(x0)), objective.layout.size
    small = cols <= rth.EXACT_SOLVER_MAX_PARAMS and rows * cols <= rth.EXACT_SOLVER_MAX_ENTRIES
    if small and loss != "linear":
        return _irls_stage(objective, x0, loss, f_scale, jacobian, tol, max_nfev)
    if small:
        # few unknowns (a known target): MINPACK's Levenberg-Marquardt, exact
        # steps by its own QR (no threaded LAPACK, which a loaded machine stalls)
        if jacobian == "analytic":
            jac = lambda x: objective.jacobian(x).toarray()  # noqa: E731
        kwargs = {}
        method = "lm"
    else:
        kwargs.update(tr_solver="lsmr", tr_options={"atol": lsmr_tol, "btol": lsmr_tol})
        kwargs.update(loss=loss, f_scale=f_scale)
        method = "trf"
    res = least_squares(
        objective.residuals,
        x0,
        jac=jac,
        method=method,
        x_scale="jac",
        ftol=tol,
        xtol=tol,
        gtol=tol,
        max_nfev=max_nfev,
        **kwargs,
    )
    r = objective.residuals(res.x)[: objective.n_pixel_residuals]
    rms = float(np.sqrt(2 * np.mean(r**2))) if len(r) else 0.0  # per point, like OpenCV's
    report = StageReport(
        loss,
        int(res.nfev),
        int(res.status),
        str(res.message),
        float(res.cost),
        rms,
        f_scale if loss != "linear" else None,
        objective.n_pixel_residuals // 2,
    )
    return res.x, report


def _irls_stage(
    objective: Objective,
    x0: np.ndarray,
    loss: str,
    f_scale: float,
    jacobian: JacobianKind,
    tol: float,
    max_nfev: int,
) -> tuple[np.ndarray, StageReport]:
    """The robust loss by iteratively re-weighted least squares, for small
    problems: each round a weighted linear-loss fit (MINPACK ``lm``) with the
    weights ``sqrt(rho'(z))``, ``z = (r / f_scale)^2``, of the previous round's
    residuals; the fixed point is the robust loss's minimum. (scipy's trf
    with a robust loss needs lsmr here, whose inexact steps crawl.)"""
    if loss != "soft_l1":
        raise ValueError(f"robust loss {loss!r}: only soft_l1 is implemented for small problems")
    x = x0.copy()
    nfev, status, message = 0, 0, "no round run"
    w = np.ones(len(objective.residuals(x0)))
    for _ in range(rth.IRLS_MAX_ROUNDS):
        r = objective.residuals(x)
        w_new = (1.0 + (r / f_scale) ** 2) ** -0.25  # sqrt(rho'(z)) of soft_l1
        if nfev and np.max(np.abs(w_new - w)) < rth.IRLS_WEIGHT_TOL:
            break
        w = w_new
        if jacobian == "analytic":
            jac: Any = lambda y, w=w: objective.jacobian(y).multiply(w[:, None]).toarray()  # noqa: E731
        else:
            jac = jacobian
        res = least_squares(
            lambda y, w=w: w * objective.residuals(y),
            x,
            jac=jac,
            method="lm",
            x_scale="jac",
            ftol=tol,
            xtol=tol,
            gtol=tol,
            max_nfev=max(max_nfev - nfev, 1),
        )
        x, nfev, status, message = res.x, nfev + int(res.nfev), int(res.status), str(res.message)
        if nfev >= max_nfev:
            status = 0
            break
    r_all = objective.residuals(x)
    z = (r_all / f_scale) ** 2
    cost = float(0.5 * f_scale**2 * np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))
    r = r_all[: objective.n_pixel_residuals]
    rms = float(np.sqrt(2 * np.mean(r**2))) if len(r) else 0.0
    report = StageReport(
        f"{loss} (IRLS)",
        nfev,
        status,
        message,
        cost,
        rms,
        f_scale,
        objective.n_pixel_residuals // 2,
    )
    return x, report


def robust_sigma(residual_px: np.ndarray) -> float:
    """Pixel noise per coordinate from the median absolute residual (1.4826 MAD)."""
    if residual_px.size == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(residual_px)))


def conform(state: BAState, model: BAModel) -> BAState:
    """``state`` with the distortion terms the model does not estimate set to zero."""

    def zeroed(cam: CameraState, spec: CameraSpec) -> CameraState:
        if spec.fixed_intrinsics:
            return cam
        keep = np.array([t in spec.dist_terms for t in DIST_TERMS])
        return CameraState(cam.K, np.where(keep, full_dist(cam.dist), 0.0))

    right = state.right
    if right is not None and model.right is not None:
        right = zeroed(right, model.right)
    return replace(state, camera=zeroed(state.camera, model.left), right=right)


def _outliers(r_px: np.ndarray, sigma: float) -> np.ndarray:
    """Observations whose reprojection error is beyond ``OUTLIER_SIGMAS`` robust
    sigmas and the absolute floor ``OUTLIER_MIN_PX``; ``(m,)`` bool."""
    err = np.linalg.norm(r_px.reshape(-1, 2), axis=1)
    return err > max(rth.OUTLIER_MIN_PX, rth.OUTLIER_SIGMAS * sigma)


@dataclass(frozen=True)
class StageOptions:
    """How every stage of one bundle adjustment is solved."""

    jacobian: JacobianKind = "analytic"
    lsmr_tol: float = rth.LSMR_TOL  # scipy's lsmr only
    max_nfev: int = rth.MAX_EVALUATIONS
    engine: Engine = "schur"
    progress: Progress | None = None


def _prior_scale(
    data: BAData, model: BAModel, initial: BAState, stages: list[StageReport], opts: StageOptions
) -> tuple[BAModel, BAState, BAOutcome | None]:
    """The robot-pose prior's pixel scale: the robust noise of the start when it comes
    with corrections (e.g. from a known target's per-view poses), else of a first fit
    with the poses exact (which becomes the start). Returns the model with that
    scale, the start, and the outcome when that first fit failed (else ``None``)."""
    if initial.corrections is not None:
        r0 = pixel_residuals(initial, data, model)
        model = replace(model, prior_scale_px=max(robust_sigma(r0), rth.PRIOR_PIXEL_SIGMA_FLOOR))
        return model, initial, None
    exact_model = replace(model, pose_sigma=None)
    ref0 = make_reference(initial, exact_model)
    obj0 = Objective(data, exact_model, ref0)
    x0, rep = _solve_stage(obj0, pack(initial, obj0.layout, ref0), "linear", 1.0, opts)
    stages.append(rep)
    sigma0 = robust_sigma(obj0.residuals(x0))
    scale = max(sigma0, rth.PRIOR_PIXEL_SIGMA_FLOOR)
    model = replace(model, prior_scale_px=scale)
    initial = replace(unpack(x0, obj0.layout, ref0), corrections=np.zeros((data.n_views, 6)))
    if rep.status <= 0:
        right = None if data.right is None else np.ones(len(data.right), bool)
        failed = _outcome(
            obj0, x0, stages, data, np.ones(len(data.left), bool), sigma0, False, right
        )
        return model, initial, failed
    return model, initial, None


def _refit_without_outliers(
    data: BAData,
    model: BAModel,
    state: BAState,
    inlier_left: np.ndarray,
    inlier_right: np.ndarray | None,
    stages: list[StageReport],
    opts: StageOptions,
) -> BAOutcome:
    """The final linear fit without the mismatches the robust stage found (and the
    points they leave with too few observations); the dropped points keep their
    robust-stage estimate in ``points_all``."""
    data_in, state_in, kept, inlier_left, inlier_right = _drop_outliers(
        data, state, inlier_left, inlier_right
    )
    ref2 = make_reference(state_in, model)
    objective2 = Objective(data_in, model, ref2)
    x0 = pack(state_in, objective2.layout, ref2)
    x2, rep = _solve_stage(objective2, x0, "linear", 1.0, opts, "robust refit")
    stages.append(rep)
    sigma = robust_sigma(objective2.residuals(x2)[: objective2.n_pixel_residuals])
    out = _outcome(
        objective2, x2, stages, data_in, inlier_left, sigma, rep.status > 0, inlier_right
    )
    out.point_index = kept
    if state.points_base is not None and out.state.points_base is not None:
        points_all = state.points_base.copy()
        points_all[kept] = out.state.points_base
        out.points_all = points_all
    return out


def bundle_adjust(
    data: BAData,
    model: BAModel,
    initial: BAState,
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    max_nfev: int = rth.MAX_EVALUATIONS,
    engine: Engine = "schur",
    progress: Progress | None = None,
    linear: BAOutcome | None = None,
) -> BAOutcome:
    """Linear loss; if any observation is beyond the outlier limit, the robust
    (pseudo-Huber) loss from that minimum, then the linear loss again without the mismatches.

    With a robot-pose prior, the prior's pixel scale is the robust noise of a
    first fit with the poses exact (or of the start, when it comes with
    corrections), so that the prior means what its sigmas say.

    ``linear``: the first, linear-loss fit already made (this function's outcome with
    ``robust=False``, same data and a model without a prior): the rest goes on from it
    (``initial`` is not used).
    """
    opts = StageOptions(jacobian, lsmr_tol, max_nfev, engine, progress)
    if linear is not None:
        assert model.pose_sigma is None and linear.data is data
        stages, objective, x = list(linear.stages), linear.objective, linear.x
        return _after_linear(data, model, objective, x, stages, linear.converged, robust, opts)
    stages: list[StageReport] = []
    initial = conform(initial, model)
    if model.pose_sigma is not None:
        model, initial, failed = _prior_scale(data, model, initial, stages, opts)
        if failed is not None:
            return failed

    ref = make_reference(initial, model)
    objective = Objective(data, model, ref)
    x, rep = _solve_stage(objective, pack(initial, objective.layout, ref), "linear", 1.0, opts)
    stages.append(rep)
    return _after_linear(data, model, objective, x, stages, rep.status > 0, robust, opts)


def _after_linear(
    data: BAData,
    model: BAModel,
    objective: Objective,
    x: np.ndarray,
    stages: list[StageReport],
    converged: bool,
    robust: bool,
    opts: StageOptions,
) -> BAOutcome:
    """:func:`bundle_adjust` after its linear-loss fit ``x`` of ``objective``: the outcome
    when no residual is beyond the outlier limit, else the robust stage and the refit."""
    n_left = len(data.left)
    inlier_left = np.ones(n_left, dtype=bool)
    inlier_right = None if data.right is None else np.ones(len(data.right), dtype=bool)
    r_px = objective.residuals(x)[: objective.n_pixel_residuals]
    sigma = robust_sigma(r_px)
    suspects = _outliers(r_px, sigma)
    if not converged or not robust or not suspects.any():
        # no residual beyond the outlier limit: the linear minimum is the answer
        # (the Huber stage would only re-weight a few Gaussian tail residuals)
        return _outcome(objective, x, stages, data, inlier_left, sigma, converged, inlier_right)

    f_scale = max(rth.HUBER_MIN_SCALE_PX, rth.HUBER_SCALE_SIGMAS * sigma)
    x, rep = _solve_stage(objective, x, rth.ROBUST_LOSS, f_scale, opts, "robust refit")
    stages.append(rep)
    converged = rep.status > 0
    r_px = objective.residuals(x)[: objective.n_pixel_residuals]
    sigma = robust_sigma(r_px)
    inlier_all = ~_outliers(r_px, sigma)
    inlier_left = inlier_all[:n_left]
    if inlier_right is not None:
        inlier_right = inlier_all[n_left:]
    if inlier_all.all() or not converged:
        return _outcome(objective, x, stages, data, inlier_left, sigma, converged, inlier_right)
    state = unpack(x, objective.layout, objective.ref)
    return _refit_without_outliers(data, model, state, inlier_left, inlier_right, stages, opts)


def _drop_outliers(
    data: BAData, state: BAState, inlier_left: np.ndarray, inlier_right: np.ndarray | None
):
    """The data without the mismatched observations, and without the scene points
    left with fewer than two inlier observations (their 3x3 information block
    would be singular). Returns the reduced data and state, the kept points'
    original indices, and the inlier masks (the dropped points' observations
    cleared)."""
    kept = np.arange(data.n_points)
    if data.target_points is None:
        counts = np.bincount(data.left.point[inlier_left], minlength=data.n_points)
        if data.right is not None and inlier_right is not None:
            counts += np.bincount(data.right.point[inlier_right], minlength=data.n_points)
        keep_point = counts >= rth.MIN_VIEWS_PER_POINT
        kept = np.flatnonzero(keep_point)
        inlier_left = inlier_left & keep_point[data.left.point]
        if data.right is not None and inlier_right is not None:
            inlier_right = inlier_right & keep_point[data.right.point]
    new_index = np.full(data.n_points, -1)
    new_index[kept] = np.arange(len(kept))

    def reduce(obs: Observed, mask: np.ndarray) -> Observed:
        sub = obs.subset(mask)
        return Observed(sub.uv, sub.view, new_index[sub.point])

    data_in = replace(
        data,
        left=reduce(data.left, inlier_left),
        right=None
        if data.right is None or inlier_right is None
        else reduce(data.right, inlier_right),
        n_points=len(kept) if data.target_points is None else data.n_points,
    )
    state_in = state
    if state.points_base is not None:
        state_in = replace(state, points_base=state.points_base[kept])
    return data_in, state_in, kept, inlier_left, inlier_right


def _outcome(
    objective: Objective,
    x: np.ndarray,
    stages: list[StageReport],
    data: BAData,
    inlier_left: np.ndarray,
    sigma: float,
    converged: bool,
    inlier_right: np.ndarray | None = None,
) -> BAOutcome:
    state = unpack(x, objective.layout, objective.ref)
    n_points = data.n_points
    return BAOutcome(
        state,
        x,
        objective,
        converged,
        stages,
        inlier_left,
        inlier_right,
        sigma,
        objective.data,
        np.arange(n_points),
        state.points_base,
    )


def inlier_mask(outcome: BAOutcome) -> np.ndarray:
    parts = [outcome.inlier_left]
    if outcome.inlier_right is not None:
        parts.append(outcome.inlier_right)
    return np.concatenate(parts)


RECENTRE_TOL_RAD = 1e-6
"""How far a fit's rotations may lie from the reference they are perturbations of before
:func:`at_own_solution` refers them to the solution again: the covariance of ``w`` maps
to that of a perturbation at the solution through the left Jacobian of SO(3),
``I + [w]x / 2 + ...``, so below this angle the two agree to ~5e-7 relative."""


def _rotations_at_reference(outcome: BAOutcome) -> bool:
    """Whether every estimated rotation of ``outcome`` is within :data:`RECENTRE_TOL_RAD`
    of the reference rotation it perturbs."""
    ref, state = outcome.objective.ref, outcome.state
    pairs = [(ref.R_camera_tcp, state.R_camera_tcp)]
    if ref.R_right_left is not None and state.R_right_left is not None:
        pairs.append((ref.R_right_left, state.R_right_left))
    if ref.R_base_target is not None and state.T_base_target is not None:
        pairs.append((ref.R_base_target, state.T_base_target[:3, :3]))
    for R0, R in pairs:
        cos = (np.trace(R0.T @ R) - 1.0) / 2.0
        if np.arccos(np.clip(cos, -1.0, 1.0)) > RECENTRE_TOL_RAD:
            return False
    return True


def at_own_solution(outcome: BAOutcome) -> BAOutcome:
    """``outcome`` with its rotations referred to its own solution (:func:`recentred`)
    unless they already are (within :data:`RECENTRE_TOL_RAD`): the parametrisation the
    uncertainty must be computed in, since the result reports the rotations' covariance
    as a perturbation at the solution (``rotation_frame``). A fit that went far from its
    start's rotations otherwise reports the covariance of the start's ``w`` (on a
    12 x 132 scene whose start was 30 % off in fx, the hand-eye wz 1-sigma 7.10e-4 rad
    against 4.59e-4 at the solution)."""
    return outcome if _rotations_at_reference(outcome) else recentred(outcome)


def recentred(outcome: BAOutcome) -> BAOutcome:
    """``outcome`` with its objective's rotations referred to its own solution (``w = 0``
    there: :func:`~solver.refine.layout.make_reference`), as a fit started from that
    solution has them, so that the covariance of the rotations is that of a
    perturbation at the solution. Its evaluation there (every later question of the
    fit, the uncertainty's or a robust stage's, asks for the Jacobian) is the fit's
    own last one, the same residuals, with the rotations' columns mapped to the new
    parametrisation (:func:`_referred_to_solution`) instead of projected again."""
    obj = outcome.objective
    r, groups = obj.blocks(outcome.x)  # the fit's own last evaluation (cached)
    ref = make_reference(outcome.state, obj.model)
    objective = obj.with_reference(ref)
    x = pack(outcome.state, objective.layout, ref)
    objective.remember(x, r, _referred_to_solution(obj, outcome.x, groups))
    return replace(outcome, x=x, objective=objective)


def _referred_to_solution(
    objective: Objective, x: np.ndarray, groups: list[JacobianBlock]
) -> list[JacobianBlock]:
    """``groups`` (``objective``'s Jacobian at ``x``) with the columns of each rotation
    ``R = exp([w]x) R_0`` by ``w`` turned into those by ``d``, ``R' = exp([d]x) R``
    at ``d = 0``: ``exp([w + dw]x) = exp([J_l(w) dw]x) exp([w]x)`` to first order (the
    left Jacobian of SO(3), whose column ``k`` is the axis of ``dR/dw_k R^T``,
    :func:`~solver.camera_model.rotation_derivatives`), so ``J_d = J_w J_l(w)^-1``: the
    Jacobian a fit started at ``R`` has there, to round-off."""
    layout = objective.layout
    blocks = ["he"] + [b for b in ("rl",) if b in layout.blocks]
    if objective.ref.R_base_target is not None:
        blocks.append("scene")
    maps = []
    for name in blocks:
        first = layout.blocks[name].start
        w = x[first : first + 3]
        A = rotation_derivatives(w) @ Rotation.from_rotvec(w).as_matrix().T  # [J_l e_k]x
        J_l = np.stack([A[:, 2, 1], A[:, 0, 2], A[:, 1, 0]])  # column k: axis of A[k]
        maps.append((first, np.linalg.inv(J_l)))
    out = []
    for group in groups:
        by_column = group.by_column
        if len(group.observed):
            by_column = by_column.copy()
            columns = group.first_columns  # every row holds a rotation's columns at one place
            for first, J_l_inv in maps:
                at = np.flatnonzero(columns == first)
                if len(at):
                    c = slice(int(at[0]), int(at[0]) + 3)  # w's three columns, in order
                    by_column[c] = np.einsum("jal,jk->kal", group.by_column[c], J_l_inv)
        out.append(replace(group, by_column=by_column))
    return out


def outcome_pixel_residuals(outcome: BAOutcome, data: BAData, model: BAModel) -> np.ndarray:
    """The reprojection residuals ``(m, 2)`` of :func:`full_state` on every observation of
    ``data`` by ``model`` (:func:`~solver.refine.jacobian.pixel_residuals`): the fit's own
    last evaluation where it was made on ``data`` with that model (the prior's pixel scale
    aside, which weighs no pixel residual), else a new one."""
    obj = outcome.objective
    if outcome.data is data and replace(obj.model, prior_scale_px=model.prior_scale_px) == model:
        return obj.residuals(outcome.x)[: obj.n_pixel_residuals].reshape(-1, 2)
    return pixel_residuals(full_state(outcome), data, model)


def full_state(outcome: BAOutcome) -> BAState:
    """The outcome's state with every point of the data it was given (points the
    robust stage dropped keep their last estimate)."""
    if outcome.points_all is None:
        return outcome.state
    return replace(outcome.state, points_base=outcome.points_all)
