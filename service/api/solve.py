"""``POST /v1/solve``: a ``motioncal.observations/1`` body in, ``motioncal.result/1`` out.

One walk, in a worker process (:func:`solve_document`) with a timeout (504):
parse and validate the body once against the format's one schema
(:mod:`solver.documents.observations`: a malformed or implausible document is
a 422 naming the field path), enforce the service's point limit (413), resolve
``auto`` once and keep the options the method takes (:mod:`solver.methods`),
solve. Method options are query parameters; a verdict other than ``ok`` is a
200 (the request was fine, the data are degenerate).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool

from service.api.deps import FiniteJSONResponse, ServicesDep
from service.auth import require_token
from service.jobs import RequestTooLargeError, SolveFailedError
from service.models import Eq10Form, ErrorBody, MethodName, ResultDocument, ValidationErrorBody
from solver.documents.observations import Observations, parse_observations_json
from solver.methods import METHODS, method_options, resolve_method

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


def solve_document(body: bytes, method: str, eq10: str, max_points: int) -> dict[str, Any]:
    """The whole request, run in a solver worker: parse and check the observation
    document (:class:`ObservationError` names the field), enforce the point limit
    (:class:`RequestTooLargeError`), solve with the options the method takes."""
    obs = parse_observations_json(body)
    n = count_points(obs)
    if n > max_points:
        raise RequestTooLargeError(f"{n} image points in the request; the limit is {max_points}")
    name = resolve_method(obs, method)
    return METHODS[name](obs, **method_options(name, obs, eq10=eq10))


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
    eq10: Annotated[Eq10Form, Query(description="affine: the eq. (10) form")] = "substituted",
) -> FiniteJSONResponse:
    body, limit = await request.body(), services.settings.max_points
    try:  # parsing too runs in the worker: the event loop only moves bytes
        result = await run_in_threadpool(
            services.solver.run, "solve_document", body, method, eq10, limit
        )
    except SolveFailedError as exc:
        if exc.kind != "too_large":
            raise
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, detail=str(exc)) from None
    return FiniteJSONResponse(result)
