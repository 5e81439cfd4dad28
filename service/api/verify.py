"""``/v1/calibrations/{id}/verify`` and ``/drift``: check a finished calibration.

``POST .../verify`` (body ``{"views": 3, "dry_run": false}``) runs
:func:`service.verify.verify_job` on the job's directory: a re-check run at new
poses on the job's own devices, the prediction error in px, mm and degrees
and pass/fail at a stated false-alarm rate (``motioncal.verification/1``).
``POST .../drift`` (``{"views": 4}``) runs :func:`service.drift.drift_job`
(``motioncal.drift/1``: every parameter's change with its 1-sigma, the verdict);
``GET .../drift`` lists the job's drift checks, oldest first.

Both move the robot: one check at a time on this service, and none while a
calibration routine runs here (a 409). The request waits for the check (tens
of seconds on the simulated cell); the report is the response.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import anyio
from fastapi import APIRouter, HTTPException, status
from pydantic import BaseModel, Field

from service.api.deps import JobDep, ServicesDep
from service.auth import READ, WRITE
from service.drift import drift_history, drift_job
from service.registry import DeviceError
from service.routine import JobDirError
from service.verify import verify_job
from solver.documents.result import to_jsonable
from solver.verification import VerificationError

router = APIRouter(prefix="/v1/calibrations", tags=["verification"])
_checking = threading.Lock()


class CheckRequest(BaseModel):
    views: int = Field(3, ge=1, le=20, description="new poses to check at")
    dry_run: bool = Field(False, description="plan and check the poses only; nothing moves")


class DriftRequest(CheckRequest):
    views: int = Field(4, ge=1, le=20, description="re-check poses")


def _run_check(services: Any, job_id: str, check: Callable[..., dict], body: CheckRequest) -> dict:
    if services.jobs.running():
        raise HTTPException(status.HTTP_409_CONFLICT, detail="a calibration routine is running")
    if not _checking.acquire(blocking=False):
        raise HTTPException(status.HTTP_409_CONFLICT, detail="another check is running")
    try:
        report = check(services.jobs.job_dir(job_id), body.views, dry_run=body.dry_run)
    except (JobDirError, VerificationError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    except DeviceError as exc:
        raise HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, detail=str(exc)) from None
    finally:
        _checking.release()
    return to_jsonable(report)


def _check_route(kind: str, check: Callable[..., dict], model: type[CheckRequest]) -> None:
    """``POST /v1/calibrations/{id}/<kind>``: ``check`` on the job, the report returned."""

    async def route(job, services, body=None) -> dict:  # typed below
        request = body or model()
        return await anyio.to_thread.run_sync(_run_check, services, job.id, check, request)

    # the body's model is this route's own: annotations as objects, not as strings
    route.__annotations__ = {"job": JobDep, "services": ServicesDep, "body": model | None}
    route.__name__ = f"{kind}_calibration"
    route.__doc__ = f"{kind.capitalize()} the calibration at new poses (the module docstring)."
    router.post(f"/{{job_id}}/{kind}", dependencies=WRITE)(route)


_check_route("verify", verify_job, CheckRequest)
_check_route("drift", drift_job, DriftRequest)


@router.get("/{job_id}/drift", dependencies=READ)
def list_drift_checks(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """The job's drift checks, oldest first."""
    return to_jsonable({"checks": drift_history(services.jobs.job_dir(job.id))})
