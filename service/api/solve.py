"""``POST /v1/solve``: a ``motioncal.observations/1`` body in, ``motioncal.result/1`` out.

One walk, in a worker process (:func:`solve_document`) with a timeout (504):
the values guard (:func:`service.input_guard.load_document`: lone surrogates,
huge integers, named by field path; the depth and size were checked before the
body reached the route, :mod:`service.api.middleware`), then validation against
the format's one schema (:mod:`solver.documents.observations`: a malformed or
implausible document is a 422 naming the field path), the service's point limit
(413), ``auto`` resolved once and the options the method takes
(:mod:`solver.methods`), the solve. Method options are query parameters, as the
CLI's options are: ``eq10`` (seed 000), ``formula`` and a given fundamental
matrix ``F`` (seed 001, a JSON 3x3 array; for a stereo rig's ``stereo`` and
``refine``). An OAK's factory calibration the refinement starts from (and holds
by a prior, ``factory_prior``): a body ``{"observations": ..., "factory": depthai
JSON}``, or ``factory=oak://[MXID]`` when the server has the device
(:func:`service.factory_request.factory_request`). A verdict other than ``ok`` is a
200 (the request was fine, the data are degenerate). The route awaits the pool's
future on the event loop: a solve in flight holds no thread, and a full queue is a
429 at once.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status

from service.api.deps import FiniteJSONResponse, ServicesDep
from service.auth import require_token
from service.factory_request import factory_request, split_factory_body
from service.input_guard import DocumentRefusedError, load_document
from service.jobs import RequestTooLargeError, SolveFailedError
from service.models import (
    Eq10Form,
    ErrorBody,
    FormulaName,
    MethodName,
    ResultDocument,
    ValidationErrorBody,
)
from solver.documents.observations import Observations, parse_observations
from solver.methods import method_options, resolve_method, run_method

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


F_QUERY_CHARS = 1000
"""Longest ``F`` query value: nine numbers at full precision take ~250 characters."""


def parse_fundamental(text: str | None) -> list[list[float]] | None:
    """The ``F`` query parameter (a JSON 3x3 array of numbers), or a refusal naming it;
    rank and finiteness are the stereo method's to check, as for the CLI's file."""
    if text is None:
        return None
    try:
        F = load_document(text.encode("utf-8", "backslashreplace"))
    except DocumentRefusedError as exc:
        raise DocumentRefusedError("F", exc.reason) from None
    if not (
        isinstance(F, list)
        and len(F) == 3
        and all(isinstance(row, list) and len(row) == 3 for row in F)
        and all(isinstance(x, int | float) and not isinstance(x, bool) for row in F for x in row)
    ):
        raise DocumentRefusedError("F", "expected a 3x3 JSON array of numbers")
    return F


def solve_document(
    body: bytes,
    method: str,
    eq10: str,
    max_points: int,
    formula: str = "auto",
    F: list[list[float]] | None = None,
    factory: str | None = None,
    factory_prior: str | None = None,
) -> dict[str, Any]:
    """The whole request, run in a solver worker: the values guard, then parse and
    check the observation document (:class:`ObservationError` names the field),
    enforce the point limit (:class:`RequestTooLargeError`), solve with the options
    the method takes (seed 001's ``formula`` and ``F`` where the CLI passes them:
    the stereo method, and the refinement of a stereo rig)."""
    doc, factory_doc = split_factory_body(load_document(body))
    obs = parse_observations(doc)
    n = count_points(obs)
    if n > max_points:
        raise RequestTooLargeError(f"{n} image points in the request; the limit is {max_points}")
    name = resolve_method(obs, method)
    given = {"eq10": eq10, "formula": formula, **({} if F is None else {"F": F})}
    known = factory_request(obs, name, factory_doc, factory, factory_prior)
    return run_method(name, obs, **method_options(name, obs, **given), **known)


@router.post(
    "/solve",
    response_model=ResultDocument,
    dependencies=[Depends(require_token)],
    openapi_extra=OBSERVATIONS_BODY,
    responses={
        413: {"model": ErrorBody, "description": "body or point count over the limit"},
        422: {"model": ValidationErrorBody, "description": "malformed observations"},
        429: {"model": ErrorBody, "description": "the solve queue is full (see Retry-After)"},
        504: {"model": ErrorBody, "description": "the solve timed out"},
    },
)
async def solve_observations(
    request: Request,
    services: ServicesDep,
    method: Annotated[MethodName, Query()] = "auto",  # type: ignore[valid-type]
    eq10: Annotated[Eq10Form, Query(description="affine: the eq. (10) form")] = "substituted",
    formula: Annotated[
        FormulaName,  # type: ignore[valid-type]
        Query(description="stereo: seed 001's eq. (22), eq. (25) or auto"),
    ] = "auto",
    F: Annotated[
        str | None,
        Query(
            max_length=F_QUERY_CHARS,
            description="stereo: a known fundamental matrix, JSON 3x3 (x_right^T F x_left = 0)",
        ),
    ] = None,
    factory: Annotated[
        str | None, Query(max_length=200, description="refine: start from oak://[MXID]")
    ] = None,
    factory_prior: Annotated[
        str | None,
        Query(max_length=500, description="refine: prior 1-sigma, e.g. fx=0.5,cx=2 (0 fixes)"),
    ] = None,
) -> FiniteJSONResponse:
    body, limit = await request.body(), services.settings.max_points
    try:
        fundamental = parse_fundamental(F)
    except DocumentRefusedError as exc:
        item = {"loc": ["query", "F"], "msg": exc.reason, "type": "refused", "field": "F"}
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=[item]) from None
    try:  # parsing too runs in the worker: the event loop only moves bytes
        result = await services.solver.run_async(
            "solve_document",
            body,
            method,
            eq10,
            limit,
            formula,
            fundamental,
            factory,
            factory_prior,
        )
    except SolveFailedError as exc:
        if exc.kind != "too_large":
            raise
        raise HTTPException(status.HTTP_413_CONTENT_TOO_LARGE, detail=str(exc)) from None
    return FiniteJSONResponse(result)
