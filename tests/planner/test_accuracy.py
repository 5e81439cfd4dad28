"""A plan for an accuracy (planner/accuracy.py): the fewest views whose predicted 1-sigma
reach it, or the verdict ``accuracy_unreachable`` with what the best plan reaches; the
request's accuracy as typed."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from planner import PlanError, PlanRequest, plan
from planner.accuracy import ACCURACY_UNREACHABLE
from planner.bound import accuracy_score, goal_of
from planner.plan import plan_views
from solver.documents.plan_request import MAX_VIEWS, PlanAccuracy, validate_plan_request

START = [0.4, -0.1, 0.5, math.pi, 0.0, 0.0]


def test_the_fewest_views_that_reach_the_accuracy() -> None:
    goal = PlanAccuracy(rotation_deg=0.003, camera_centre_mm=0.02, fx_pct=0.002)
    request = PlanRequest(start_pose=START, accuracy=goal)
    result = plan(request)
    assert result.verdict == "ok", result.reasons
    bound = result.predicted["refinement_bound"]
    assert all(bound[k] <= v for k, v in goal_of(goal).items())
    search = result.predicted["accuracy"]
    assert search["reached"] and search["views"] == len(result.poses)
    # one view fewer does not reach it
    fewer = plan_views(replace(request, n_views=len(result.poses) - 1))
    fewer_score = accuracy_score(fewer.predicted["refinement_bound"], goal_of(goal))
    assert fewer.verdict != "ok" or fewer_score > 1


def test_an_accuracy_out_of_reach_says_what_the_best_plan_reaches() -> None:
    result = plan(PlanRequest(start_pose=START, accuracy="0.0002deg"))
    assert result.verdict == ACCURACY_UNREACHABLE
    reason = result.reasons[0]
    assert reason.startswith(f"{ACCURACY_UNREACHABLE}: no plan within the workspace reaches")
    bound = result.predicted["refinement_bound"]
    assert f"{bound['rotation_deg']:.3g} deg" in reason and f"{len(result.poses)} views" in reason
    assert bound["rotation_deg"] > 0.0002
    assert not result.predicted["accuracy"]["reached"]
    assert len(result.poses) == MAX_VIEWS  # the most views a request may ask for
    assert result.to_document()["verdict"] == ACCURACY_UNREACHABLE


@pytest.mark.parametrize(
    ("text", "fields"),
    [
        ("0.1deg,1mm,0.2%", {"rotation_deg": 0.1, "camera_centre_mm": 1.0, "fx_pct": 0.2}),
        ("0.3 %, 0.05°", {"rotation_deg": 0.05, "camera_centre_mm": None, "fx_pct": 0.3}),
        ("2cm", {"rotation_deg": None, "camera_centre_mm": 20.0, "fx_pct": None}),
    ],
)
def test_the_accuracy_as_text(text: str, fields: dict) -> None:
    checked = validate_plan_request(PlanRequest(start_pose=START, accuracy=text))
    assert checked.accuracy == PlanAccuracy(**fields)


@pytest.mark.parametrize(
    ("accuracy", "field", "words"),
    [
        ("0.1", "accuracy", "units deg, mm"),
        ("1mm,2mm", "accuracy", "given twice"),
        ("xdeg", "accuracy", "a number"),
        ({}, "accuracy", "at least one"),
        ({"rotation_deg": -1.0}, "accuracy.rotation_deg", "greater than 0"),
    ],
)
def test_a_bad_accuracy_names_the_field(accuracy, field: str, words: str) -> None:
    with pytest.raises(PlanError) as info:
        plan(PlanRequest(start_pose=START, accuracy=accuracy))
    assert info.value.field == field and words in info.value.reason
