"""The registry of solver methods: name -> function(observations, **options) -> result.

Every method takes parsed :class:`~solver.observations.Observations` and
keyword options, and returns a ``motioncal.result/1`` document
(:mod:`solver.result`). The CLI and the HTTP service dispatch through here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from solver.affine import solve_affine
from solver.observations import Observations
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
    """``auto``: the closed form that fits the rig, then the perspective refinement.

    ``refine`` starts from the closed form of the rig: seed 000's for a mono
    rig (or :mod:`solver.initialise` where it refuses), seed 001's ``K``, ``K'``
    for a stereo rig. A stereo rig without robot poses (they are optional for
    it) cannot be refined with known motions: it gets seed 001's closed form.
    """
    if obs.rig == "stereo" and any(view.tcp_pose is None for view in obs.views):
        return "stereo"
    return "refine"


def solve(obs: Observations, method: str = "auto", **options: Any) -> dict[str, Any]:
    """Run ``method`` (or the one ``auto`` picks) on ``obs``."""
    name = pick_auto_method(obs) if method == "auto" else method
    if name not in METHODS:
        raise KeyError(f"unknown method {method!r}; known: {sorted(METHODS)} or 'auto'")
    return METHODS[name](obs, **options)
