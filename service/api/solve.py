"""``POST /v1/solve``: a ``motioncal.observations/1`` body in, ``motioncal.result/1`` out.

The body is validated by :func:`solver.observations.parse_observations` (a
malformed one is a 422 naming the field path) and the plausibility limits
below; method options are query parameters; a verdict other than ``ok`` is a
200 (the request was fine, the data are degenerate). Parsing and solving run
in a worker process (:func:`solve_document`) with a timeout (504).
"""

from __future__ import annotations

import inspect
from itertools import chain
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool

from service.api.deps import FiniteJSONResponse, ServicesDep
from service.auth import require_token
from service.jobs import RequestTooLargeError, SolveFailedError
from service.models import (
    POSITION_LIMIT_M,
    ROTATION_LIMIT_RAD,
    ErrorBody,
    MethodName,
    ResultDocument,
    ValidationErrorBody,
)
from solver.methods import METHODS, pick_auto_method, solve
from solver.observations import ObservationError, Observations, parse_observations_json

router = APIRouter(prefix="/v1", tags=["solve"])

OBSERVATIONS_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": {"$ref": "#/components/schemas/ObservationsDocument"}}
        },
    }
}


IMAGE_MARGIN = 1.0
"""Image points may lie up to this many image widths/heights outside the image
(undistorted coordinates can leave it a little; anything farther is not a
measurement but a unit or sign error, and only makes the solvers' arithmetic
overflow)."""


def _bounds(obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    size = np.array(obs.image_size, dtype=float)
    return -IMAGE_MARGIN * size, (1 + IMAGE_MARGIN) * size


def _plausible(obs: Observations) -> bool:
    """Every number within the limits (one vectorised pass; the common case)."""
    lo, hi = _bounds(obs)
    poses = np.array([v.tcp_pose for v in obs.views if v.tcp_pose is not None]).reshape(-1, 6)
    uv = np.fromiter(
        chain.from_iterable(
            uv for v in obs.views for pts in (v.points, v.points_right or {}) for uv in pts.values()
        ),
        dtype=float,
    ).reshape(-1, 2)
    return bool(
        np.all(np.abs(poses[:, :3]) <= POSITION_LIMIT_M)
        and np.all(np.linalg.norm(poses[:, 3:], axis=1) <= ROTATION_LIMIT_RAD)
        and np.all((uv >= lo) & (uv <= hi))
    )


def check_plausible(obs: Observations) -> None:
    """Refuse numbers no camera or robot produces, naming the field (a 422)."""
    if _plausible(obs):
        return
    lo, hi = _bounds(obs)
    w, h = obs.image_size
    for i, view in enumerate(obs.views):
        if view.tcp_pose is not None:
            pose = np.asarray(view.tcp_pose)
            if np.any(np.abs(pose[:3]) > POSITION_LIMIT_M):
                raise ObservationError(
                    f"views[{i}].tcp_pose", f"a position beyond {POSITION_LIMIT_M:g} m"
                )
            if np.linalg.norm(pose[3:]) > ROTATION_LIMIT_RAD:
                raise ObservationError(
                    f"views[{i}].tcp_pose", f"a rotation vector beyond {ROTATION_LIMIT_RAD:g} rad"
                )
        for name, points in (("points", view.points), ("points_right", view.points_right)):
            for track, uv in (points or {}).items():
                if np.any(np.asarray(uv) < lo) or np.any(np.asarray(uv) > hi):
                    raise ObservationError(
                        f'views[{i}].{name}["{track}"]',
                        f"{list(uv)} is far outside the {w}x{h} image",
                    )


def count_points(obs: Observations) -> int:
    return sum(len(v.points) + len(v.points_right or {}) for v in obs.views)


def method_options(obs: Observations, method: str, **options: Any) -> dict[str, Any]:
    """The query options the chosen method takes (``eq10`` is the affine closed form's,
    which the refinement starts from); the others do not apply to it."""
    name = pick_auto_method(obs) if method == "auto" else method
    accepted = inspect.signature(METHODS[name]).parameters if name in METHODS else {}
    return {k: v for k, v in options.items() if k in accepted}


def solve_document(body: bytes, method: str, eq10: str, max_points: int) -> dict[str, Any]:
    """The whole request, run in a solver worker: parse and check the observation
    document (:class:`ObservationError` names the field), enforce the point limit
    (:class:`RequestTooLargeError`), solve with the options the method takes."""
    obs = parse_observations_json(body)
    check_plausible(obs)
    n = count_points(obs)
    if n > max_points:
        raise RequestTooLargeError(f"{n} image points in the request; the limit is {max_points}")
    return solve(obs, method, **method_options(obs, method, eq10=eq10))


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
