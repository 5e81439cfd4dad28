"""``POST /v1/plans`` (plan views from constraints) and ``POST /v1/plans/check``.

Planning runs in the solver worker processes, under the same timeout as a solve.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool

from planner import PlanRequest
from service.api.deps import ServicesDep
from service.auth import require_token
from service.models import ErrorBody, PlanCheckRequest, PlanDocument, PlanRequestModel

router = APIRouter(
    prefix="/v1/plans",
    tags=["plans"],
    dependencies=[Depends(require_token)],
    responses={
        503: {"model": ErrorBody, "description": "every solver worker is busy"},
        504: {"model": ErrorBody, "description": "planning timed out"},
    },
)


def _request(start_pose: list[float], fields: dict[str, Any]) -> PlanRequest:
    return PlanRequest(start_pose=start_pose, **fields)


@router.post("", response_model=PlanDocument)
async def plan_views(body: PlanRequestModel, services: ServicesDep) -> dict[str, Any]:
    request = _request(body.start_pose, body.plan_request_fields())
    plan = await run_in_threadpool(services.solver.run, "plan", request)
    return plan.to_document()


@router.post("/check", response_model=PlanDocument)
async def check_poses(body: PlanCheckRequest, services: ServicesDep) -> dict[str, Any]:
    request = _request(body.poses[0], body.options.plan_request_fields())
    plan = await run_in_threadpool(services.solver.run, "check", body.poses, request)
    return plan.to_document()
