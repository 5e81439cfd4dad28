"""The plan request: what the motion planner is asked, with every bound and default.

One typed schema, read by every layer that builds or checks a plan request:
the planner validates it on entry (:func:`validate_plan_request`), the HTTP API
takes :class:`PlanRequest` as the body of ``POST /v1/plans`` (FastAPI builds
its schema and its 422s from the annotations below) and :class:`PlanOptions`
(the same fields without the start) inside other bodies, and the CLI leaves
unset options to the defaults written here. Pydantic reads the constraints;
the classes themselves are plain frozen dataclasses, so building one never
raises and :func:`dataclasses.replace` works on them.

Frames: ``start_pose`` is ``T_base_tcp`` of the start in UR's ``[x, y, z, rx,
ry, rz]`` (metres, rotation vector in radians); ``T_camera_tcp_nominal`` maps
TCP-frame coordinates to camera-frame ones; ``scene_centre_base`` and the
workspace box are in the robot base frame. With ``mount: "fixed"`` (a camera fixed
in the cell watching a scene the TCP carries, docs/eye_to_hand.md)
``T_base_camera_nominal`` is the camera's pose in the base frame, the scene is
``scene_distance`` along its optical axis at the start, and ``T_camera_tcp_nominal``
is not used.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    create_model,
)

from solver.affine import thresholds as th
from solver.documents.observations import ObservationError
from solver.poses import POSITION_LIMIT_M, pose_problem

MIN_VIEWS = th.MIN_VIEWS_AFFINE
"""Fewest positions a plan request may ask for (the start included): seed 000 needs
two motions, hence three views, for a mono calibration (section 3); the stereo
planner needs two good view pairs, which three views are the fewest to give."""

MAX_VIEWS = 60
"""Most positions a plan request may ask for: the planner's order search is sized
for it (:data:`planner.margins.MAX_ORDER_SEARCH_STEPS`, 3540 moves at 60 views),
and 50 or 60 views from the default start plan in 3-4 s on one core (measured),
well inside the service's timeout. (The planner allowed 1..60, the HTTP API
3..50; 60 keeps every plan the CLI and the routine could make.)"""

ROBOT_MODELS = ("ur3e", "ur5e", "ur10e", "ur16e")
"""The arms the planner has kinematics for (``planner.kinematics.UR_MODELS``; a
test keeps the two lists equal)."""

PLAN_METHODS = ("affine", "stereo")
"""What a plan is designed for: seed 000's affine method (mono) or seed 001's (stereo)."""

MIN_SPEED = 0.005
"""Slowest tool speed (m/s) any limit, configuration or request may set: 5 mm/s. A
plan's displacements are 0.1-0.4 m, so at this speed one view takes up to 80 s and a
6-view routine over 5 min; anything slower is a typo or a unit mistake (1e-300 was
accepted and left a job ``moving`` until cancelled: issue 12, finding 8)."""

MAX_SPEED = 3.0
"""Fastest tool speed (m/s) any limit may set: ``ur_rtde``'s own bound on a
``moveL`` speed (``UR_TOOL_VELOCITY_MAX``), which it would refuse anyway."""

MIN_ACCELERATION = 0.05
"""Smallest tool acceleration (m/s^2) any limit may set: reaching the default 0.1 m/s
takes 2 s and 10 cm at it, so below it the ramps alone outlast a plan's displacement."""

MAX_ACCELERATION = 20.0
"""Largest tool acceleration (m/s^2) any limit may set: the plan request's bound since
issue 11, well under ``ur_rtde``'s ``UR_TOOL_ACCELERATION_MAX`` (150 m/s^2) and 16
times UR's own ``moveL`` default (1.2 m/s^2)."""


TRACKER_NOISE_PX = 0.026
"""Pixel noise (per image coordinate, 1-sigma) the plan's prediction assumes: the
tracker's error against the true projections on the simulated cell over the central
90 % of the image it tracks (issue 13), 0.026 px per coordinate at 5, 8 and 12 views
(bench/planner_accuracy.py, mono, 10-20 seeds each) since the simulated camera samples
its texture once (issue 13: the second resampling for the lens distortion made it
0.028). Tracking the 5 cm scene circle only, it was 0.05. The request's ``noise_px``
overrides it (a camera with more noise, a scene with less texture)."""

ACCURACY_UNITS = {"deg": "rotation_deg", "mm": "camera_centre_mm", "%": "fx_pct"}
"""The units of an accuracy written as text (``0.1deg,1mm,0.2%``) and the figure each
names; ``°`` is ``deg``, ``cm`` and ``m`` are converted to mm."""

_LENGTH_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


class PlanError(ObservationError):
    """A malformed plan request: like an observation error, ``field`` names the
    offending field (``start_pose``, ``limits.max_speed``, ``poses[3]``) and
    ``reason`` says what is wrong with it."""


def _plausible_pose(pose: list[float]) -> list[float]:
    problem = pose_problem(pose)
    if problem is not None:
        raise ValueError(problem)
    return pose


def _rigid(T: list[list[float]]) -> list[list[float]]:
    M = np.asarray(T)
    R = M[:3, :3]
    if not (
        np.allclose(M[3], [0, 0, 0, 1])
        and np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        and np.linalg.det(R) > 0
        and np.all(np.abs(M[:3, 3]) <= POSITION_LIMIT_M)
    ):
        raise ValueError("expected a rigid 4x4 transform")
    return T


def _above_workspace_min(hi: tuple[float, ...], info: ValidationInfo) -> tuple[float, ...]:
    lo = info.data.get("workspace_min")
    if lo is not None and not all(a < b for a, b in zip(lo, hi, strict=True)):
        raise ValueError("expected every coordinate above workspace_min")
    return hi


FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]
Pose = Annotated[
    list[FiniteFloat],
    Field(min_length=6, max_length=6, description="UR pose [x, y, z, rx, ry, rz] (m, rad)"),
    AfterValidator(_plausible_pose),
]
Coordinate = Annotated[float, Field(ge=-POSITION_LIMIT_M, le=POSITION_LIMIT_M)]
Vector3 = tuple[Coordinate, Coordinate, Coordinate]
Row4 = Annotated[list[FiniteFloat], Field(min_length=4, max_length=4)]
Transform = Annotated[list[Row4], Field(min_length=4, max_length=4), AfterValidator(_rigid)]
Pixels = Annotated[int, Field(gt=0, le=20000)]
Angle = Annotated[float, Field(gt=0.0, lt=180.0)]
_STRICT = ConfigDict(extra="forbid")
Tolerance = Annotated[float, Field(gt=0.0, lt=1e6)]


def parse_accuracy_text(text: Any) -> Any:
    """``"0.1deg,1mm,0.2%"`` (any of the three, any order; ``°``, ``cm``, ``m`` too) as
    :class:`PlanAccuracy`'s fields; anything but a string is left to the schema."""
    if not isinstance(text, str):
        return text
    fields: dict[str, float] = {}
    for part in text.replace(" ", "").split(","):
        unit = next((u for u in ("deg", "°", "mm", "cm", "m", "%") if part.endswith(u)), None)
        if unit is None or not part[: -len(unit)]:
            raise ValueError(
                f"expected numbers with units deg, mm (or cm, m) and %, like "
                f"0.1deg,1mm,0.2%; {part!r} has none"
            )
        try:
            value = float(part[: -len(unit)])
        except ValueError:
            raise ValueError(f"expected a number before {unit!r} in {part!r}") from None
        if unit in _LENGTH_TO_MM:
            name, value = "camera_centre_mm", value * _LENGTH_TO_MM[unit]
        else:
            name = ACCURACY_UNITS["deg" if unit == "°" else unit]
        if name in fields:
            raise ValueError(f"{name} given twice")
        fields[name] = value
    return fields


def _some_figure(accuracy: PlanAccuracy) -> PlanAccuracy:
    if all(getattr(accuracy, k) is None for k in ACCURACY_UNITS.values()):
        raise ValueError("expected at least one of rotation_deg, camera_centre_mm, fx_pct")
    return accuracy


@dataclass(frozen=True)
class PlanAccuracy:
    """The accuracy a plan must reach, as 1-sigma of the refinement's answer (its
    Cramér-Rao bound on the planned poses, planner/bound.py); a figure left out is not
    asked for. As text: ``"0.1deg,1mm,0.2%"``."""

    __pydantic_config__ = _STRICT

    rotation_deg: Annotated[Tolerance | None, Field(description="hand-eye rotation, deg")] = None
    camera_centre_mm: Annotated[
        Tolerance | None, Field(description="camera centre in the TCP frame, mm")
    ] = None
    fx_pct: Annotated[Tolerance | None, Field(description="focal length fx, %")] = None

    def text(self) -> str:
        """The accuracy as ``0.1 deg, 1 mm, 0.2 %`` (the figures asked for)."""
        units = {"rotation_deg": "deg", "camera_centre_mm": "mm", "fx_pct": "%"}
        return ", ".join(
            f"{getattr(self, k):g} {u}" for k, u in units.items() if getattr(self, k) is not None
        )


Accuracy = Annotated[
    PlanAccuracy | None,
    BeforeValidator(parse_accuracy_text),
    AfterValidator(lambda a: a if a is None else _some_figure(a)),
    Field(
        description="the fewest views whose predicted 1-sigma reach this (n_views is then "
        'ignored); also as text, "0.1deg,1mm,0.2%"'
    ),
]


@dataclass(frozen=True)
class PlanLimits:
    """The motion caps and workspace box a plan request carries (the drivers' limits,
    :class:`planner.limits.MotionLimits`, are these with the test they apply)."""

    __pydantic_config__ = _STRICT

    max_speed: Annotated[
        float, Field(ge=MIN_SPEED, le=MAX_SPEED, description="m/s, tool linear")
    ] = 0.10
    max_acceleration: Annotated[
        float, Field(ge=MIN_ACCELERATION, le=MAX_ACCELERATION, description="m/s^2")
    ] = 0.5
    workspace_min: Vector3 = (-0.9, -0.9, -0.2)  # base frame, m
    workspace_max: Annotated[Vector3, AfterValidator(_above_workspace_min)] = (0.9, 0.9, 1.2)


@dataclass(frozen=True)
class PlanRequest:
    """What the planner needs to know: the start and a rough description of the cell."""

    __pydantic_config__ = _STRICT

    start_pose: Pose  # T_base_tcp of the start
    robot: Literal[ROBOT_MODELS] = "ur5e"  # type: ignore[valid-type]
    scene_distance: Annotated[
        float, Field(gt=0.0, le=5.0, description="m along the optical axis at the start")
    ] = 0.5
    scene_radius: Annotated[float, Field(gt=0.0, le=2.0, description="m")] = 0.05
    scene_centre_base: Annotated[
        Vector3 | None, Field(description="base frame, m; overrides scene_distance")
    ] = None
    n_views: Annotated[
        int, Field(ge=MIN_VIEWS, le=MAX_VIEWS, description="positions including the start")
    ] = 6
    method: Literal[PLAN_METHODS] = "affine"  # type: ignore[valid-type]
    T_camera_tcp_nominal: Annotated[
        Transform | None, Field(description="None: camera axes = TCP axes")
    ] = None
    image_size: tuple[Pixels, Pixels] = (1280, 960)  # width, height
    mount: Literal["hand", "fixed"] = "hand"  # fixed: eye-to-hand (planner.eye_to_hand)
    T_base_camera_nominal: Annotated[
        Transform | None, Field(description="mount fixed: the camera's pose in the base frame")
    ] = None
    fov_deg: tuple[Angle, Angle] = (60.0, 47.0)  # horizontal, vertical
    limits: PlanLimits = field(default_factory=PlanLimits)
    noise_px: Annotated[
        float, Field(ge=0.0, lt=100.0, description="px per coordinate, for the prediction")
    ] = TRACKER_NOISE_PX
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    accuracy: Accuracy = None


_REQUEST = TypeAdapter(PlanRequest)
_LIMITS = TypeAdapter(PlanLimits)
_POSE = TypeAdapter(Pose)


def _error(exc: ValidationError, prefix: str = "") -> PlanError:
    """The first of pydantic's errors as a :class:`PlanError` naming the field: the
    dotted path up to the first index (``fov_deg``, ``limits.workspace_max``)."""
    err = exc.errors()[0]
    names = []
    for part in err["loc"]:
        if isinstance(part, int):
            break
        names.append(str(part))
    where = prefix + ".".join(names) if names else prefix or "(request)"
    message = err["msg"].removeprefix("Value error, ")  # a validator's own ValueError
    return PlanError(where, f"{message}, got {err.get('input')!r}")


def validate_plan_request(request: PlanRequest) -> PlanRequest:
    """``request`` checked against every bound above, with its values coerced (lists to
    tuples, integral floats to ints); :class:`PlanError` names the first bad field."""
    try:
        return _REQUEST.validate_python(dataclasses.asdict(request))
    except ValidationError as exc:
        raise _error(exc) from None


def validate_limits(limits: PlanLimits, where: str = "limits.") -> PlanLimits:
    """``limits`` checked against every bound above (:class:`PlanError` names the field
    after ``where``); the one check of motion limits, whoever states them."""
    try:
        return _LIMITS.validate_python(dataclasses.asdict(limits))
    except ValidationError as exc:
        raise _error(exc, where) from None


def validate_pose(pose: Any, where: str) -> list[float]:
    """One UR pose checked as :data:`Pose`; :class:`PlanError` names ``where``."""
    try:
        return _POSE.validate_python(pose)
    except ValidationError as exc:
        raise _error(exc, where) from None


class _Options(BaseModel):
    model_config = _STRICT

    def plan_request_fields(self, only_set: bool = False) -> dict[str, Any]:
        """:class:`PlanRequest` keyword arguments (all given, or those the client set)."""
        names = self.model_fields_set if only_set else type(self).model_fields
        fields = {name: getattr(self, name) for name in names}
        if fields.get("limits") is None:
            fields.pop("limits", None)
        return fields


def _options_model() -> type[BaseModel]:
    """:class:`PlanRequest`'s fields but the start, as a pydantic model (which fields a
    client set is known): ``limits`` defaults to ``None``, "not given" (the planner's
    defaults, or for a calibration the service's configured caps)."""
    hints = typing.get_type_hints(PlanRequest, include_extras=True)
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(PlanRequest):
        if f.name == "start_pose":
            continue
        if f.name == "limits":
            fields[f.name] = (hints[f.name] | None, None)
        else:
            fields[f.name] = (hints[f.name], f.default)
    return create_model("PlanOptions", __base__=_Options, __doc__=_OPTIONS_DOC, **fields)


_OPTIONS_DOC = "What the planner needs besides the start pose (:class:`PlanRequest`'s fields)."
PlanOptions = _options_model()
