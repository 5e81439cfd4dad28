"""The HTTP API's contract: pydantic models of every request and response body.

Bodies are validated here, at the edge (finite numbers, bounded sizes, named
devices rather than URLs); inside, the service trusts them. The observation
document of ``POST /v1/solve`` has its one schema in the solver
(:class:`solver.documents.observations.ObservationsDocument`), which also
gives its OpenAPI.

Poses are UR's ``[x, y, z, rx, ry, rz]`` (``T_base_tcp``: metres, rotation
vector in radians). The plan request is not defined here: ``POST /v1/plans``
takes :class:`solver.documents.plan_request.PlanRequest` itself, other bodies
its :class:`~solver.documents.plan_request.PlanOptions`.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from planner.limits import (
    MAX_ACCELERATION,
    MAX_SPEED,
    MIN_ACCELERATION,
    MIN_SPEED,
)
from service.store import JOB_STATES, JobRecord
from solver.documents.plan_request import PlanOptions, Pose
from solver.documents.result import ResultDocument
from solver.methods import METHODS
from solver.stereo.method import FORMULAS

DeviceName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
JobId = Annotated[str, Field(pattern=r"^[0-9a-f]{32}$")]
MethodName = Literal[(*sorted(METHODS), "auto")]  # type: ignore[valid-type]
Eq10Form = Literal["substituted", "paper"]
FormulaName = Literal[FORMULAS]  # type: ignore[valid-type]
MAX_POSES = 200


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# --------------------------------------------------------------------------- errors


class ErrorBody(BaseModel):
    detail: str


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str
    type: str
    field: str | None = Field(None, description="the field path, e.g. views[3].tcp_pose")


class ValidationErrorBody(BaseModel):
    detail: list[FieldError]


# --------------------------------------------------------------------------- health


class Health(BaseModel):
    status: Literal["ok"]


class Ready(BaseModel):
    status: Literal["ready", "not_ready"]
    checks: dict[str, bool]


# --------------------------------------------------------------------------- plans


class PlanCheckRequest(Strict):
    """``POST /v1/plans/check``: the planner's condition checks on given poses."""

    poses: Annotated[list[Pose], Field(min_length=1, max_length=MAX_POSES)]
    options: PlanOptions = Field(default_factory=PlanOptions)


# --------------------------------------------------------------------------- calibrations


class CalibrationRequest(Strict):
    """``POST /v1/calibrations``: run the routine on configured devices (or a dry run)."""

    robot: DeviceName | None = Field(None, description="a configured robot; default the first")
    camera: DeviceName | None = Field(None, description="a configured camera; default the first")
    method: MethodName = "auto"  # type: ignore[valid-type]
    dry_run: bool = False
    speed: float | None = Field(
        None,
        ge=MIN_SPEED,
        le=MAX_SPEED,
        description="m/s; at most the configured cap",
    )
    acceleration: float | None = Field(
        None,
        ge=MIN_ACCELERATION,
        le=MAX_ACCELERATION,
        description="m/s^2; at most the configured cap",
    )
    start_pose: Pose | None = Field(None, description="default: where the arm is")
    poses: Annotated[list[Pose], Field(min_length=3, max_length=MAX_POSES)] | None = Field(
        None, description="the operator's own poses (checked); default: planned"
    )
    plan: PlanOptions = Field(default_factory=PlanOptions)
    factory: dict[str, Any] | None = Field(
        None, description="refine: an OAK's calibration (depthai JSON) to start from"
    )
    factory_prior: str | None = Field(
        None, max_length=500, description="with factory: prior 1-sigma, e.g. fx=0.5,cx=2"
    )


JobState = Literal[JOB_STATES]  # type: ignore[valid-type]


def _time(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, UTC)


class JobSummary(BaseModel):
    id: str
    state: JobState  # type: ignore[valid-type]
    robot: str | None
    camera: str | None
    dry_run: bool
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    progress: dict[str, Any] | None
    verdict: str | None
    error: str | None
    method: str | None = Field(None, description="the method asked for")
    views: int | None = Field(None, description="the views planned or given")

    @classmethod
    def of(cls, job: JobRecord, **extra: Any) -> Any:
        request = job.request or {}
        planned = (job.plan or {}).get("poses") or request.get("poses")
        views = len(planned) if planned else (request.get("plan") or {}).get("n_views")
        return cls(
            method=request.get("method"),
            views=views,
            id=job.id,
            state=job.state,
            robot=job.robot,
            camera=job.camera,
            dry_run=job.dry_run,
            created_at=_time(job.created_at),
            started_at=_time(job.started_at),
            finished_at=_time(job.finished_at),
            progress=job.progress,
            verdict=job.verdict,
            error=job.error,
            **extra,
        )


class JobDetail(JobSummary):
    request: dict[str, Any]
    plan: dict[str, Any] | None
    result: ResultDocument | None


class JobList(BaseModel):
    jobs: list[JobSummary]
    total: int
    limit: int
    offset: int


# --------------------------------------------------------------------------- devices


class DeviceStatus(BaseModel):
    name: str
    kind: Literal["robot", "camera"]
    url: str
    model: str | None = None
    answers: bool | None = Field(
        description="answered the probe, or (without one) is open here without a fault; "
        "null: not known (not probed, not open)"
    )
    busy_with: str | None = Field(None, description="the job that holds the device")
    error: str | None = None


class Devices(BaseModel):
    robots: list[DeviceStatus]
    cameras: list[DeviceStatus]
