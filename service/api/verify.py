"""``/v1/calibrations/{id}/verify`` and ``/drift``: check a finished calibration.

``POST .../verify`` (body ``{"views": 3, "dry_run": false}``) checks the job's
calibration at new poses on the job's own devices (:mod:`service.verify`: the
prediction error in px, mm and degrees and pass/fail at a stated false-alarm rate,
``motioncal.verification/1``). ``POST .../drift`` (``{"views": 4}``) re-checks it
(:mod:`service.drift`, ``motioncal.drift/1``: every parameter's change with its
1-sigma, the verdict); ``GET .../drift`` lists the job's drift checks, oldest first.

A check moves the robot, so it is a job of its own like a calibration or a redo
(:meth:`service.jobs.JobManager.check`, ``request.check_of`` naming the job checked):
the robot is held through the store's lock (a 409 naming the job that holds it),
the re-check's events (``pose_reached``, ``frame_grabbed``, ...) and then a
``checked`` event with the report are on the check job's stream, and
``POST /v1/calibrations/{check id}/cancel`` stops it until it has compared (after
that its report is being written: a 409).
With ``"wait": true`` (the default) the request waits for the check job and answers
with its report (``job_id``: the check job's id); with ``"wait": false`` it answers
202 with the check job at once (``Location``), the report then in the ``checked``
event and at ``GET /v1/calibrations/{check id}/check``.
"""

from __future__ import annotations

from typing import Any

import anyio
from fastapi import APIRouter, HTTPException, status
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field

from service.api.deps import JobDep, ServicesDep
from service.auth import READ, WRITE
from service.drift import drift_history
from service.models import JobSummary
from service.routine import JobDirError
from service.verify import read_check_report, read_result
from solver.documents.result import to_jsonable
from solver.verification import VerificationError, calibrated_model

router = APIRouter(prefix="/v1/calibrations", tags=["verification"])


class CheckRequest(BaseModel):
    views: int = Field(3, ge=1, le=20, description="new poses to check at")
    dry_run: bool = Field(False, description="plan and check the poses only; nothing moves")
    wait: bool = Field(
        True, description="answer with the report once the check job ends (false: 202 at once)"
    )


class DriftRequest(CheckRequest):
    views: int = Field(4, ge=1, le=20, description="re-check poses")


def _start_check(services: Any, job: Any, kind: str, body: CheckRequest) -> str:
    """The check job's id, once the calibration is known to be checkable (a 409 if not)."""
    if job.active:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} is {job.state}")
    try:
        calibrated_model(read_result(services.jobs.job_dir(job.id)))
        return services.jobs.check(job.id, kind, body.views, body.dry_run)
    except (JobDirError, VerificationError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None


def _report(services: Any, check_id: str) -> dict[str, Any]:
    """The finished check job's report; a 409 if it was cancelled, a 503 if it wrote none
    (a device that did not answer: its error)."""
    report = read_check_report(services.jobs.job_dir(check_id))
    if report is not None:
        return {**report, "job_id": check_id}
    record = services.store.get_job(check_id)
    if record is not None and record.state in ("cancelled", "interrupted"):
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail=f"check job {check_id}: {record.error}"
        )
    error = record.error if record is not None else "no report"
    raise HTTPException(
        status.HTTP_503_SERVICE_UNAVAILABLE, detail=f"check job {check_id}: {error}"
    )


def _check_route(kind: str, model: type[CheckRequest]) -> None:
    """``POST /v1/calibrations/{id}/<kind>``: a check job on the job (module docstring)."""

    async def route(job, services, body=None) -> Any:  # typed below
        request = body or model()
        check_id = await anyio.to_thread.run_sync(_start_check, services, job, kind, request)
        if not request.wait:
            summary = JobSummary.of(services.store.get_job(check_id))
            return JSONResponse(
                to_jsonable(summary.model_dump(mode="json")),
                status_code=status.HTTP_202_ACCEPTED,
                headers={"Location": f"/v1/calibrations/{check_id}"},
            )
        await anyio.to_thread.run_sync(services.jobs.wait, check_id)
        return to_jsonable(_report(services, check_id))

    # the body's model is this route's own: annotations as objects, not as strings
    route.__annotations__ = {"job": JobDep, "services": ServicesDep, "body": model | None}
    route.__name__ = f"{kind}_calibration"
    route.__doc__ = f"{kind.capitalize()} the calibration at new poses (the module docstring)."
    router.post(f"/{{job_id}}/{kind}", dependencies=WRITE)(route)


_check_route("verify", CheckRequest)
_check_route("drift", DriftRequest)


@router.get("/{job_id}/check", dependencies=READ)
def get_check_report(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """A check job's report (``POST .../verify`` or ``.../drift`` with ``wait: false``)."""
    report = read_check_report(services.jobs.job_dir(job.id))
    if report is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job.id} is {job.state} with no check report"
        )
    return to_jsonable({**report, "job_id": job.id})


@router.get("/{job_id}/drift", dependencies=READ)
def list_drift_checks(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """The job's drift checks, oldest first."""
    return to_jsonable({"checks": drift_history(services.jobs.job_dir(job.id))})
