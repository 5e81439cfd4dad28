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

Most sets are first asked whether the poses are exact at all
(:func:`exact_pose_test`): the exact-poses fit is made first, and at its minimum
the score test of a zero variance component (restricted maximum likelihood,
Patterson & Thompson 1971, "Recovery of inter-block information when block sizes
are unequal", Biometrika 58; one Fisher-scoring step from zero, i.e. MINQUE(0),
Rao 1971) estimates one scale ``t`` of the prior's shape ``Sigma = diag(s_rot^2,
s_trans^2)`` per view, with the pixel noise ``sigma^2`` as a second component:

    u_t = (g^T Sigma g / sigma^4 - tr(Sigma D) / sigma^2) / 2,
    u_0 = (r^T r / sigma^4 - (n - p) / sigma^2) / 2,
    I_tt = tr(Sigma D Sigma D) / (2 sigma^4),  I_0t = tr(Sigma D) / (2 sigma^4),
    I_00 = (n - p) / (2 sigma^4),              (t_hat, .) = I^-1 (u_t, u_0)

with ``g = B^T r`` the corrections' gradient and ``D = B^T (1 - H) B`` their
information, both with every other unknown eliminated (Schur complements of the
reduced system), ``n - p`` the exact fit's redundancy. Where ``t_hat`` is below
its own standard error (``POSE_EXACT_SCORE_Z``), or errors of its width are below
what the data resolve, the poses are taken as exact with that one fit; otherwise
the estimation below runs from the prior's width (:func:`fit_pose_prior`). The
test is first made as a screen at the exact-poses fit of the first distortion
model (which the fit with the prior makes anyway), with the richest model's
distortion terms eliminated as nuisance unknowns (Neyman's C(alpha) form: the
score at a point that is not their minimum, their gradient projected out), then
at the selected exact-poses fit itself. Measured (issue 14, seed 000's scenes and
bench/refine_speed.py's problems): exact poses are found exact on 14 of 14 seeds
and on the 12 x 132 and 30 x 476 benches, and pose errors of 0.005-0.2 deg are
never (z 30-500); the Jacobian evaluations of the default refine fall 57 -> 21
(12 x 132) and 51 -> 31 (30 x 476, exact 18 and 28), and with pose errors the
path and its answers are the iterated estimate's as before (one evaluation more).
Where the screen finds the poses exact, the selection goes on from the screen's fit
itself (no re-fit from its minimum), and the test at the selected fit and the next
distortion model's score test are taken from the screen's reduced system when that
fit is the screen's: the default refine then costs the exact-poses fit and one
Jacobian of the corrections (12 x 132: 17 Jacobian and 18 residual evaluations, the
exact-poses refine 16 and 18; before 20 / 23).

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
from solver.refine.distortion import (
    DISTORTION_MODELS,
    ReducedSystem,
    _with_dist,
    fit_model,
    reduced_system_at,
)
from solver.refine.jacobian import Objective
from solver.refine.layout import make_reference, pack, unpack
from solver.refine.model import BAData, BAModel, BAState
from solver.refine.optimiser import (
    BAOutcome,
    Engine,
    JacobianKind,
    StageOptions,
    bundle_adjust,
    full_state,
    lm_stage,
    recentred,
)
from solver.refine.progress import Progress
from solver.refine.uncertainty import information_of, information_problem

_AXES = ("rx", "ry", "rz", "tx", "ty", "tz")
"""The names of one view's correction parameters (solver.refine.layout)."""

POSE_EXACT_SCORE_Z = 1.0
"""The score test of the poses being exact (:func:`exact_pose_test`) takes them as
exact when the estimated scale of the pose-error component is below this many of
its own standard errors (issue 14: below its own uncertainty). On seed 000's
synthetic scenes (12 views, 132 points, 0.5 px) the statistic is -0.6 to 1.2 with
exact poses (12 seeds; about one set in six goes on to the iterated estimate,
which then decides as before) and 16-240 with UR-level pose errors (0.05 deg,
0.5 mm; 8 seeds) or a third of them (4 seeds): it has the power to spare."""


@dataclass(frozen=True)
class ExactPoseTest:
    """The score test at the exact-poses fit: the estimated scale ``t`` of the prior's
    shape (``t = 1``: errors as wide as the arm's specification), its standard error,
    the widths its upper bound ``t + sigma_t`` gives (``(rad, m)``), and each
    correction group's share of its redundancy at the estimate (``r_k / n_k`` of
    :class:`PriorUpdate`, rotation and translation)."""

    scale: float
    scale_sigma: float
    widths_below: tuple[float, float]
    resolved: tuple[float, float]

    @property
    def z(self) -> float:
        return self.scale / self.scale_sigma

    @property
    def exact(self) -> bool:
        """The estimate below its own uncertainty, or pose errors of its width too small
        for the data to resolve (the iterated estimate's own stopping rule,
        :data:`~solver.refine.thresholds.POSE_PRIOR_RESOLVED_FRACTION`)."""
        unresolved = max(self.resolved) < rth.POSE_PRIOR_RESOLVED_FRACTION
        return self.z < POSE_EXACT_SCORE_Z or unresolved


@dataclass(frozen=True)
class _ScoreSystem:
    """The reduced system (:class:`~solver.refine.distortion.ReducedSystem`) of an
    exact-poses fit with the corrections added at zero, in pixels, where the
    corrections and the nuisance distortion terms (those the fit did not estimate)
    sit in it, and the prior rows' weights."""

    system: ReducedSystem
    corr: np.ndarray
    nuisance: np.ndarray
    nested: bool  # the fit's own distortion terms among the system's: it holds the fit's test
    w: np.ndarray


def _score_system(
    outcome: BAOutcome, shape: tuple[float, float], dist_terms: tuple[str, ...] | None
) -> _ScoreSystem:
    """:class:`_ScoreSystem` at the exact-poses ``outcome`` for errors of ``shape``, with the
    model's distortion ``dist_terms`` when given (the fit's own at zero where it had
    none; :func:`_corrections_score`)."""
    exact = outcome.objective
    data = exact.data
    state = replace(outcome.state, corrections=np.zeros((data.n_views, len(_AXES))))
    model = replace(exact.model, pose_sigma=shape, prior_scale_px=1.0)
    if dist_terms is not None:
        model = _with_dist(model, dist_terms)
    ref = make_reference(state, model)
    obj = Objective(data, model, ref)
    system = reduced_system_at(obj, pack(state, obj.layout, ref))
    reduced = np.cumsum(~obj.layout.is_point_column()) - 1
    extra, nested = [], True
    cameras = [("dist", exact.model.left, model.left)]
    if model.right is not None and exact.model.right is not None:
        cameras.append(("dist_r", exact.model.right, model.right))
    for block, own, spec in cameras:
        columns = reduced[obj.layout.blocks[block]]
        terms = zip(columns, spec.dist_terms, strict=True)
        extra += [i for i, t in terms if t not in own.dist_terms]
        nested &= set(own.dist_terms) <= set(spec.dist_terms)
    corr = reduced[obj.layout.blocks["corr"]]
    return _ScoreSystem(system, corr, np.array(extra, dtype=int), nested, obj.prior_weights())


def _corrections_score(
    system: _ScoreSystem, with_nuisance: bool = True
) -> tuple[np.ndarray, np.ndarray, float, int, int] | None:
    """From ``system``: the corrections' whitened gradient ``Sigma^1/2 B^T r`` and
    information ``Sigma^1/2 D Sigma^1/2`` (pixels; every other unknown eliminated), the
    residual sum of squares, the pixel residuals' and the exact model's unknowns'
    counts; ``None`` where the reduced system cannot be solved. With the nuisance
    distortion terms (``with_nuisance``), their gradient is eliminated with the other
    unknowns and their predicted drop taken from the sum of squares, the score test at
    a fit that is not the minimum over them (Neyman's C(alpha) test: to first order the
    test at the richer model's minimum); without them, the test of the fit's own model
    (the same system with their rows and columns left out)."""
    keep = np.ones(len(system.system.S), dtype=bool)
    if not with_nuisance:
        keep[system.nuisance] = False
    index = np.cumsum(keep) - 1  # position in the kept system
    S, rhs = system.system.S[np.ix_(keep, keep)], system.system.rhs[keep]
    if information_problem(S) is not None:
        return None
    c = index[system.corr]
    o = np.setdiff1d(np.arange(len(S)), c)
    w = system.w  # the prior's rows: 1 / width, taken out of S (a random effect)
    S_cc = S[np.ix_(c, c)] - np.diag(w**2)
    try:
        X = np.linalg.solve(S[np.ix_(o, o)], np.column_stack([S[np.ix_(o, c)], rhs[o]]))
    except np.linalg.LinAlgError:
        return None
    D = S_cc - S[np.ix_(c, o)] @ X[:, :-1]
    g = rhs[c] - S[np.ix_(c, o)] @ X[:, -1]
    rss = system.system.rss - float(rhs[o] @ X[:, -1])  # the other unknowns' step taken
    size = system.system.size - (0 if with_nuisance else len(system.nuisance))
    return g / w, D / np.outer(w, w), rss, system.system.n, size - len(c)


def exact_pose_test(
    outcome: BAOutcome,
    shape: tuple[float, float],
    dist_terms: tuple[str, ...] | None = None,
    system: _ScoreSystem | None = None,
) -> ExactPoseTest | None:
    """The score test of a zero pose-error component at the exact-poses fit
    ``outcome`` (the module docstring), for errors of the prior's ``shape`` (``(rad,
    m)``), with the distortion ``dist_terms`` as nuisance unknowns when given
    (:func:`_corrections_score`); ``None`` where it cannot be computed (then the
    iterated estimate decides). ``system``: the :class:`_ScoreSystem` already made at
    ``outcome`` (with more distortion terms, left out here unless ``dist_terms``)."""
    if system is None:
        system = _score_system(outcome, shape, dist_terms)
    return _score_test(system, shape, with_nuisance=dist_terms is not None)


def _score_test(
    system: _ScoreSystem, shape: tuple[float, float], with_nuisance: bool
) -> ExactPoseTest | None:
    """:func:`exact_pose_test` from its reduced ``system``."""
    score = _corrections_score(system, with_nuisance)
    if score is None:
        return None
    g, D, rss, n, p = score
    redundancy = n - p
    if redundancy <= 0 or not rss > 0:
        return None
    s2 = rss / redundancy  # the pixel noise's own component, unbiased with exact poses
    tr = float(np.trace(D))
    u = 0.5 * np.array([float(g @ g) / s2**2 - tr / s2, rss / s2**2 - redundancy / s2])
    info = 0.5 * np.array([[float(np.sum(D * D)), tr], [tr, redundancy]]) / s2**2
    try:
        Q = np.linalg.inv(info)
    except np.linalg.LinAlgError:
        return None
    scale, sigma = float((Q @ u)[0]), float(np.sqrt(Q[0, 0])) if Q[0, 0] > 0 else 0.0
    if not (np.isfinite(scale) and sigma > 0):
        return None
    bound = np.sqrt(max(scale, 0.0) + sigma)
    resolved = _resolved_shares(D, max(scale, 0.0))
    return ExactPoseTest(scale, sigma, (shape[0] * bound, shape[1] * bound), resolved)


def _resolved_shares(D: np.ndarray, scale: float) -> tuple[float, float]:
    """The rotation and translation groups' shares of their redundancy with the prior
    at ``scale`` times its shape: ``1 - mean diag((1 + t D)^-1)`` over each group
    (``D`` whitened by the shape, :func:`_corrections_score`)."""
    lam, V = np.linalg.eigh(D)
    kept = (V**2) @ (1.0 / (1.0 + scale * np.clip(lam, 0.0, None)))
    rot = np.arange(len(D)) % len(_AXES) < 3
    return float(1.0 - kept[rot].mean()), float(1.0 - kept[~rot].mean())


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


def fit_pose_prior(
    data: BAData,
    model: BAModel,
    initial: BAState,
    distortion: str,
    robust: bool,
    fit: tuple[JacobianKind, float, int, Engine, Progress | None],
) -> tuple[BAOutcome, BAModel, dict[str, Any], dict[str, Any] | None]:
    """The default refinement's fit (:func:`solver.refine.distortion.fit_model`'s
    arguments, ``fit`` its jacobian, lsmr_tol, max_nfev, engine and progress;
    ``model`` with the prior's starting widths).

    The fit with the prior starts with a fit of the first distortion model with the
    poses exact (:func:`solver.refine.optimiser.bundle_adjust`'s prior scale); made
    here, it screens the poses (:func:`exact_pose_test` with the richest distortion
    model's terms). Where the screen finds them exact, the exact-poses fit goes on
    from it, and the test at its minimum decides; where either does not, the fit
    with the prior and :func:`estimate_pose_prior` as before (from that first fit,
    which it would make itself, or from ``initial`` after an exact-poses fit).
    Returns the fit, its model, the distortion selection's and the pose prior's
    diagnostics (``None`` when no estimate was made: the fit with the prior failed)."""
    assert model.pose_sigma is not None
    how = (robust, *fit)
    first, richest = _first_and_richest(model, distortion)
    if first is None or initial.corrections is not None:
        # an unknown model (fit_model refuses it), or a start that brings corrections
        # (the prior's fit then makes no exact-poses fit): no screen
        outcome, fitted, ddiag = fit_model(data, model, initial, distortion, *how)
        return _estimated(data, outcome, fitted, ddiag, None, robust, how[1:5])
    exact_model = replace(model, pose_sigma=None)
    screen_fit = bundle_adjust(data, replace(first, pose_sigma=None), initial, False, *how[1:])
    system = _score_system(screen_fit, model.pose_sigma, richest) if screen_fit.converged else None
    screen = None if system is None else _score_test(system, model.pose_sigma, richest is not None)
    start, test = initial, None
    if screen is not None and screen.exact:
        # the first model's exact-poses fit is the screen's: the selection goes on from it
        # (its rotations referred to its solution, as a fit started there has them)
        first_fit = recentred(screen_fit)
        known = None if system is None else system.system
        outcome, fitted, ddiag = fit_model(
            data, exact_model, initial, distortion, *how, first_fit=first_fit, first_system=known
        )
        if outcome.converged:
            # where the selection ended at the screen's fit, its system holds the test
            same = outcome.objective is first_fit.objective and outcome.x is first_fit.x
            known = system if same and system is not None and system.nested else None
            test = exact_pose_test(outcome, model.pose_sigma, system=known)
        if test is not None and test.exact:
            return outcome, fitted, ddiag, _exact_by_test(test)
    elif screen_fit.converged:
        # the prior's fit would start with this very fit: start it from there
        start = replace(screen_fit.state, corrections=np.zeros((data.n_views, len(_AXES))))
    outcome, fitted, ddiag = fit_model(data, model, start, distortion, *how)
    if start is not initial:
        _began_with(outcome, fitted, first, screen_fit)
    return _estimated(data, outcome, fitted, ddiag, test or screen, robust, how[1:5])


def _began_with(outcome: BAOutcome, fitted: BAModel, first: BAModel, screen: BAOutcome) -> None:
    """The screen's fit listed first in the stages of ``outcome`` when that fit went on
    from it (its distortion model is the first one)."""
    if fitted.left.dist_terms == first.left.dist_terms:
        outcome.stages.insert(0, screen.stages[0])


def _estimated(
    data: BAData,
    outcome: BAOutcome,
    model: BAModel,
    ddiag: dict[str, Any],
    test: ExactPoseTest | None,
    robust: bool,
    opts: tuple[Any, ...],
) -> tuple[BAOutcome, BAModel, dict[str, Any], dict[str, Any] | None]:
    """The fit with the prior ``outcome`` followed by :func:`estimate_pose_prior` (none
    when it failed), the score ``test`` that sent it there in the diagnostics."""
    if not outcome.converged:
        return outcome, model, ddiag, None
    outcome, model, pdiag = estimate_pose_prior(data, model, outcome, robust, opts)
    if test is not None:
        pdiag["score_test"] = _test_diag(test)
    return outcome, model, ddiag, pdiag


def _first_and_richest(
    model: BAModel, distortion: str
) -> tuple[BAModel | None, tuple[str, ...] | None]:
    """The model :func:`~solver.refine.distortion.fit_model` fits first for
    ``distortion`` (``None`` for a name it refuses), and the distortion terms of the
    richest it may choose (``None``: the first is the only one)."""
    if model.left.fixed_intrinsics:
        return model, None  # a known camera
    if distortion not in (*DISTORTION_MODELS, "auto"):
        return None, None
    if distortion != "auto":
        return _with_dist(model, DISTORTION_MODELS[distortion]), None
    names = rth.DISTORTION_AUTO_CANDIDATES
    return _with_dist(model, DISTORTION_MODELS[names[0]]), DISTORTION_MODELS[names[-1]]


def _test_diag(test: ExactPoseTest) -> dict[str, float]:
    return {
        "scale": test.scale,
        "scale_sigma": test.scale_sigma,
        "z": test.z,
        "resolved_rot": test.resolved[0],
        "resolved_trans": test.resolved[1],
    }


def _exact_by_test(test: ExactPoseTest) -> dict[str, Any]:
    """The diagnostics of poses the score test found exact (the upper bound of its
    estimate as the widths the error is below)."""
    return {
        "selected_by": "score test of the variance component at the exact-poses fit "
        "(Patterson & Thompson 1971; Rao 1971)",
        "poses_exact": True,
        "converged": True,
        "iterations": [],
        "score_test": _test_diag(test),
        "estimated_sigma_deg_below": float(np.degrees(test.widths_below[0])),
        "estimated_sigma_mm_below": 1000.0 * test.widths_below[1],
    }
