"""``POST /v1/plans`` (plan views from constraints) and ``POST /v1/plans/check``.

The body of ``POST /v1/plans`` is the plan request itself
(:class:`solver.documents.plan_request.PlanRequest`: FastAPI's schema and 422s
come from its annotations); the check takes the same fields but the start as
``options``. Planning runs in the solver worker processes, under the same
timeout and in the same bounded queue as a solve (a 429 when it is full), the
route awaiting the pool's future on the event loop.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends

from planner import Plan
from service.api.deps import ServicesDep
from service.auth import require_token
from service.models import ErrorBody, PlanCheckRequest
from solver.documents.plan_request import PlanRequest

router = APIRouter(
    prefix="/v1/plans",
    tags=["plans"],
    dependencies=[Depends(require_token)],
    responses={
        429: {"model": ErrorBody, "description": "the solve queue is full (see Retry-After)"},
        504: {"model": ErrorBody, "description": "planning timed out"},
    },
)


@router.post("", response_model=Plan)
async def plan_views(body: PlanRequest, services: ServicesDep) -> dict[str, Any]:
    plan = await services.solver.run_async("plan", body)
    return plan.to_document()


@router.post("/check", response_model=Plan)
async def check_poses(body: PlanCheckRequest, services: ServicesDep) -> dict[str, Any]:
    request = PlanRequest(start_pose=body.poses[0], **body.options.plan_request_fields())
    plan = await services.solver.run_async("check", body.poses, request)
    return plan.to_document()
