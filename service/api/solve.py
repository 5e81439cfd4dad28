"""``POST /v1/solve``: a ``motioncal.observations/1`` body in, ``motioncal.result/1`` out.

One walk, in a worker process (:func:`solve_document`) with a timeout (504), or, for
a small affine body (:func:`runs_inline`), in a thread of the server's pool without
the hop to a worker:
the values guard (:func:`service.input_guard.load_document`: lone surrogates,
huge integers, named by field path; the depth and size were checked before the
body reached the route, :mod:`service.api.middleware`), then validation against
the format's one schema (:mod:`solver.documents.observations`: a malformed or
implausible document is a 422 naming the field path), the service's point limit
(413), ``auto`` resolved once and the options the method takes
(:mod:`solver.methods`), the solve, and the result's JSON (:func:`result_json`:
the bytes cross the pipe, the event loop only sends them). Method options are
query parameters, as the CLI's options are: ``eq10`` (seed 000), ``formula`` and
a given fundamental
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

from collections.abc import Iterator
from itertools import chain
from typing import Annotated, Any

import pydantic_core
from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response, status

from service.api.deps import FiniteJSONResponse, ServicesDep
from service.auth import require_token
from service.factory_request import factory_request, split_factory_body
from service.input_guard import SAFE_DIGITS, DocumentRefusedError, load_document
from service.models import (
    Eq10Form,
    ErrorBody,
    FormulaName,
    MethodName,
    ResultDocument,
    ValidationErrorBody,
)
from service.solve_pool import RequestTooLargeError, SolveFailedError
from service.solve_progress import solve_reporting
from solver.documents.observations import (
    ObservationError,
    Observations,
    parse_observations,
    parse_observations_json,
)
from solver.methods import resolve_method

router = APIRouter(prefix="/v1", tags=["solve"])

OBSERVATIONS_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/ObservationsDocument"}}
        },
    }
}


INLINE_METHODS = ("affine",)
"""Methods whose solve of a small body runs in the server's threads, not a worker
(:meth:`service.solve_pool.SolvePool.run_short_async`): seed 000's closed form, a fixed
number of small factorizations (:mod:`solver.affine`)."""
INLINE_BODY_BYTES = 256 * 1024
"""Largest body solved inline. The whole affine task (:func:`solve_document`) measured
at load 16 on the 2-core machine, CPU per body: 73 KiB (12 x 132) 3.6 ms, 185 KiB
(20 x 200) 7.1 ms, 277 KiB (20 x 300) 9.9 ms, 553 KiB (20 x 600) 17 ms: linear, so a
body under this bound takes ~10 ms at most (``INLINE_TIMEOUT_MIN_S``'s 100x)."""


def runs_inline(method: str, body: bytes, factory: str | None, factory_prior: str | None) -> bool:
    """Whether the solve is short enough to run inline (:data:`INLINE_BODY_BYTES`):
    a method of :data:`INLINE_METHODS`, no factory start (a device to open)."""
    return (
        method in INLINE_METHODS
        and factory is None
        and factory_prior is None
        and len(body) <= INLINE_BODY_BYTES
    )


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


HUGE_VALUE = 10**SAFE_DIGITS
"""The least integer of more than :data:`service.input_guard.SAFE_DIGITS` digits (1e15,
2**53 has 16): a parsed value this large may have been an integer literal beyond 2**53
(:func:`holds_huge_value`)."""


def _unbounded_numbers(obs: Observations) -> Iterator[Any]:
    """The document's numbers that no plausibility limit bounds: ``image_size``, the
    priors, the target's points and whatever ``meta`` holds (walked without recursion).
    The poses are bounded far below :data:`HUGE_VALUE` and the image points within twice
    ``image_size`` (:mod:`solver.documents.observations`' limits): a point beyond 2**53
    passes them only with an ``image_size`` over 2**52, itself flagged; a document
    holding one is otherwise refused by the fast parse and takes the guarded path."""
    yield from obs.image_size
    yield obs.priors.aspect_ratio
    yield obs.priors.aspect_ratio_right
    if obs.target is not None:
        yield from chain.from_iterable(obs.target.points.values())
    stack: list[Any] = [obs.meta]
    while stack:
        value = stack.pop()
        if isinstance(value, dict):
            stack.extend(value.values())
        elif isinstance(value, list):
            stack.extend(value)
        else:
            yield value


def holds_huge_value(obs: Observations) -> bool:
    """Whether a parsed document holds a number of :data:`HUGE_VALUE` or more in
    magnitude where an integer literal beyond 2**53 could have been taken: never false
    for such a literal (pydantic's parser takes it, as an ``int`` or a ``float``), true
    also for a float that large (which the guarded path then takes as it is). Checked
    on the few values the limits leave unbounded instead of scanning the body's bytes
    (0.2 ms for the 75 KB of a 12 x 132 body, issue 14)."""
    return any(type(x) in (int, float) and abs(x) >= HUGE_VALUE for x in _unbounded_numbers(obs))


def parse_body(body: bytes) -> Observations | None:
    """The observation document of a request body parsed and validated in one pass, or
    ``None`` where the guarded path must decide.

    pydantic's own JSON parser validates straight from the bytes (no intermediate
    Python document; it refuses lone surrogates as invalid JSON). ``None`` where it
    refuses, or where the document may have held an integer beyond 2**53 (which it
    takes: :func:`holds_huge_value`; one beyond a float's range overflows the limits'
    check): the guarded path
    (:func:`service.input_guard.load_document`, then :func:`parse_observations`) then
    names each refusal's field as it always has. The size and depth were checked on
    the bytes before the route (:mod:`service.api.middleware`)."""
    try:
        obs = parse_observations_json(body)
    except (ObservationError, OverflowError):  # an integer no float holds: the guarded path's
        return None
    return None if holds_huge_value(obs) else obs


def result_json(result: dict[str, Any]) -> bytes:
    """The response body of a result: its JSON, non-finite floats as ``null``
    (:class:`~service.api.deps.FiniteJSONResponse`'s rule), rendered by pydantic's
    serialiser in the worker (the event loop only moves the bytes); a value it does
    not know goes the way the route's response always went."""
    try:
        return pydantic_core.to_json(result, inf_nan_mode="null")
    except pydantic_core.PydanticSerializationError:
        return bytes(FiniteJSONResponse(result).body)


def solve_document(
    body: bytes,
    method: str,
    eq10: str,
    max_points: int,
    formula: str = "auto",
    F: list[list[float]] | None = None,
    factory: str | None = None,
    factory_prior: str | None = None,
) -> bytes:
    """The whole request, run in a solver worker: the values guard, then parse and
    check the observation document (:class:`ObservationError` names the field),
    enforce the point limit (:class:`RequestTooLargeError`), solve with the options
    the method takes (seed 001's ``formula`` and ``F`` where the CLI passes them:
    the stereo method, and the refinement of a stereo rig). Returns the result's JSON
    (:func:`result_json`)."""
    obs, factory_doc = parse_body(body), None
    if obs is None:  # the guarded path: the values guard, then the document's refusals
        doc, factory_doc = split_factory_body(load_document(body))
        obs = parse_observations(doc)
    n = count_points(obs)
    if n > max_points:
        raise RequestTooLargeError(f"{n} image points in the request; the limit is {max_points}")
    name = resolve_method(obs, method)
    given = {"eq10": eq10, "formula": formula, **({} if F is None else {"F": F})}
    known = factory_request(obs, name, factory_doc, factory, factory_prior)
    return result_json(solve_reporting(obs, name, None, known, **given))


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
) -> Response:
    body, limit = await request.body(), services.settings.max_points
    try:
        fundamental = parse_fundamental(F)
    except DocumentRefusedError as exc:
        item = {"loc": ["query", "F"], "msg": exc.reason, "type": "refused", "field": "F"}
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=[item]) from None
    solver = services.solver
    short = runs_inline(method, body, factory, factory_prior)
    run = solver.run_short_async if short else solver.run_async
    try:  # parsing too runs in the worker (or a thread): the event loop only moves bytes
        result = await run(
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
    return Response(result, media_type="application/json")
