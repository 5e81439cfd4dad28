"""The distortion model of the refinement, chosen by the Bayesian information criterion.

:func:`fit_model` fits the candidates of
``thresholds.DISTORTION_AUTO_CANDIDATES`` from the simplest up, each from the
previous one's minimum, stopping when the score (Lagrange multiplier) test
:func:`predicted_bic_gain` says the richer model would not be chosen; the BIC
is compared on the observations every fit keeps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from solver.refine import thresholds as rth
from solver.refine.jacobian import Objective
from solver.refine.layout import Layout, make_reference, pack
from solver.refine.model import BAData, BAModel, BAState
from solver.refine.optimiser import (
    BAOutcome,
    Engine,
    JacobianKind,
    bundle_adjust,
    conform,
    full_state,
    inlier_mask,
    outcome_pixel_residuals,
)
from solver.refine.progress import Progress
from solver.refine.schur import normal_equations, reduced_system
from solver.refine.uncertainty import information_problem

DISTORTION_MODELS: dict[str, tuple[str, ...]] = {
    "none": (),
    "radial": ("k1", "k2"),
    "full": ("k1", "k2", "p1", "p2"),
    "full_k3": ("k1", "k2", "p1", "p2", "k3"),
}
"""Named sets of estimated distortion coefficients; ``auto`` picks among
``thresholds.DISTORTION_AUTO_CANDIDATES`` by the Bayesian information
criterion."""


@dataclass(frozen=True)
class ReducedSystem:
    """The undamped reduced system of a fit's objective at a point (scene points
    eliminated, :func:`solver.refine.schur.reduced_system`): ``S``, its right-hand side,
    the names of its unknowns (:class:`~solver.refine.layout.Layout`'s), the pixel
    residuals' sum of squares and count, the sum of squares of all residuals (the
    robot-pose prior's rows included), and the count of all unknowns (points
    included). Its rows and columns of a subset of the unknowns are the reduced system
    of the model without the others (held at their values), at the same point."""

    S: np.ndarray
    rhs: np.ndarray
    names: list[str]
    rss: float
    n: int
    rss_all: float
    size: int

    def select(self, names: list[str]) -> tuple[np.ndarray, np.ndarray] | None:
        """``S`` and the right-hand side over ``names`` (``None`` unless all are here)."""
        position = {n: i for i, n in enumerate(self.names)}
        if any(n not in position for n in names):
            return None
        idx = np.array([position[n] for n in names], dtype=int)
        return self.S[np.ix_(idx, idx)], self.rhs[idx]


def _reduced_names(layout: Layout) -> list[str]:
    return [n for n, p in zip(layout.names, layout.is_point_column(), strict=True) if not p]


def reduced_system_at(obj: Objective, x: np.ndarray) -> ReducedSystem:
    """:class:`ReducedSystem` of ``obj`` at ``x`` (one Jacobian evaluation)."""
    r, groups = obj.blocks(x)
    S, rhs, _, _ = reduced_system(normal_equations(obj, r, groups))
    r_px = r[: obj.n_pixel_residuals]
    names = _reduced_names(obj.layout)
    rss = float(r_px @ r_px)
    return ReducedSystem(S, rhs, names, rss, len(r_px), float(r @ r), obj.layout.size)


def _with_dist(model: BAModel, terms: tuple[str, ...]) -> BAModel:
    right = None if model.right is None else replace(model.right, dist_terms=terms)
    return replace(model, left=replace(model.left, dist_terms=terms), right=right)


def _bic(rss: float, m: int, p: int) -> float:
    rss = max(rss, m * rth.EXACT_RSS_FLOOR_PX**2)
    return float(m * np.log(rss / m) + p * np.log(m))


def fit_model(
    data: BAData,
    model: BAModel,
    initial: BAState,
    distortion: str = "auto",
    robust: bool = True,
    jacobian: JacobianKind = "analytic",
    lsmr_tol: float = rth.LSMR_TOL,
    max_nfev: int = rth.MAX_EVALUATIONS,
    engine: Engine = "schur",
    progress: Progress | None = None,
    first_fit: BAOutcome | None = None,
    first_system: ReducedSystem | None = None,
) -> tuple[BAOutcome, BAModel, dict[str, Any]]:
    """The bundle adjustment with the distortion model chosen (``distortion``: a
    key of :data:`DISTORTION_MODELS` or ``auto``; not used when the camera is known).
    ``first_fit``: the linear-loss fit of the first model already made
    (:func:`~solver.refine.optimiser.bundle_adjust`'s ``linear``), which that model's
    fit goes on from; ``first_system``: a :class:`ReducedSystem` at that fit's solution
    with more unknowns, from which the score test of the next model is taken when that
    fit is the first model's answer."""
    how = (engine, progress)
    if model.left.fixed_intrinsics:
        out = bundle_adjust(
            data, model, initial, robust, jacobian, lsmr_tol, max_nfev, *how, first_fit
        )
        return out, model, {"model": "given", "selected_by": "known camera"}
    if distortion != "auto":
        if distortion not in DISTORTION_MODELS:
            raise ValueError(
                f"distortion: expected one of {[*DISTORTION_MODELS, 'auto']}, got {distortion!r}"
            )
        model = _with_dist(model, DISTORTION_MODELS[distortion])
        out = bundle_adjust(
            data, model, initial, robust, jacobian, lsmr_tol, max_nfev, *how, first_fit
        )
        return out, model, {"model": distortion, "selected_by": "option"}
    fits: list[tuple[str, BAOutcome, BAModel]] = []
    start = initial
    score: dict[str, float] = {}
    for name in rth.DISTORTION_AUTO_CANDIDATES:
        m = _with_dist(model, DISTORTION_MODELS[name])
        if fits:
            at_first = first_fit is not None and fits[-1][1].x is first_fit.x
            known = first_system if len(fits) == 1 and at_first else None
            score[name] = predicted_bic_gain(fits[-1][1], m, known)
            if score[name] <= rth.DISTORTION_BIC_MARGIN:
                break  # the score test says the richer model would not be chosen
        linear = None if fits else first_fit
        o = bundle_adjust(data, m, start, robust, jacobian, lsmr_tol, max_nfev, *how, linear)
        if not o.converged:
            if not fits:
                return o, m, {"model": name, "selected_by": "auto: the first fit failed"}
            break
        fits.append((name, o, m))
        start = full_state(o)  # the next, richer model starts from this one
    # compare on the observations every fit keeps, each with all of its parameters
    common = np.logical_and.reduce([inlier_mask(o) for _, o, _ in fits])
    m_res = 2 * int(common.sum())
    bic, rms = {}, {}
    for name, o, m in fits:
        r = outcome_pixel_residuals(o, data, m)[common]
        bic[name] = _bic(float(np.sum(r**2)), m_res, o.objective.layout.size)
        rms[name] = float(np.sqrt(np.mean(np.sum(r**2, axis=1)))) if len(r) else None
    best = 0
    for k in range(1, len(fits)):
        if bic[fits[k][0]] < bic[fits[best][0]] - rth.DISTORTION_BIC_MARGIN:
            best = k
    name, o, m = fits[best]
    diag = {"model": name, "selected_by": "auto (BIC)", "bic": bic, "rms_px": rms}
    diag["predicted_bic_gain"] = score
    return o, m, diag


def predicted_bic_gain(
    previous: BAOutcome, richer: BAModel, known: ReducedSystem | None = None
) -> float:
    """The score (Lagrange multiplier) test for a richer model at the previous
    model's minimum: one Gauss-Newton step's predicted drop of the residual sum
    of squares, ``g^T (J^T J)^-1 g`` with ``g = J^T r`` (the scene points
    eliminated by the Schur complement), turned into the BIC gain
    ``m log(RSS / (RSS - drop)) - (extra parameters) log m``. Positive: the
    richer model is worth fitting. ``known``: a :class:`ReducedSystem` at the previous
    model's minimum holding the richer model's unknowns (taken from it, no evaluation)."""
    state, data = previous.state, previous.data
    richer = replace(richer, prior_scale_px=previous.objective.model.prior_scale_px)
    sub = None
    if known is not None:
        layout = Layout(data, richer)
        sub = known.select(_reduced_names(layout))
    if sub is not None and known is not None:
        S, rhs = sub
        system = replace(known, S=S, rhs=rhs, size=layout.size)
    else:
        ref = make_reference(state, richer)
        obj = Objective(data, richer, ref)
        system = reduced_system_at(obj, pack(conform(state, richer), obj.layout, ref))
    # g_g - H_gp H_pp^-1 g_p is minus the undamped reduced system's right-hand side
    S, rhs = system.S, system.rhs
    if information_problem(S) is not None:
        return float("inf")  # cannot tell: fit it
    g_g = -rhs
    try:
        drop = float(g_g @ np.linalg.solve(S, g_g))
    except np.linalg.LinAlgError:
        return float("inf")  # cannot tell: fit it
    if not np.isfinite(drop):
        return float("inf")
    m_res = system.n
    rss = max(system.rss_all, m_res * rth.EXACT_RSS_FLOOR_PX**2)
    drop = min(max(drop, 0.0), rss * (1 - 1e-12))
    extra = system.size - previous.objective.layout.size
    return float(m_res * np.log(rss / (rss - drop)) - extra * np.log(m_res))
