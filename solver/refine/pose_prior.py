"""The width of the robot-pose prior, estimated from the data: variance components.

The refinement models each view's robot-pose error as a correction
``c_i = (w_i, t_i)`` (rotation, translation) with a Gaussian prior
``w ~ N(0, s_rot^2 I)``, ``t ~ N(0, s_trans^2 I)``: pseudo-observations
``c = 0`` beside the image points. A fixed width is wrong both ways: where the
poses are good, corrections of UR-level width absorb image noise into a
hand-eye and focal-length change (the default cost half again in accuracy on
exact poses); where they are worse, a narrow prior leaves the pose errors in
the camera.

:func:`estimate_pose_prior` estimates ``s_rot`` and ``s_trans`` as variance
components of their groups of pseudo-observations, by the iterated estimator of
Förstner (1979, "Ein Verfahren zur Schätzung von Varianz- und
Kovarianzkomponenten", Allgemeine Vermessungs-Nachrichten 86) in the form of
Koch (1999, "Parameter Estimation and Hypothesis Testing in Linear Models",
2nd ed., Springer, section 3.6.4): for a group ``k`` of observations with
weights ``P_k``, its variance factor is

    sigma_k^2 = v_k^T P_k v_k / r_k,    r_k = n_k - tr(P_k A_k Q A_k^T)

(``v_k`` its residuals, ``r_k`` its share of the redundancy, ``Q`` the inverse
of the normal matrix), and the weights are rescaled by ``1 / sigma_k^2`` until
the factors are 1. For the prior group the design rows are the identity on the
corrections, so ``r_k = n_k - w_k^2 tr(Q_cc)`` with ``w_k`` the prior rows'
weight in the objective and ``Q_cc`` the corrections' block of ``Q`` (the scene
points eliminated). The pixel group's weight is the fit's own robust noise
(:func:`solver.refine.optimiser.bundle_adjust`), re-estimated by the final fit.

The widths and the fit converge together (issue 14): between two estimates the
fit is only updated by a few Levenberg-Marquardt steps from the previous one
(``POSE_PRIOR_UPDATE_EVALUATIONS``), and one fit to convergence at the final
widths follows, instead of a converged re-fit per estimate.

The data only narrow the prior: the width stays at most the starting one (the
arm's specification, :data:`~solver.refine.thresholds.ROBOT_POSE_SIGMA_DEG` and
``_MM``). An estimate above it says the reported poses are worse than the arm
should deliver (``above_prior``, the ``robot_pose_error_above_prior`` warning);
the fit then keeps the specification's width, since per-view corrections wider
than it trade the hand-eye transform against pose errors the arm should not
make (on the robot_cal_tools set, poses off by 0.35 deg by this estimate, the
estimated width moves the hand-eye rotation 1.6 deg from the board-based answer,
the specification's 0.6 deg).

On exact poses the corrections shrink at every iteration and the width falls
to where the data no longer resolve pose errors of that size
(:data:`~solver.refine.thresholds.POSE_PRIOR_RESOLVED_FRACTION`): the poses are as good
as exact; with real pose errors it settles at their size, which the result
reports as the estimated robot-pose error.

Frames: corrections as :mod:`solver.refine.model` applies them
(``pose[i].rx..rz`` rad, ``pose[i].tx..tz`` m).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from solver.refine import thresholds as rth
from solver.refine.jacobian import Objective
from solver.refine.layout import unpack
from solver.refine.model import BAData, BAModel
from solver.refine.optimiser import (
    BAOutcome,
    StageOptions,
    bundle_adjust,
    full_state,
    lm_stage,
)
from solver.refine.uncertainty import information_of, information_problem

_AXES = ("rx", "ry", "rz", "tx", "ty", "tz")
"""The names of one view's correction parameters (solver.refine.layout)."""


@dataclass(frozen=True)
class PriorUpdate:
    """One iteration's variance components of the two correction groups (rotation,
    translation): the widths, and each group's share of its redundancy (``r_k / n_k``:
    near 1 where the data resolve the corrections, near 0 where the prior decides)."""

    sigma_rad: float
    sigma_m: float
    resolved_rot: float
    resolved_trans: float

    @property
    def resolved(self) -> bool:
        """Whether the data resolve pose errors of either estimated width."""
        limit = rth.POSE_PRIOR_RESOLVED_FRACTION
        return self.resolved_rot >= limit or self.resolved_trans >= limit


def variance_components(outcome: BAOutcome) -> PriorUpdate | None:
    """The prior widths the fit's corrections support (Förstner's estimator, the
    module docstring); ``None`` when the fit has no corrections or no covariance."""
    model = outcome.objective.model
    corr = outcome.state.corrections
    if model.pose_sigma is None or corr is None:
        return None
    q_cc = _corrections_variance(outcome)
    if q_cc is None:
        return None
    scale = model.prior_scale_px
    widths, fractions = [], []
    for cols, sigma in ((slice(0, 3), model.pose_sigma[0]), (slice(3, 6), model.pose_sigma[1])):
        n = corr[:, cols].size
        r = float(n - (scale / sigma) ** 2 * q_cc[:, cols].sum())
        if not r > 0:
            return None
        widths.append(float(np.sqrt(np.sum(corr[:, cols] ** 2) / r)))
        fractions.append(r / n)
    return PriorUpdate(widths[0], widths[1], fractions[0], fractions[1])


def _corrections_variance(outcome: BAOutcome) -> np.ndarray | None:
    """The diagonal of ``Q = (J^T J)^-1`` over the corrections, ``(views, 6)`` (the
    scene points eliminated); ``None`` where the information gives no covariance
    (:func:`solver.refine.uncertainty.information_problem`)."""
    obj = outcome.objective
    S = information_of(obj, outcome.x)[0]
    if information_problem(S) is not None:
        return None
    try:
        Q = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    point = obj.layout.is_point_column()
    reduced = np.cumsum(~point) - 1  # each non-point column's index in S
    corr = reduced[obj.layout.blocks["corr"]]
    return np.diag(Q)[corr].reshape(-1, len(_AXES))


def _next_widths(
    update: PriorUpdate, old: tuple[float, float], cap: tuple[float, float]
) -> tuple[float, float]:
    """The widths of the next fit: the estimates, a shrinking step doubled (in the
    logarithm: towards a zero component the iteration only shrinks geometrically,
    and an overshoot is undone by the next estimate), at most ``cap``."""
    out = []
    for estimate, previous, most in zip((update.sigma_rad, update.sigma_m), old, cap, strict=True):
        step = np.log(max(estimate, 1e-300) / previous)
        if step < -np.log(2.0):
            step *= 2.0
        out.append(min(float(previous * np.exp(step)), most))
    return out[0], out[1]


def _update_fit(outcome: BAOutcome, widths: tuple[float, float]) -> BAOutcome:
    """The fit of ``outcome`` moved towards the minimum with the prior ``widths``: at
    most ``POSE_PRIOR_UPDATE_EVALUATIONS`` Levenberg-Marquardt evaluations of the
    linear loss from ``outcome.x`` on its inlier data, its prior pixel scale kept
    (the widths change the prior rows' weights only, so the layout and the
    reference are the outcome's). Enough for the next variance components; the
    converged fit at the final widths is :func:`bundle_adjust`'s."""
    obj = outcome.objective
    model = replace(obj.model, pose_sigma=widths)
    objective = Objective(obj.data, model, obj.ref)
    x, report = lm_stage(objective, outcome.x, "linear", 1.0, rth.POSE_PRIOR_UPDATE_EVALUATIONS)
    state = unpack(x, objective.layout, objective.ref)
    points_all = outcome.points_all
    if points_all is not None and state.points_base is not None:
        points_all = points_all.copy()
        points_all[outcome.point_index] = state.points_base
    return replace(
        outcome,
        state=state,
        x=x,
        objective=objective,
        stages=[*outcome.stages, report],
        points_all=points_all,
    )


def estimate_pose_prior(
    data: BAData, model: BAModel, outcome: BAOutcome, robust: bool, opts: StageOptions
) -> tuple[BAOutcome, BAModel, dict[str, Any]]:
    """Iterate the widths of :func:`variance_components` until they change by less
    than ``POSE_PRIOR_TOLERANCE`` (at most ``POSE_PRIOR_ITERATIONS`` estimates), the
    fit between two estimates only updated (:func:`_update_fit`, a few
    evaluations: the widths and the fit converge jointly), then re-fit to
    convergence at the final widths. When the widths fall below what the data
    resolve (:attr:`PriorUpdate.resolved`), the poses are as good as exact for
    these data: the last fit takes them as exact. ``outcome`` is the fit with
    ``model``'s starting widths; ``robust`` and ``opts`` (jacobian, lsmr_tol,
    max_nfev) are passed to the final fit. Returns the last fit, its model, and
    what the estimation did (the estimated robot-pose error, per iteration)."""
    assert model.pose_sigma is not None
    history: list[dict[str, float]] = []
    converged = exact = False
    widths = cap = model.pose_sigma
    fitted, current = outcome, outcome  # the last converged fit; the last update
    update = None
    for _ in range(rth.POSE_PRIOR_ITERATIONS):
        update = variance_components(current)
        if update is None:
            break
        widths = _next_widths(update, model.pose_sigma, cap)
        history.append(
            {
                "sigma_deg": float(np.degrees(update.sigma_rad)),
                "sigma_mm": 1000.0 * update.sigma_m,
                "resolved_rot": update.resolved_rot,
                "resolved_trans": update.resolved_trans,
            }
        )
        exact = not update.resolved or min(update.sigma_rad, update.sigma_m) <= 0
        old = model.pose_sigma
        if exact or max(
            abs(np.log(widths[0] / old[0])), abs(np.log(widths[1] / old[1]))
        ) < np.log1p(rth.POSE_PRIOR_TOLERANCE):
            converged = True
            break
        current, model = _update_fit(current, widths), replace(model, pose_sigma=widths)
    if exact or current is not fitted:
        trial_model = replace(model, pose_sigma=None) if exact else model
        trial = bundle_adjust(data, trial_model, full_state(current), robust, *opts)
        if trial.converged:
            fitted, model = trial, trial_model
        else:
            converged = exact = False
            model = replace(model, pose_sigma=outcome.objective.model.pose_sigma)
    diag: dict[str, Any] = {
        "selected_by": "variance components (Förstner 1979; Koch 1999, 3.6.4)",
        "poses_exact": exact,
        "converged": converged,
        "iterations": history,
    }
    if exact:
        # below the data's resolution: the estimate is an upper bound
        diag["estimated_sigma_deg_below"] = float(np.degrees(widths[0]))
        diag["estimated_sigma_mm_below"] = 1000.0 * widths[1]
    elif update is not None:
        diag["estimated_sigma_deg"] = float(np.degrees(update.sigma_rad))
        diag["estimated_sigma_mm"] = 1000.0 * update.sigma_m
        # wider than the arm's specification: the fit keeps the specification
        diag["above_prior"] = bool(
            update.sigma_rad > cap[0] * rth.POSE_PRIOR_ABOVE_FACTOR
            or update.sigma_m > cap[1] * rth.POSE_PRIOR_ABOVE_FACTOR
        )
    return fitted, model, diag
