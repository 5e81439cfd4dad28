"""``POST /v1/plans`` (plan views from constraints) and ``POST /v1/plans/check``."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool

from service.auth import require_token
from service.jobs import PLANNER_API, load_module
from service.models import ErrorBody, PlanCheckRequest, PlanDocument, PlanRequestModel

router = APIRouter(
    prefix="/v1/plans",
    tags=["plans"],
    dependencies=[Depends(require_token)],
    responses={503: {"model": ErrorBody, "description": "the planner is not installed"}},
)


def _plan(body: PlanRequestModel) -> dict:
    planner = load_module("planner", *PLANNER_API)
    request = planner.PlanRequest(start_pose=body.start_pose, **body.plan_request_fields())
    return planner.plan(request).to_document()


def _check(body: PlanCheckRequest) -> dict:
    planner = load_module("planner", *PLANNER_API)
    fields = body.options.plan_request_fields()
    request = planner.PlanRequest(start_pose=body.poses[0], **fields)
    return planner.check(body.poses, request).to_document()


@router.post("", response_model=PlanDocument)
async def plan_views(body: PlanRequestModel) -> dict:
    return await run_in_threadpool(_plan, body)


@router.post("/check", response_model=PlanDocument)
async def check_poses(body: PlanCheckRequest) -> dict:
    return await run_in_threadpool(_check, body)
