"""The registry of solver methods: name -> function(observations, **options) -> result.

Every method takes parsed :class:`~solver.documents.observations.Observations`
and keyword options, and returns a ``motioncal.result/1`` document
(:mod:`solver.documents.result`). The CLI and the HTTP service dispatch through here:
``auto`` is resolved here (:func:`resolve_method`), once per solve, and the
options a method takes are told apart from those it does not here
(:func:`method_options`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

from solver.affine import solve_affine
from solver.documents.observations import Observations
from solver.eye_to_hand import FIXED, solve_fixed
from solver.refine import solve_refine
from solver.stereo import solve_stereo
from solver.target import solve_target

SolveFunction = Callable[..., dict[str, Any]]

METHODS: dict[str, SolveFunction] = {
    "affine": solve_affine,
    "refine": solve_refine,
    "stereo": solve_stereo,
    "target": solve_target,
}


def pick_auto_method(obs: Observations) -> str:
    """``auto``: the method that uses what the observations carry.

    A known board (``target``) in the observations: the target method (its
    geometry is metric information the target-free path would throw away).
    Otherwise the closed form that fits the rig, then the perspective refinement:
    ``refine`` starts from the closed form of the rig: seed 000's for a mono
    rig (or :mod:`solver.refine.initialise` where it refuses), seed 001's ``K``, ``K'``
    for a stereo rig. A stereo rig without robot poses (they are optional for
    it) cannot be refined with known motions: it gets seed 001's closed form.
    """
    if obs.target is not None:
        return "target"
    if obs.rig == "stereo" and any(view.tcp_pose is None for view in obs.views):
        return "stereo"
    return "refine"


def resolve_method(obs: Observations, method: str = "auto") -> str:
    """The registered method ``method`` names (``auto``: :func:`pick_auto_method`)."""
    name = pick_auto_method(obs) if method == "auto" else method
    if name not in METHODS:
        raise KeyError(f"unknown method {method!r}; known: {sorted(METHODS)} or 'auto'")
    return name


def method_options(name: str, obs: Observations, **options: Any) -> dict[str, Any]:
    """Of ``options``, those the registered method ``name`` takes for ``obs``: its own
    keyword parameters (``eq10`` is the affine closed form's, which the refinement
    starts from), and, for a method that passes the rest on to seed 001's closed form
    (the refinement of a stereo rig), the closed form's (``formula``, ``F``). A mono
    rig's refinement has no use for those."""
    params = inspect.signature(METHODS[name]).parameters
    passes_on = obs.rig == "stereo" and any(p.kind is p.VAR_KEYWORD for p in params.values())
    closed_form = inspect.signature(solve_stereo).parameters if passes_on else {}
    return {k: v for k, v in options.items() if k in params or k in closed_form}


def run_method(name: str, obs: Observations, **options: Any) -> dict[str, Any]:
    """Run the registered method ``name`` on ``obs``; a fixed camera's observations
    (``mount: "fixed"``) through the eye-to-hand adapter (:mod:`solver.eye_to_hand`)."""
    if obs.mount == FIXED:
        return solve_fixed(METHODS[name], obs, **options)
    return METHODS[name](obs, **options)


def solve(obs: Observations, method: str = "auto", **options: Any) -> dict[str, Any]:
    """Run ``method`` (or the one ``auto`` picks) on ``obs``."""
    return run_method(resolve_method(obs, method), obs, **options)
