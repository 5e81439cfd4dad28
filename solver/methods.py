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

    A mono rig gets ``refine`` (which starts from seed 000's closed form, or
    from :mod:`solver.initialise` where that refuses). A stereo rig keeps seed
    001's closed form alone for now: ``refine`` does refine a stereo rig that
    has robot poses (starting from seed 001's ``K``, ``K'``), but the stereo
    method's own tests and CLI options still expect ``auto`` to mean it.
    """
    if obs.rig == "stereo":
        return "stereo"
    return "refine"


def solve(obs: Observations, method: str = "auto", **options: Any) -> dict[str, Any]:
    """Run ``method`` (or the one ``auto`` picks) on ``obs``."""
    name = pick_auto_method(obs) if method == "auto" else method
    if name not in METHODS:
        raise KeyError(f"unknown method {method!r}; known: {sorted(METHODS)} or 'auto'")
    return METHODS[name](obs, **options)
