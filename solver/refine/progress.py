"""Progress of a refinement: what :func:`solver.refine.solve_refine` reports while it runs.

A long solve (30 views of a checkerboard, 50 views of a dense scene) takes
seconds; the ``progress`` callback of :func:`~solver.refine.solve_refine` is
called with a :class:`ProgressEvent` at each stage and at each accepted
Levenberg-Marquardt iteration, so that the service's event stream and the CLI
can show where the solve is. The callback must be cheap and must not raise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

Stage = Literal["start", "selection", "robust refit", "uncertainty"]
"""``start``: the closed-form initial values; ``selection``: the linear-loss fits
of the distortion models (and of the robot-pose prior's scale); ``robust
refit``: the robust loss and the refit without the mismatches; ``uncertainty``:
the covariance and the result document."""


@dataclass(frozen=True)
class ProgressEvent:
    """One report: the stage, and within a fit the iteration and its cost (``0.5 sum r^2``,
    px^2, or the robust cost)."""

    stage: Stage
    iteration: int | None = None
    cost: float | None = None
    detail: dict[str, Any] = field(default_factory=dict)


Progress = Callable[[ProgressEvent], None]
"""The callback's type."""
