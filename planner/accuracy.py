"""The fewest views that reach an accuracy: the planner run for several view counts.

A request with ``accuracy`` (:class:`~solver.documents.plan_request.PlanAccuracy`: the
1-sigma asked of the hand-eye rotation, the camera centre in the TCP frame and fx)
asks for the plan with the fewest views whose predicted 1-sigma, the refinement's
Cramér-Rao bound on the planned poses (:mod:`planner.bound`), all reach it, and whose
other checks pass. :func:`fewest_views` plans for a view count, reads the plan's
bound, and searches the count: the bound falls about as ``n^-0.4`` with ``n`` views
(:data:`~planner.margins.ACCURACY_VIEWS_EXPONENT`), so the count that reaches it is
estimated from the worst figure's ratio to its goal, then bracketed and bisected
(:data:`~planner.margins.MAX_ACCURACY_PLANS` plans at most). When no view count up to
:data:`~solver.documents.plan_request.MAX_VIEWS` reaches it within the workspace, the
plan is the best one found, with the verdict :data:`ACCURACY_UNREACHABLE` and a reason
that says what it reaches.

Frames: as :mod:`planner.plan` (``T_base_tcp`` poses, the start first).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from planner import margins as mg
from planner.bound import accuracy_score, goal_of, worst_parameter
from planner.checks import VERDICT_ORDER, Plan
from solver.documents.plan_request import MAX_VIEWS, MIN_VIEWS, PlanRequest

ACCURACY_UNREACHABLE = VERDICT_ORDER[-1]
"""The verdict of an accuracy no plan within the workspace reaches."""

_UNITS = {"rotation_deg": "deg", "camera_centre_mm": "mm", "fx_pct": "%"}
_NAMES = {"rotation_deg": "the rotation", "camera_centre_mm": "the camera centre", "fx_pct": "fx"}


def figures_text(figures: dict[str, float]) -> str:
    """``0.05 deg, 0.3 mm, 0.07 %`` of a bound or a goal (the figures it has)."""
    return ", ".join(f"{figures[k]:.3g} {u}" for k, u in _UNITS.items() if k in figures)


def fewest_views(request: PlanRequest, plan_views: Callable[[PlanRequest], Plan]) -> Plan:
    """The plan of the fewest views that reaches ``request.accuracy`` (see the module
    docstring); ``plan_views`` plans a request for its ``n_views``. A start whose own
    plan fails (out of reach, scene out of view) is returned as that plan."""
    assert request.accuracy is not None
    goal = goal_of(request.accuracy)
    tried: dict[int, tuple[float, Plan]] = {}

    def attempt(n: int) -> float:
        if n not in tried:
            p = plan_views(replace(request, n_views=n))
            ratio = accuracy_score(p.predicted.get("refinement_bound"), goal)
            tried[n] = (ratio if p.verdict == "ok" else math.inf, p)
        return tried[n][0]

    lo, hi = MIN_VIEWS - 1, None  # the largest count known short of the goal, the smallest reaching
    n = min(max(request.n_views, MIN_VIEWS), MAX_VIEWS)
    while len(tried) < mg.MAX_ACCURACY_PLANS:
        ratio = attempt(n)
        if ratio <= 1.0:
            hi = n if hi is None else min(hi, n)
        else:
            lo = max(lo, n)
        top = MAX_VIEWS if hi is None else hi - 1
        if lo >= top:
            break
        guess = math.ceil(n * ratio**mg.ACCURACY_VIEWS_EXPONENT) if math.isfinite(ratio) else 2 * n
        if hi is not None and not lo < guess < hi:
            guess = (lo + hi) // 2
        n = min(max(guess, lo + 1), top)
    if hi is not None:
        return _with_search(tried[hi][1], goal, tried, reached=True)
    return _unreachable(request, goal, tried)


def _unreachable(request: PlanRequest, goal: dict[str, float], tried: dict[int, Any]) -> Plan:
    """The best plan tried, with the verdict and a reason saying what it reaches; the
    start's own failure (no plan is ``ok``) is left as it is."""
    ok = {n: t for n, t in tried.items() if t[1].verdict == "ok"}
    if not ok:
        first = min(tried)
        return _with_search(tried[first][1], goal, tried, reached=False)
    n_best = min(ok, key=lambda n: (ok[n][0], n))
    best = ok[n_best][1]
    bound = best.predicted["refinement_bound"]
    worst = worst_parameter(bound, goal)
    best.verdict = ACCURACY_UNREACHABLE
    best.reasons.insert(
        0,
        f"{ACCURACY_UNREACHABLE}: no plan within the workspace reaches {figures_text(goal)} "
        f"at {request.noise_px:g} px; the best, {n_best} views (of {sorted(tried)} tried), "
        f"is predicted to reach {figures_text(bound)} ({_NAMES[worst]} the furthest, "
        f"{bound[worst] / goal[worst]:.2g}x its goal): ask for less, or for a larger or "
        "closer scene, or a wider workspace",
    )
    return _with_search(best, goal, tried, reached=False)


def _with_search(p: Plan, goal: dict[str, float], tried: dict[int, Any], reached: bool) -> Plan:
    p.predicted["accuracy"] = {
        "goal": goal,
        "reached": reached,
        "views": len(p.poses),
        "worst_ratio_by_views": {
            str(n): (None if math.isinf(t[0]) else t[0]) for n, t in sorted(tried.items())
        },
    }
    return p
