"""``/v1/calibrations/{id}/views`` and ``/resolve``: review a job's views, exclude some
views or tracks and solve again (issue 17, item 4; :mod:`service.review`).

- ``GET /{id}/views``: each view (numbered from 1) with its tracked points, residual
  RMS (px), mismatches, robot pose and frame, and the re-solves kept so far;
- ``GET /{id}/views/{k}/overlay.png``: view ``k``'s frame with its tracked points drawn
  (``width`` scales it down for a thumbnail);
- ``POST /{id}/resolve`` ``{"exclude_views": [3, 5], "exclude_tracks": ["17"]}``: the
  job's observations without them, solved in the solver pool; the result kept in the
  job's ``resolved/`` beside its own result, which is never overwritten;
- ``GET /{id}/resolved/{name}``: a kept re-solve;
- ``POST /{id}/views/{k}/redo``: view ``k`` gathered again (its planned pose through
  the routine's checks, grab, every view tracked again; the old frame kept) as a job
  of its own that holds the robot (a 409 names the job holding it).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import cv2
from fastapi import APIRouter, HTTPException, Query, Response, status
from pydantic import BaseModel, Field

from service.api.deps import FiniteJSONResponse, JobDep, Services, ServicesDep
from service.auth import READ, WRITE
from service.jobs import JobBusyError
from service.models import ErrorBody, JobSummary
from service.review import (
    ExclusionError,
    exclude,
    list_resolved,
    outlier_tracks,
    overlay_png,
    review_views,
    save_resolved,
)
from service.routine import JobDirError, frame_path
from service.store import JobRecord
from solver.documents.observations import parse_observations

router = APIRouter(prefix="/v1/calibrations", tags=["review"])
MAX_OVERLAY_WIDTH = 4096
RESOLVE_METHODS = Literal["auto", "affine", "refine", "stereo", "target"]


class ResolveRequest(BaseModel):
    exclude_views: list[Annotated[int, Field(ge=1)]] = Field(
        default_factory=list, max_length=10_000, description="views to leave out, from 1"
    )
    exclude_tracks: list[Annotated[str, Field(max_length=64)]] = Field(
        default_factory=list, max_length=100_000, description="track ids to leave out"
    )
    method: RESOLVE_METHODS = "auto"  # type: ignore[valid-type]


def _observations(job: JobRecord, services: Services) -> dict[str, Any]:
    doc = services.store.get_observations(job.id)
    if doc is None:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} has no observations")
    return doc


@router.get("/{job_id}/views", dependencies=READ)
def get_views(job: JobDep, services: ServicesDep) -> FiniteJSONResponse:
    """Each view of the job (numbered from 1) and the re-solves kept so far."""
    doc = _observations(job, services)
    rows = review_views(doc, services.store.get_result(job.id))
    kept = [
        {k: r.get(k) for k in ("name", "exclude_views", "exclude_tracks", "method")}
        | {"verdict": (r.get("result") or {}).get("verdict")}
        for r in list_resolved(services.jobs.job_dir(job.id))
    ]
    return FiniteJSONResponse({"views": [r.to_dict() for r in rows], "resolved": kept})


@router.get(
    "/{job_id}/views/{view}/overlay.png",
    dependencies=READ,
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, 404: {"model": ErrorBody}},
)
def get_overlay(
    job: JobDep,
    services: ServicesDep,
    view: int,
    camera: Literal["left", "right"] = "left",
    width: Annotated[int | None, Query(ge=16, le=MAX_OVERLAY_WIDTH)] = None,
) -> Response:
    """View ``view``'s frame (from 1) with its tracked points drawn, the mismatches red."""
    doc = _observations(job, services)
    views = doc.get("views") or []
    if not 1 <= view <= len(views):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"no view {view}: the views are 1 to {len(views)}"
        )
    path = services.jobs.job_dir(job.id) / frame_path(view - 1, right=camera == "right")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if image is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"view {view} has no {camera} frame on this service"
        )
    points = views[view - 1].get("points" if camera == "left" else "points_right") or {}
    red = outlier_tracks(services.store.get_result(job.id), view - 1, camera)
    return Response(overlay_png(image, points, red, width), media_type="image/png")


@router.post(
    "/{job_id}/resolve",
    status_code=status.HTTP_201_CREATED,
    dependencies=WRITE,
    responses={
        409: {"model": ErrorBody, "description": "the job is active or has no observations"}
    },
)
async def resolve_calibration(
    job: JobDep, services: ServicesDep, body: ResolveRequest
) -> FiniteJSONResponse:
    """The job's observations without the views and tracks named, solved again; the
    result kept beside the job's own (``resolved/NNN.json``), never over it."""
    if job.active:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} is {job.state}")
    obs = parse_observations(_observations(job, services))
    try:
        kept = exclude(obs, body.exclude_views, body.exclude_tracks)
    except ExclusionError as exc:
        item = {"loc": ["body"], "msg": str(exc), "type": "refused"}
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=[item]) from None
    result = await services.solver.run_async("solve", kept, body.method)
    name = save_resolved(
        services.jobs.job_dir(job.id), result, body.exclude_views, body.exclude_tracks,
        body.method,
    )  # fmt: skip
    return FiniteJSONResponse(
        {
            "name": name,
            "exclude_views": sorted(set(body.exclude_views)),
            "exclude_tracks": sorted(set(body.exclude_tracks)),
            "method": body.method,
            "result": result,
        },
        status_code=status.HTTP_201_CREATED,
    )


@router.get("/{job_id}/resolved/{name}", dependencies=READ, responses={404: {"model": ErrorBody}})
def get_resolved(job: JobDep, services: ServicesDep, name: str) -> FiniteJSONResponse:
    """A kept re-solve of the job (its name from ``POST /resolve`` or ``GET /views``)."""
    for kept in list_resolved(services.jobs.job_dir(job.id)):
        if kept["name"] == name:
            return FiniteJSONResponse(kept)
    raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no re-solve {name}")


@router.post(
    "/{job_id}/views/{view}/redo",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobSummary,
    dependencies=WRITE,
    responses={409: {"model": ErrorBody, "description": "the job or the robot is busy"}},
)
def redo_view(job: JobDep, services: ServicesDep, view: int, response: Response) -> JobSummary:
    """Gather view ``view`` (from 1) again: a job of its own (``request.redo_of``) moves
    to the view's planned pose through the routine's checks, grabs, keeps the old frame
    and tracks every view again; the job's observations are replaced, its result is
    not (re-solve with ``POST /resolve``)."""
    if job.active:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} is {job.state}")
    views = _observations(job, services).get("views") or []
    if not 1 <= view <= len(views):
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"no view {view}: the views are 1 to {len(views)}"
        )
    try:
        new_id = services.jobs.redo(job.id, view)
    except (JobDirError, JobBusyError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    response.headers["Location"] = f"/v1/calibrations/{new_id}"
    return JobSummary.of(services.store.get_job(new_id))
