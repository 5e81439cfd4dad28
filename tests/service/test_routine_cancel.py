"""A cancel after the last view, on the simulated cell: the routine ends ``cancelled``.

Seen under load (tests/service/test_service_fleet.py): a cancel that arrived while
the routine was tracking or solving let the job succeed. Each cancel here is set by
the routine's own event at the stage (deterministic, no timer): the run ends
``cancelled`` at that stage, the arm made every planned move and no more, the
observations keep their points, and nothing is solved (no ``result.json``).
"""

from __future__ import annotations

import json
import threading
from pathlib import Path
from typing import Any

import pytest

from planner import Plan, plan
from service.calibration import plan_request_for
from service.routine import RoutineOutcome, run_routine
from sim_backend.arm import SimArm
from sim_backend.camera import SimCamera

N_VIEWS = 4


@pytest.fixture(scope="module")
def the_plan() -> Plan:
    arm = SimArm()
    planned = plan(plan_request_for(arm, SimCamera(arm), n_views=N_VIEWS))
    assert planned.verdict == "ok", planned.reasons
    return planned


def _run_cancelled_on(
    the_plan: Plan, job_dir: Path, when: Any
) -> tuple[RoutineOutcome, SimArm, list[dict[str, Any]]]:
    """The routine (refinement: it reports progress), cancelled by the first event for
    which ``when(event)`` holds."""
    arm = SimArm()
    cancel = threading.Event()
    events: list[dict[str, Any]] = []

    def on_event(event: dict[str, Any]) -> None:
        events.append(event)
        if when(event):
            cancel.set()

    out = run_routine(
        arm, SimCamera(arm), the_plan, job_dir, method="refine", on_event=on_event, cancel=cancel
    )
    return out, arm, events


def _kept_points(job_dir: Path) -> list[int]:
    saved = json.loads((job_dir / "observations.json").read_text())
    return [len(v.get("points") or {}) for v in saved["views"]]


@pytest.mark.parametrize("stage", ["tracking", "solving"])
def test_a_cancel_after_the_last_view_ends_the_run_cancelled_with_the_points_kept(
    the_plan: Plan, tmp_path: Path, stage: str
) -> None:
    """Cancelled as the stage begins: tracking finishes (the points kept) and nothing is
    solved; the solve is abandoned at its first progress report."""
    out, arm, events = _run_cancelled_on(
        the_plan, tmp_path, lambda e: e["type"] == "progress" and e["stage"] == stage
    )
    assert out.state == "cancelled", out.error
    assert out.error == f"cancelled at view {N_VIEWS} of {N_VIEWS} ({stage})"
    assert out.result is None and not (tmp_path / "result.json").exists()
    kinds = [e["type"] for e in events]
    assert kinds[-1] == "cancelled" and "solved" not in kinds and "solve_progress" not in kinds
    assert len(arm.moves()) == N_VIEWS  # every view gathered, no motion after
    points = _kept_points(tmp_path)
    assert len(points) == N_VIEWS and min(points) > 0


def test_a_cancel_during_the_refinement_stops_it_at_its_next_report(
    the_plan: Plan, tmp_path: Path
) -> None:
    out, _, events = _run_cancelled_on(the_plan, tmp_path, lambda e: e["type"] == "solve_progress")
    assert out.state == "cancelled", out.error
    kinds = [e["type"] for e in events]
    assert kinds.count("solve_progress") == 1 and "solved" not in kinds
    assert out.result is None and not (tmp_path / "result.json").exists()
