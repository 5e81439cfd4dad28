"""The HTTP API's contract: pydantic models of every request and response body.

Bodies are validated here, at the edge (finite numbers, bounded sizes, named
devices rather than URLs); inside, the service trusts them. The observation
document of ``POST /v1/solve`` has its one schema in the solver
(:class:`solver.documents.observations.ObservationsDocument`), which also
gives its OpenAPI.

Poses are UR's ``[x, y, z, rx, ry, rz]`` (``T_base_tcp``: metres, rotation
vector in radians).
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, model_validator

from drivers.interfaces import MotionLimits
from service.store import JOB_STATES, JobRecord
from solver.methods import METHODS
from solver.poses import POSITION_LIMIT_M, pose_problem


def _plausible_pose(pose: list[float]) -> list[float]:
    problem = pose_problem(pose)
    if problem is not None:
        raise ValueError(problem)
    return pose


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Pose = Annotated[
    list[FiniteFloat],
    Field(min_length=6, max_length=6, description="UR pose [x, y, z, rx, ry, rz] (m, rad)"),
    AfterValidator(_plausible_pose),
]
Coordinate = Annotated[float, Field(ge=-POSITION_LIMIT_M, le=POSITION_LIMIT_M)]
Vector3 = Annotated[list[Coordinate], Field(min_length=3, max_length=3)]
DeviceName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]{1,64}$")]
JobId = Annotated[str, Field(pattern=r"^[0-9a-f]{32}$")]
MethodName = Literal[(*sorted(METHODS), "auto")]  # type: ignore[valid-type]
Eq10Form = Literal["substituted", "paper"]
RobotModel = Literal["ur3e", "ur5e", "ur10e", "ur16e"]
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


# --------------------------------------------------------------------------- solve


class ResultDocument(BaseModel):
    """``motioncal.result/1`` (solver/result.py): estimates are null unless ``verdict == "ok"``."""

    model_config = ConfigDict(extra="allow")

    format: Literal["motioncal.result/1"]
    method: str
    verdict: str
    warnings: list[str]
    intrinsics: dict[str, Any] | None
    hand_eye: dict[str, Any] | None
    points_tcp: dict[str, list[float | None]] | None
    diagnostics: dict[str, Any]


# --------------------------------------------------------------------------- plans


class MotionLimitsModel(Strict):
    max_speed: float = Field(MotionLimits().max_speed, gt=0, le=3.0)
    max_acceleration: float = Field(MotionLimits().max_acceleration, gt=0, le=20.0)
    workspace_min: Vector3 = list(MotionLimits().workspace_min)
    workspace_max: Vector3 = list(MotionLimits().workspace_max)

    def to_limits(self) -> MotionLimits:
        return MotionLimits(
            self.max_speed,
            self.max_acceleration,
            tuple(self.workspace_min),  # type: ignore[arg-type]
            tuple(self.workspace_max),  # type: ignore[arg-type]
        )


class PlanOptions(Strict):
    """What the planner needs besides the start pose (planner.PlanRequest)."""

    robot: RobotModel = "ur5e"
    scene_distance: float = Field(0.5, gt=0.0, le=5.0, description="m along the optical axis")
    scene_radius: float = Field(0.05, gt=0.0, le=2.0, description="m")
    scene_centre_base: Vector3 | None = None
    n_views: int = Field(6, ge=3, le=50)
    method: Literal["affine", "stereo"] = "affine"
    T_camera_tcp_nominal: (
        Annotated[
            list[Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]],
            Field(min_length=4, max_length=4),
        ]
        | None
    ) = None
    image_size: tuple[
        Annotated[int, Field(gt=0, le=20000)], Annotated[int, Field(gt=0, le=20000)]
    ] = (
        1280,
        960,
    )
    fov_deg: tuple[Annotated[float, Field(gt=0, lt=180)], Annotated[float, Field(gt=0, lt=180)]] = (
        60.0,
        47.0,
    )
    limits: MotionLimitsModel | None = None
    noise_px: float = Field(0.5, ge=0.0, lt=100.0)
    seed: int = Field(0, ge=0, le=2**32 - 1)

    @model_validator(mode="after")
    def _rigid_mount(self) -> PlanOptions:
        if self.T_camera_tcp_nominal is not None:
            T = np.asarray(self.T_camera_tcp_nominal)
            R = T[:3, :3]
            if not (
                np.allclose(T[3], [0, 0, 0, 1])
                and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
                and np.linalg.det(R) > 0
                and np.all(np.abs(T[:3, 3]) <= POSITION_LIMIT_M)
            ):
                raise ValueError("T_camera_tcp_nominal: expected a rigid 4x4 transform")
        return self

    def plan_request_fields(self, only_set: bool = False) -> dict[str, Any]:
        """``planner.PlanRequest`` keyword arguments (all, or those the client set)."""
        include = set(self.model_fields_set) if only_set else None
        fields = self.model_dump(include=include, exclude={"limits", "start_pose"})
        for key in ("image_size", "fov_deg"):
            if key in fields:
                fields[key] = tuple(fields[key])
        if self.limits is not None:
            fields["limits"] = self.limits.to_limits()
        return fields


class PlanRequestModel(PlanOptions):
    """``POST /v1/plans``: plan views from a start pose and a rough scene."""

    start_pose: Pose


class PlanCheckRequest(Strict):
    """``POST /v1/plans/check``: the planner's condition checks on given poses."""

    poses: Annotated[list[Pose], Field(min_length=1, max_length=MAX_POSES)]
    options: PlanOptions = Field(default_factory=PlanOptions)


class PlanDocument(BaseModel):
    poses: list[list[float]]
    verdict: str
    reasons: list[str]
    predicted: dict[str, Any]


# --------------------------------------------------------------------------- calibrations


class CalibrationRequest(Strict):
    """``POST /v1/calibrations``: run the routine on configured devices (or a dry run)."""

    robot: DeviceName | None = Field(None, description="a configured robot; default the first")
    camera: DeviceName | None = Field(None, description="a configured camera; default the first")
    method: MethodName = "auto"  # type: ignore[valid-type]
    dry_run: bool = False
    speed: float | None = Field(None, gt=0.0, description="m/s; at most the configured cap")
    acceleration: float | None = Field(None, gt=0.0, description="m/s^2; at most the cap")
    start_pose: Pose | None = Field(None, description="default: where the arm is")
    poses: Annotated[list[Pose], Field(min_length=3, max_length=MAX_POSES)] | None = Field(
        None, description="the operator's own poses (checked); default: planned"
    )
    plan: PlanOptions = Field(default_factory=PlanOptions)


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

    @classmethod
    def of(cls, job: JobRecord, **extra: Any) -> Any:
        return cls(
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
    answers: bool
    busy_with: str | None = Field(None, description="the job that holds the device")
    error: str | None = None


class Devices(BaseModel):
    robots: list[DeviceStatus]
    cameras: list[DeviceStatus]
