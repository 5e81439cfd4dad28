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
    """``auto``: the closed form that fits the rig, then the perspective refinement
    (``refine`` picks the closed form itself); a stereo rig without the
    refinement's stereo support gets the stereo closed form alone."""
    if obs.rig == "stereo":
        return "stereo" if "stereo" in METHODS else "refine"
    return "refine"


def solve(obs: Observations, method: str = "auto", **options: Any) -> dict[str, Any]:
    """Run ``method`` (or the one ``auto`` picks) on ``obs``."""
    name = pick_auto_method(obs) if method == "auto" else method
    if name not in METHODS:
        raise KeyError(f"unknown method {method!r}; known: {sorted(METHODS)} or 'auto'")
    return METHODS[name](obs, **options)
