"""``POST /v1/solve``: a ``motioncal.observations/1`` body in, ``motioncal.result/1`` out.

The body is validated by :func:`solver.observations.parse_observations` (a
malformed one is a 422 naming the field path); method options are query
parameters; a verdict other than ``ok`` is a 200 (the request was fine, the
data are degenerate). The solve runs in a worker process with a timeout (504).
"""

from __future__ import annotations

import inspect
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool

from service.api.deps import FiniteJSONResponse, ServicesDep
from service.auth import require_token
from service.models import ErrorBody, MethodName, ResultDocument, ValidationErrorBody
from solver.methods import METHODS, pick_auto_method
from solver.observations import Observations, parse_observations_json

router = APIRouter(prefix="/v1", tags=["solve"])

OBSERVATIONS_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/ObservationsDocument"}}
        },
    }
}


def count_points(obs: Observations) -> int:
    return sum(len(v.points) + len(v.points_right or {}) for v in obs.views)


def method_options(obs: Observations, method: str, **options: Any) -> dict[str, Any]:
    """The query options the chosen method takes (``eq10`` is the affine closed form's,
    which the refinement starts from); the others do not apply to it."""
    name = pick_auto_method(obs) if method == "auto" else method
    accepted = inspect.signature(METHODS[name]).parameters if name in METHODS else {}
    return {k: v for k, v in options.items() if k in accepted}


def parse_body(body: bytes, max_points: int) -> Observations:
    obs = parse_observations_json(body)
    n = count_points(obs)
    if n > max_points:
        raise HTTPException(
            status.HTTP_413_CONTENT_TOO_LARGE,
            detail=f"{n} image points in the request; the limit is {max_points}",
        )
    return obs


@router.post(
    "/solve",
    response_model=ResultDocument,
    dependencies=[Depends(require_token)],
    openapi_extra=OBSERVATIONS_BODY,
    responses={
        413: {"model": ErrorBody, "description": "body or point count over the limit"},
        422: {"model": ValidationErrorBody, "description": "malformed observations"},
        504: {"model": ErrorBody, "description": "the solve timed out"},
    },
)
async def solve_observations(
    request: Request,
    services: ServicesDep,
    method: Annotated[MethodName, Query()] = "auto",  # type: ignore[valid-type]
    eq10: Annotated[
        Literal["substituted", "paper"], Query(description="affine: the eq. (10) form")
    ] = "substituted",
) -> FiniteJSONResponse:
    obs = parse_body(await request.body(), services.settings.max_points)
    options = method_options(obs, method, eq10=eq10)
    result = await run_in_threadpool(services.solver.solve, obs, method, options)
    return FiniteJSONResponse(result)
