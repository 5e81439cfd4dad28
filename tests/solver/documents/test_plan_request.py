"""The plan request (solver/documents/plan_request.py): one schema, its bounds and
defaults, read alike by the planner, the HTTP API and the CLI."""

from __future__ import annotations

import dataclasses

import pytest

from planner import MotionLimits, PlanError, PlanRequest
from solver.affine.thresholds import MIN_VIEWS_AFFINE
from solver.documents.plan_request import (
    MAX_VIEWS,
    MIN_VIEWS,
    PlanLimits,
    PlanOptions,
    validate_plan_request,
)

START = [0.4, -0.1, 0.5, 3.141592653589793, 0.0, 0.0]


def test_one_bound_for_the_views_from_the_solvers_minimum() -> None:
    assert MIN_VIEWS == MIN_VIEWS_AFFINE == 3 and MAX_VIEWS == 60
    for n in (MIN_VIEWS, MAX_VIEWS):
        assert validate_plan_request(PlanRequest(start_pose=START, n_views=n)).n_views == n
    for n in (MIN_VIEWS - 1, MAX_VIEWS + 1):
        with pytest.raises(PlanError) as err:
            validate_plan_request(PlanRequest(start_pose=START, n_views=n))
        assert err.value.field == "n_views"


def test_the_options_are_the_request_without_its_start() -> None:
    request = PlanRequest(start_pose=START)
    options = PlanOptions()
    fields = {f.name for f in dataclasses.fields(PlanRequest)} - {"start_pose"}
    assert set(type(options).model_fields) == fields
    assert options.limits is None  # not given: the planner's or the service's limits
    for name in fields - {"limits"}:
        assert getattr(options, name) == getattr(request, name), name
    assert PlanRequest(start_pose=START, **options.plan_request_fields()) == request
    assert PlanOptions(n_views=4).plan_request_fields(only_set=True) == {"n_views": 4}


def test_the_drivers_limits_are_the_requests() -> None:
    assert dataclasses.asdict(MotionLimits()) == dataclasses.asdict(PlanLimits())
    limits = MotionLimits.of(PlanLimits(max_speed=0.2))
    assert isinstance(limits, MotionLimits) and limits.max_speed == 0.2
    assert limits.contains([0.0, 0.0, 0.5]) and not limits.contains([2.0, 0.0, 0.5])


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"limits": PlanLimits(workspace_min=(0, 0, 0), workspace_max=(-1, 1, 1))}, "limits"),
        ({"image_size": (0, 960)}, "image_size"),
        ({"seed": -1}, "seed"),
        ({"scene_centre_base": (0.0, 0.0, 1e3)}, "scene_centre_base"),
    ],
)
def test_a_bad_field_is_named(changes: dict, field: str) -> None:
    with pytest.raises(PlanError) as err:
        validate_plan_request(PlanRequest(start_pose=START, **changes))
    assert err.value.field.startswith(field)


def test_the_http_schema_is_the_requests(tmp_path) -> None:
    from service.app import create_app
    from service.config import Settings

    schema = create_app(Settings(data_dir=tmp_path, token="t")).openapi()
    body = schema["paths"]["/v1/plans"]["post"]["requestBody"]["content"]["application/json"]
    name = body["schema"]["$ref"].rsplit("/", 1)[1]
    n_views = schema["components"]["schemas"][name]["properties"]["n_views"]
    assert (n_views["minimum"], n_views["maximum"], n_views["default"]) == (3, 60, 6)
