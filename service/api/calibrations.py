"""``/v1/calibrations``: start a routine (202 + job id), follow it, cancel it, export it.

Clients name configured devices (``Settings.device``); motion limits come
from the configuration only (``Settings.capped_motion``). A second routine on a busy robot is
a 409 (the store's unique index decides, atomically).

A job that stopped can be resumed (``POST /{id}/resume``: a new job goes on from the
first view not gathered, :meth:`service.jobs.JobManager.resume`; a 409 names the job
holding the robot) and its saved frames tracked again (``POST /{id}/track``: a new
``observations.json`` in the job, its progress on the job's event stream).
"""

from __future__ import annotations

import asyncio
import shutil
from collections.abc import AsyncIterator
from typing import Annotated, Any, Literal

import anyio
from fastapi import APIRouter, Depends, Header, HTTPException, Query, Response, status
from fastapi.responses import JSONResponse
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import BaseModel, Field

from service import exports
from service.api.deps import JobDep, Services, ServicesDep
from service.auth import READ, WRITE
from service.calibration import CalibrationSpec
from service.config import RefusedError, Settings
from service.jobs import OBSERVATIONS_FILE, JobBusyError
from service.models import (
    CalibrationRequest,
    ErrorBody,
    JobDetail,
    JobList,
    JobState,
    JobSummary,
)
from service.routine import JobDirError
from service.store import JobRecord
from solver.documents.observations import ObservationsDocument

router = APIRouter(prefix="/v1/calibrations", tags=["calibrations"])
SSE_POLL_S = 0.1
MAX_EVENT_ID = 2**31
"""Largest event id (a sequence number) a client may resume after."""
FrameName = Annotated[str, Query(pattern=exports.FRAME_NAME.pattern)]


def checked_factory(body: CalibrationRequest) -> dict[str, Any] | None:
    """The request's factory calibration, refused (422) before any motion when depthai
    cannot load it or the method does not start from it."""
    from service.factory_request import check_factory_document

    try:
        return check_factory_document(body.method, body.factory, body.factory_prior)
    except ValueError as exc:
        raise RefusedError(("factory",), str(exc)) from None


def routine_spec(body: CalibrationRequest, settings: Settings) -> CalibrationSpec:
    """The job to run: devices and motion caps from the configuration
    (:class:`RefusedError`, a 422, names what it does not allow)."""
    speed, acceleration = settings.capped_motion(body.speed, body.acceleration)
    if body.plan.limits is not None:
        raise RefusedError(
            ("plan", "limits"), "motion limits come from the service's configuration"
        )
    robot = settings.device("robot", body.robot)
    if "robot" in body.plan.model_fields_set and body.plan.robot != robot.model:
        raise RefusedError(
            ("plan", "robot"), f"robot {robot.name!r} is configured as a {robot.model}"
        )
    return CalibrationSpec(
        robot=robot,
        camera=settings.device("camera", body.camera),
        limits=settings.motion,
        method=body.method,
        dry_run=body.dry_run,
        speed=speed,
        acceleration=acceleration,
        start_pose=body.start_pose,
        poses=body.poses,
        plan=body.plan.plan_request_fields(only_set=True),
        factory=checked_factory(body),
        factory_prior=body.factory_prior,
    )


def _image_size(observations: dict[str, Any] | None) -> tuple[int, int] | None:
    """The job's image size (width, height) from its observations, if it has any."""
    size = (observations or {}).get("image_size")
    return None if size is None else (int(size[0]), int(size[1]))


@router.post(
    "",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobSummary,
    dependencies=WRITE,
    responses={409: {"model": ErrorBody, "description": "the robot is busy with another job"}},
)
def start_calibration(
    body: CalibrationRequest, services: ServicesDep, response: Response
) -> JobSummary:
    job_id = services.jobs.start(
        routine_spec(body, services.settings), body.model_dump(mode="json")
    )
    response.headers["Location"] = f"/v1/calibrations/{job_id}"
    return JobSummary.of(services.store.get_job(job_id))


@router.get("", response_model=JobList, dependencies=READ)
def list_calibrations(
    services: ServicesDep,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
    offset: Annotated[int, Query(ge=0, le=2**31)] = 0,
    state: JobState | None = None,  # type: ignore[valid-type]
) -> JobList:
    jobs, total = services.store.list_jobs(limit, offset, state)
    return JobList(jobs=[JobSummary.of(j) for j in jobs], total=total, limit=limit, offset=offset)


@router.get("/{job_id}", response_model=JobDetail, dependencies=READ)
def get_calibration(job: JobDep, services: ServicesDep) -> JobDetail:
    result = services.store.get_result(job.id)
    return JobDetail.of(job, request=job.request, plan=job.plan, result=result)


async def resume_id(last_event_id: Annotated[str | None, Header()] = None) -> int:
    """The ``Last-Event-ID`` header as an event id; a 422 naming it unless it is one (a
    dependency: the stream's generator starts only once it is known)."""
    if last_event_id is None or not last_event_id.strip():
        return 0
    text = last_event_id.strip()
    if not (text.isascii() and text.isdigit() and len(text) <= 10 and int(text) <= MAX_EVENT_ID):
        item = {
            "loc": ["header", "last-event-id"],
            "msg": f"expected an event id from 0 to {MAX_EVENT_ID}",
            "type": "refused",
            "field": "Last-Event-ID",
        }
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=[item])
    return int(text)


@router.get(
    "/{job_id}/events",
    response_class=EventSourceResponse,
    dependencies=READ,
    responses={422: {"description": "a Last-Event-ID that is not an event id"}},
)
async def calibration_events(
    job: JobDep,
    services: ServicesDep,
    after: Annotated[int, Query(ge=0, le=2**31, description="resume after this event id")] = 0,
    last_event_id: Annotated[int, Depends(resume_id)] = 0,
) -> AsyncIterator[ServerSentEvent]:
    """The job's events as server-sent events (``id`` = sequence number, ``event`` = type);
    the stream ends with an ``end`` event once the job has finished."""
    seq = max(after, last_event_id)
    store = services.store
    while True:
        current = store.get_job(job.id)
        tracking = services.jobs.busy(job.id)  # before the events: its last one is not missed
        for record in store.list_events(job.id, seq):
            seq = record.seq
            yield ServerSentEvent(
                data=record.event, event=str(record.event.get("type", "message")), id=str(seq)
            )
        if current is None or not (current.active or tracking):
            state = None if current is None else current.state
            yield ServerSentEvent(data={"state": state}, event="end", id=str(seq))
            return
        await asyncio.sleep(SSE_POLL_S)


@router.post(
    "/{job_id}/cancel",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobSummary,
    dependencies=WRITE,
    responses={409: {"model": ErrorBody, "description": "the job is not running"}},
)
async def cancel_calibration(job: JobDep, services: ServicesDep) -> JobSummary:
    """Stop the job (its routine stops the arm): on the event loop and the control
    paths' own threads (``Services.control_threads``), so no load of other requests
    can delay it."""

    def record_and_cancel() -> JobSummary | None:
        if not job.active or job.id not in services.jobs.running():
            return None
        requested = {"type": "cancel_requested"}  # before the stop, only when it is taken
        if not services.jobs.cancel(job.id, lambda: services.store.append_event(job.id, requested)):
            return None
        return JobSummary.of(services.store.get_job(job.id))

    summary = await anyio.to_thread.run_sync(record_and_cancel, limiter=services.control_threads)
    if summary is None:
        late = job.id in services.jobs.running()  # past its last look at a cancel
        detail = f"job {job.id} is {job.state}" + (" (finishing)" if late else "")
        raise HTTPException(status.HTTP_409_CONFLICT, detail=detail)
    return summary


@router.delete(
    "/{job_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    dependencies=WRITE,
    responses={409: {"model": ErrorBody, "description": "the job is still active"}},
)
def delete_calibration(job: JobDep, services: ServicesDep) -> Response:
    """Forget a finished job: its record, events, documents and its directory."""
    if job.active or services.jobs.busy(job.id):
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} is {job.state}")
    services.store.delete_job(job.id)
    shutil.rmtree(services.jobs.job_dir(job.id), ignore_errors=True)
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/{job_id}/observations",
    response_model=ObservationsDocument,
    dependencies=READ,
    responses={404: {"model": ErrorBody}},
)
def get_observations(job: JobDep, services: ServicesDep) -> JSONResponse:
    doc = services.store.get_observations(job.id)
    if doc is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no observations")
    return JSONResponse(doc)


@router.get(
    "/{job_id}/export",
    dependencies=READ,
    response_class=Response,
    responses={
        200: {"content": {"application/json": {}, "application/x-yaml": {}, "application/xml": {}}},
        409: {"model": ErrorBody, "description": "the job has nothing to export in that format"},
    },
)
def export_calibration(
    job: JobDep,
    services: ServicesDep,
    format: Annotated[Literal[exports.FORMATS], Query()],  # type: ignore[valid-type]
    camera: Literal["left", "right"] = "left",
    parent: FrameName = "tcp",
    child: FrameName = "camera_optical_frame",
    socket: Literal[exports.DEPTHAI_SOCKETS] = "CAM_A",  # type: ignore[valid-type]
) -> Response:
    result = services.store.get_result(job.id)
    if result is None:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} has no result")
    out = exports.export(
        format,
        result,
        _image_size(services.store.get_observations(job.id)),
        camera=camera,
        parent=parent,
        child=child,
        socket=socket,
        stem=f"motioncal_{job.id[:8]}",
    )
    disposition = f'attachment; filename="{out.filename}"'
    return Response(
        out.content, media_type=out.media_type, headers={"Content-Disposition": disposition}
    )


class TrackAccepted(BaseModel):
    """A tracking of a job's saved frames, started."""

    id: str = Field(description="the job")
    events_after: int = Field(
        description="its events follow this event id (GET /v1/calibrations/{id}/events?after=)"
    )


def _refuse(job_id: str, why: str) -> HTTPException:
    return HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job_id} {why}")


def _check_stopped(job: JobRecord, services: Services) -> None:
    """A 409 unless the job has stopped, holds no other task and its frames are here."""
    if job.active:
        raise _refuse(job.id, f"is {job.state}")
    if services.jobs.busy(job.id):
        raise _refuse(job.id, "is being tracked")
    here = f"{services.jobs.host}:{services.settings.jobs_dir}"
    if job.frames_location not in (None, here):
        raise _refuse(job.id, f"keeps its frames on {job.frames_location}, not here ({here})")


@router.post(
    "/{job_id}/track",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=TrackAccepted,
    dependencies=WRITE,
    responses={409: {"model": ErrorBody, "description": "the job is active or has no frames"}},
)
def track_calibration(job: JobDep, services: ServicesDep) -> TrackAccepted:
    """Track the job's saved frames again (an interrupted job, or to try the tracker
    again): a new ``observations.json`` in the job; ``track_started``, then ``tracked``
    or ``track_failed`` on the job's event stream."""
    _check_stopped(job, services)
    if not (services.jobs.job_dir(job.id) / OBSERVATIONS_FILE).is_file():
        raise _refuse(job.id, "has no saved frames to track")
    try:
        after = services.jobs.track(job.id)
    except JobBusyError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return TrackAccepted(id=job.id, events_after=after)


@router.post(
    "/{job_id}/resume",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=JobSummary,
    dependencies=WRITE,
    responses={
        409: {
            "model": ErrorBody,
            "description": "the robot is busy (the holder named), or nothing to resume",
        }
    },
)
def resume_calibration(job: JobDep, services: ServicesDep, response: Response) -> JobSummary:
    """Go on with a stopped job from its first view not gathered, as ``motioncal
    calibrate --resume JOBDIR`` does: a new job (``request.resume_of`` names this one)
    with the same devices, plan, method and motion caps and the views gathered; this
    job is left as it was."""
    _check_stopped(job, services)
    if job.state in ("succeeded", "dry_run"):
        raise _refuse(job.id, f"is {job.state}: nothing to resume")
    try:
        new_id = services.jobs.resume(job.id)
    except JobDirError as exc:
        raise _refuse(job.id, f"cannot be resumed: {exc}") from None
    response.headers["Location"] = f"/v1/calibrations/{new_id}"
    return JobSummary.of(services.store.get_job(new_id))
