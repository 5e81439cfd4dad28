"""The refinement's progress (:mod:`solver.refine.progress`) as events a person can follow.

:func:`solver.refine.solve_refine` calls its ``progress`` callback at each stage
(start, selection, robust refit, uncertainty) and at every accepted
Levenberg-Marquardt iteration: hundreds of calls in a long solve. The job's event
stream (the page, ``calibrate --server``) and the CLI need to see where a long solve
is, not every iteration: :class:`SolveProgress` passes every change of stage and at
most one iteration per :data:`SOLVE_PROGRESS_INTERVAL_S`, as ``solve_progress``
events (``refine_stage``, ``iteration``, ``cost``, ``distortion``).
:func:`solve_reporting` runs a method with it when the method reports progress
(the closed forms do not: they take milliseconds).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from solver.documents.observations import Observations
from solver.methods import method_options, resolve_method, run_method
from solver.refine import ProgressEvent

SOLVE_PROGRESS_INTERVAL_S = 0.5
"""Fewest seconds between two iteration events of one stage. The default refine of a
30 x 476 problem runs about 2.5 s and a hundred iterations (bench/refine.py, issue 14):
this keeps its stream to a handful of events while a person still sees it move."""

EventSink = Callable[[dict[str, Any]], None]


class SolveProgress:
    """A ``progress`` callback for :func:`~solver.refine.solve_refine` that hands
    ``sink`` a ``solve_progress`` event at every new stage and at most one iteration
    per ``interval_s``; ``passed`` and ``dropped`` count them."""

    def __init__(
        self,
        sink: EventSink,
        interval_s: float = SOLVE_PROGRESS_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.sink, self.interval_s, self.clock = sink, interval_s, clock
        self.passed = self.dropped = 0
        self._stage: str | None = None
        self._last = -float("inf")

    def __call__(self, event: ProgressEvent) -> None:
        now = self.clock()
        if event.stage == self._stage and now - self._last < self.interval_s:
            self.dropped += 1
            return
        self._stage, self._last = event.stage, now
        self.passed += 1
        fields: dict[str, Any] = {"type": "solve_progress", "refine_stage": event.stage}
        if event.iteration is not None:
            fields["iteration"] = int(event.iteration)
        if event.cost is not None:
            fields["cost"] = float(event.cost)
        if "distortion" in event.detail:
            fields["distortion"] = list(event.detail["distortion"])
        self.sink(fields)


def solve_reporting(
    obs: Observations,
    method: str,
    sink: EventSink | None,
    given: dict[str, Any] | None = None,
    **options: Any,
) -> dict[str, Any]:
    """``method`` (``auto`` resolved) on ``obs`` with the ``options`` it takes, plus
    ``given`` as they are (a factory start, :mod:`service.factory_request`); a fixed
    camera's through the eye-to-hand adapter (:func:`solver.methods.run_method`). Its
    progress, when it reports any, to ``sink`` through :class:`SolveProgress`."""
    name = resolve_method(obs, method)
    if sink is not None:
        options["progress"] = SolveProgress(sink)
    return run_method(name, obs, **method_options(name, obs, **options), **(given or {}))
