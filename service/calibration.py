"""One calibration, from what the operator asked for to the job directory.

``motioncal calibrate`` / ``motioncal demo`` (:mod:`service.commands.calibrate`)
and the service's job manager (:class:`service.jobs.JobManager`) both run
:func:`calibrate`:

1. open the arm and the camera by URL through :mod:`service.registry`;
2. the plan request (:func:`plan_request`), the one place where the overrides
   are merged, in this order: the planner's defaults, what the devices say
   (:func:`plan_request_for`: model, workspace limits, nominal mount, field of
   view, image size, where the arm is), the configuration (the robot's model,
   the motion limits: :class:`CalibrationSpec` ``robot`` / ``limits``), then
   what the operator set (CLI flags or the HTTP request:
   :class:`CalibrationSpec` ``plan``, ``method``, ``start_pose``, ``poses``);
3. plan the views (:func:`planner.plan`), or check the operator's poses
   (:func:`planner.check`);
4. the caller sees the plan and says where the job directory is (or stops);
5. the routine (:func:`service.routine.run_routine`): move, grab, track, solve,
   everything written to the job directory;
6. the devices are closed, whatever happened (and the arm stopped when an error
   escapes).

The job directory keeps what a later command needs: ``job.json`` (the devices,
the method and the motion caps, :func:`job_record`), ``plan.json``,
``observations.json`` (with ``meta["devices"]``: the camera's name and socket,
the arm's TCP offset, what the exports record) and the frames.
:func:`resume` goes on with an interrupted job from the view where it stopped.
A device that does not answer is a :class:`~service.registry.DeviceError`, also
when it stops answering before the routine starts.

The CLI and the HTTP path only translate their inputs into a
:class:`CalibrationSpec`; neither applies defaults of its own. Poses are
``T_base_tcp`` in UR's ``[x, y, z, rx, ry, rz]``. The routine's contract is in
docs/contracts.md (ROUTINE).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.interfaces import Arm, Camera
from planner import Plan, PlanError, PlanRequest, check, plan
from planner.limits import MotionLimits
from service.config import Device
from service.factory_request import FACTORY_FILE, routine_solve_options
from service.registry import device_errors, open_arm, open_camera
from service.routine import (
    EventSink,
    JobDirError,
    RoutineOutcome,
    read_job_observations,
    read_job_plan,
    run_routine,
)
from solver.documents.observations import Observations
from solver.documents.plan_request import PLAN_METHODS
from solver.poses import matrix_to_pose, pose_to_matrix

JOB_FILE = "job.json"
"""The job's record in its directory (:func:`job_record`), what :func:`resume` reads."""

JOB_FORMAT = "motioncal.job/1"

REQUEST_ARGS = ("n_views", "scene_distance", "scene_radius", "noise_px", "seed")
"""Plan request fields the operator may set that :func:`plan_request_for` takes as
arguments; the others replace the request's fields afterwards."""


@dataclass(frozen=True)
class CalibrationSpec:
    """A calibration as asked for: the devices (``model`` of a configured robot), the
    configured motion limits (``None``: the driver's), and what the operator set
    (``None`` / absent: the default of :func:`plan_request`)."""

    robot: Device
    camera: Device
    limits: MotionLimits | None = None
    method: str = "auto"  # the solver's method (solver.methods.solve)
    dry_run: bool = False
    speed: float | None = None  # m/s; None: the motion limits' max_speed
    acceleration: float | None = None  # m/s^2; None: the limits' max_acceleration
    start_pose: list[float] | None = None  # None: where the arm is
    poses: list[list[float]] | None = None  # the operator's own poses, checked; None: planned
    plan: dict[str, Any] = field(default_factory=dict)  # PlanRequest fields the operator set
    factory: dict[str, Any] | None = None  # a depthai calibration the refinement starts from
    factory_prior: str | None = None  # its prior 1-sigma (service.oak_calibration.parse_prior)
    solve: bool = True  # False: gather and track only (a re-check, service.verify)


class PlanningError(ValueError):
    """The plan request or the planner refused what was asked (the cause is chained)."""


@dataclass
class CalibrationOutcome:
    """The plan, what the routine did (``None`` when the caller stopped after the plan)
    and, on a simulated camera, its ground truth."""

    plan: Plan
    routine: RoutineOutcome | None = None
    ground_truth: Any = None


class CalibrationHooks:
    """What the caller of :func:`calibrate` does between the steps: the CLI prints and
    waits on a terminal, the job manager stores. A caller must say where the job
    directory is (:meth:`planned`); the others default to no events, no cancel and the
    routine run in the calling thread."""

    on_event: EventSink | None = None
    cancel: threading.Event | None = None

    def planned(self, the_plan: Plan) -> Path | None:
        """The job directory to run ``the_plan`` in; ``None`` stops before the routine."""
        raise NotImplementedError

    def run(self, routine: Callable[[], RoutineOutcome]) -> RoutineOutcome:
        """Run the routine (the CLI runs it in a thread and turns Ctrl-C into a cancel)."""
        return routine()


# --------------------------------------------------------------------------- the merge


def plan_request_for(
    arm: Arm,
    camera: Camera,
    *,
    method: str = "auto",
    robot: str | None = None,
    limits: MotionLimits | None = None,
    **fields: Any,
) -> PlanRequest:
    """A :class:`PlanRequest` for these devices, starting where the arm is now; ``fields``
    (``n_views``, ``scene_distance``, ``scene_radius``, ``noise_px``, ``seed``) set what
    the operator gave, the others keep the request's own defaults.

    The robot model, the workspace limits, the nominal camera mount and the
    field of view are taken from the devices when they say them (``model``,
    ``limits``, ``nominal_T_camera_tcp``, ``fov_deg`` attributes), else the
    planner's defaults; a camera fixed in the cell says so (``mount``), its nominal
    pose (``nominal_T_base_camera``) and where the tool presents the scene to it
    (``start_pose``, else where the arm is). ``method="auto"`` plans for the rig: stereo for a pair.
    """
    model = getattr(arm, "model", None)
    robot = robot or getattr(model, "name", None)
    limits = limits or getattr(arm, "limits", None)
    nominal = getattr(camera, "nominal_T_camera_tcp", None)
    fov = getattr(camera, "fov_deg", None)
    plan_method = ("stereo" if camera.stereo else "affine") if method == "auto" else method
    from_devices: dict[str, Any] = {"robot": robot, "limits": limits}
    from_devices.update(fixed_camera_fields(camera))
    if fov is not None:
        from_devices["fov_deg"] = tuple(float(v) for v in fov)
    given = {k: v for k, v in from_devices.items() if v is not None}
    start = getattr(camera, "start_pose", None) or arm.actual_tcp_pose()
    return PlanRequest(
        start_pose=[float(v) for v in start],
        method=plan_method,
        T_camera_tcp_nominal=None if nominal is None else np.asarray(nominal).tolist(),
        image_size=tuple(camera.image_size),
        **given,
        **fields,
    )


def fixed_camera_fields(camera: Camera) -> dict[str, Any]:
    """What a camera fixed in the cell says of itself (``mount == "fixed"``): the mount
    and its nominal pose in the base frame (``nominal_T_base_camera``), for the
    eye-to-hand planner (:mod:`planner.eye_to_hand`); nothing for a camera on the hand."""
    if getattr(camera, "mount", "hand") != "fixed":
        return {}
    nominal = getattr(camera, "nominal_T_base_camera", None)
    fields: dict[str, Any] = {"mount": "fixed"}
    if nominal is not None:
        fields["T_base_camera_nominal"] = np.asarray(nominal, dtype=float).tolist()
    return fields


def plan_request(spec: CalibrationSpec, arm: Arm, camera: Camera) -> PlanRequest:
    """The plan request: the devices' defaults, the configuration, then the operator's
    fields (see the module docstring). The planner's method is the operator's
    ``plan["method"]``, else the solver's method when it is one the planner
    designs for (affine, stereo), else the rig's (``auto``)."""
    overrides = dict(spec.plan)
    passed = {k: overrides.pop(k) for k in REQUEST_ARGS if k in overrides}
    method = overrides.pop("method", spec.method if spec.method in PLAN_METHODS else "auto")
    request = plan_request_for(
        arm, camera, method=method, robot=spec.robot.model, limits=spec.limits, **passed
    )
    if spec.poses is not None:
        overrides["start_pose"] = list(spec.poses[0])
    elif spec.start_pose is not None:
        overrides["start_pose"] = list(spec.start_pose)
    request = dataclasses.replace(request, **overrides)
    device_mount = getattr(camera, "mount", None)
    if device_mount is not None and device_mount != request.mount:
        raise PlanError("mount", f"{request.mount!r}, but the camera is {device_mount!r}")
    return request


def plan_for(spec: CalibrationSpec, arm: Arm, camera: Camera) -> Plan:
    """Plan the views, or check the operator's poses; :class:`PlanningError` if refused."""
    try:
        with device_errors("arm", spec.robot.url):  # the arm's pose could not be read
            request = plan_request(spec, arm, camera)
    except (PlanError, KeyError, ValueError) as exc:
        raise PlanningError(str(exc)) from exc
    try:
        if spec.poses is not None:
            return check([list(p) for p in spec.poses], request)
        return plan(request)
    except (PlanError, KeyError, ValueError) as exc:
        raise PlanningError(str(exc)) from exc


def motion_caps(spec: CalibrationSpec, arm: Arm) -> tuple[float, float]:
    """The routine's speed and acceleration: the operator's, else the motion limits'."""
    limits = spec.limits or getattr(arm, "limits", None) or MotionLimits()
    speed = limits.max_speed if spec.speed is None else spec.speed
    acceleration = limits.max_acceleration if spec.acceleration is None else spec.acceleration
    return speed, acceleration


# --------------------------------------------------------------------------- the sequence


def calibrate(spec: CalibrationSpec, hooks: CalibrationHooks) -> CalibrationOutcome:
    """Open the devices, plan, let ``hooks`` see the plan, run the routine, close the
    devices (the module docstring's steps). Raises what opening the devices raises
    (:class:`~service.registry.DeviceUrlError` for a bad URL,
    :class:`~service.registry.DeviceError` for a device that does not answer) and
    :class:`PlanningError`; the routine's own failures are in its outcome."""
    return with_devices(spec, lambda arm, camera: _plan_and_run(spec, arm, camera, hooks))


def with_devices(
    spec: CalibrationSpec, body: Callable[[Arm, Camera], CalibrationOutcome]
) -> CalibrationOutcome:
    """``body(arm, camera)`` with the spec's devices open; the arm stopped when an error
    escapes, both closed whatever happened."""
    with device_errors("arm", spec.robot.url):
        arm = open_arm(spec.robot.url, spec.limits)
    camera: Camera | None = None
    try:
        with device_errors("camera", spec.camera.url):
            camera = open_camera(spec.camera.url, arm)
        return body(arm, camera)
    except Exception:
        with contextlib.suppress(Exception):
            arm.stop()
        raise
    finally:
        for device in (camera, arm):
            if device is not None:
                with contextlib.suppress(Exception):
                    device.close()


def _plan_and_run(
    spec: CalibrationSpec,
    arm: Arm,
    camera: Camera,
    hooks: CalibrationHooks,
    resumed: tuple[Plan, Observations | None] | None = None,
) -> CalibrationOutcome:
    the_plan = plan_for(spec, arm, camera) if resumed is None else resumed[0]
    outcome = CalibrationOutcome(the_plan, ground_truth=getattr(camera, "ground_truth", None))
    job_dir = hooks.planned(the_plan)
    if job_dir is None:
        return outcome
    speed, acceleration = motion_caps(spec, arm)
    Path(job_dir).mkdir(parents=True, exist_ok=True)
    record = job_record(spec, speed, acceleration)
    (Path(job_dir) / JOB_FILE).write_text(json.dumps(record, indent=1), encoding="utf-8")
    if spec.factory is not None:
        (Path(job_dir) / FACTORY_FILE).write_text(json.dumps(spec.factory), encoding="utf-8")
    solve_options = routine_solve_options(spec.method, spec.factory, spec.factory_prior)

    def routine() -> RoutineOutcome:
        return run_routine(
            arm, camera, the_plan, job_dir, method=spec.method, speed=speed,
            acceleration=acceleration, dry_run=spec.dry_run, on_event=hooks.on_event,
            cancel=hooks.cancel, gathered=None if resumed is None else resumed[1],
            meta={"devices": device_record(spec, arm, camera)}, solve_options=solve_options,
            solve_views=spec.solve,
        )  # fmt: skip

    outcome.routine = hooks.run(routine)
    return outcome


# --------------------------------------------------------------------------- the job's record


def job_record(spec: CalibrationSpec, speed: float, acceleration: float) -> dict[str, Any]:
    """What :func:`resume` needs to go on with a job: the devices (names, URLs, the
    robot's model), the solver's method and the motion caps in force (m/s, m/s^2)."""
    return {
        "format": JOB_FORMAT,
        "robot": dataclasses.asdict(spec.robot),
        "camera": dataclasses.asdict(spec.camera),
        "method": spec.method,
        "speed_m_s": speed,
        "acceleration_m_s2": acceleration,
        **({"factory": FACTORY_FILE, "factory_prior": spec.factory_prior} if spec.factory else {}),
    }


def device_record(spec: CalibrationSpec, arm: Arm, camera: Camera) -> dict[str, Any]:
    """The devices as the observations' ``meta["devices"]`` records them, for the
    exports: the camera's name (the configured device's, else its URL) and, for an
    OAK, the socket of its mono stream; the arm's TCP offset in force
    (``T_flange_tcp`` as a UR pose, m and rad) when the driver reads it."""
    camera_doc: dict[str, Any] = {"name": spec.camera.name, "url": spec.camera.url}
    socket = _camera_socket(camera)
    if socket is not None:
        camera_doc["socket"] = socket
    arm_doc: dict[str, Any] = {"name": spec.robot.name, "url": spec.robot.url}
    T_flange_tcp = getattr(arm, "T_flange_tcp", None)
    if T_flange_tcp is not None:
        arm_doc["tcp_offset"] = [float(v) for v in matrix_to_pose(np.asarray(T_flange_tcp))]
    return {"camera": camera_doc, "robot": arm_doc}


def _camera_socket(camera: Camera) -> str | None:
    """The socket of a mono OAK's stream, from its factory calibration (``CAM_A``...)."""
    describe = getattr(camera, "metadata", None)
    if camera.stereo or not callable(describe):
        return None
    with contextlib.suppress(Exception):
        meta = describe()
        streams = (meta.get("factory_calibration") or {}).get("streams") or {}
        stream = streams.get("rgb") if meta.get("mode") == "rgb" else None
        if isinstance(stream, dict) and isinstance(stream.get("socket"), str):
            return stream["socket"]
    return None


def _read_factory(job_dir: Path, record: dict[str, Any]) -> dict[str, Any] | None:
    """The factory calibration a job starts its refinement from (``FACTORY_FILE``)."""
    if not record.get("factory"):
        return None
    return json.loads((job_dir / FACTORY_FILE).read_text(encoding="utf-8"))


def read_job(job_dir: Path) -> tuple[CalibrationSpec, Plan, Observations]:
    """An interrupted job's spec, plan and gathered views (those whose frames are saved);
    :class:`~service.routine.JobDirError` names the file at fault."""
    job_dir = Path(job_dir)
    path = job_dir / JOB_FILE
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        spec = CalibrationSpec(
            robot=Device(**doc["robot"]),
            camera=Device(**doc["camera"]),
            method=str(doc["method"]),
            speed=float(doc["speed_m_s"]),
            acceleration=float(doc["acceleration_m_s2"]),
            factory=_read_factory(job_dir, doc),
            factory_prior=doc.get("factory_prior"),
        )
    except OSError as exc:
        raise JobDirError(f"{path}: cannot read: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise JobDirError(f"{path}: not a {JOB_FORMAT} record: {exc}") from None
    the_plan = read_job_plan(job_dir)
    gathered = read_job_observations(job_dir)
    frames = gathered.meta.get("frames") or []
    saved = [f for f in frames if (job_dir / f).is_file()]
    views = gathered.views[: len(saved)]
    if not views:
        raise JobDirError(f"{job_dir}: no view was gathered; start a new calibration")
    return spec, the_plan, dataclasses.replace(gathered, views=views)


def _finished(job_dir: Path, the_plan: Plan, gathered: Observations) -> RoutineOutcome | None:
    """A job with every view gathered and solved: its outcome as it was kept (nothing is
    left to resume), else ``None``."""
    path = job_dir / "result.json"
    if len(gathered.views) < len(the_plan.poses) or not path.is_file():
        return None
    try:
        result = json.loads(path.read_text(encoding="utf-8"))
        observations = json.loads((job_dir / "observations.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None  # a result that cannot be read: solve again
    if not isinstance(result, dict) or "verdict" not in result:
        return None
    return RoutineOutcome("succeeded", the_plan, observations, result, None)


def resume(
    job_dir: Path, hooks: CalibrationHooks, limits: MotionLimits | None = None
) -> CalibrationOutcome:
    """Go on with the interrupted job in ``job_dir`` from the view where it stopped: the
    same devices, plan, method and motion caps (``job.json``); the views gathered
    are kept, the next ones gathered, then every view tracked and solved. A job that
    finished (every view gathered, ``result.json`` written) is not run again: its
    kept outcome is returned, no device opened. ``limits``: the configured motion
    limits (the service's; default the driver's)."""
    spec, the_plan, gathered = read_job(job_dir)
    spec = dataclasses.replace(spec, limits=limits)
    finished = _finished(Path(job_dir), the_plan, gathered)
    if finished is not None:
        return CalibrationOutcome(the_plan, finished)
    resumed = (the_plan, gathered)
    return with_devices(spec, lambda arm, camera: _plan_and_run(spec, arm, camera, hooks, resumed))


# --------------------------------------------------------------------------- a re-check

NEW_POSE_MM = 5.0
"""A re-check pose closer than 5 mm (and :data:`NEW_POSE_DEG`) to one the calibration
used is not new: the tracker's and the robot's errors there are the calibration's."""

NEW_POSE_DEG = 2.0

RECHECK_SEEDS = 16
"""Planner seeds tried for a re-check design whose poses are all new."""


def is_new_pose(pose: list[float], used: list[list[float]]) -> bool:
    """``pose`` is at least :data:`NEW_POSE_MM` or :data:`NEW_POSE_DEG` from every ``used``."""
    T = pose_to_matrix(pose)
    for other in used:
        D = np.linalg.inv(pose_to_matrix(other)) @ T
        angle = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)))
        if np.linalg.norm(D[:3, 3]) * 1e3 < NEW_POSE_MM and angle < NEW_POSE_DEG:
            return False
    return True


def recheck_plan(
    spec: CalibrationSpec, arm: Arm, camera: Camera, used: list[list[float]], n_views: int
) -> Plan:
    """The planner's design of ``n_views`` views after the start (where the arm is), with
    the first seed (of :data:`RECHECK_SEEDS`) whose poses are all new (:func:`is_new_pose`),
    else the one with the most new poses; checked like any plan."""
    best: Plan | None = None
    best_new = -1
    for seed in range(1, RECHECK_SEEDS + 1):
        fields = {**spec.plan, "n_views": n_views + 1, "seed": seed}
        candidate = plan_for(dataclasses.replace(spec, plan=fields), arm, camera)
        new = sum(is_new_pose(p, used) for p in candidate.poses[1:])
        if new > best_new:
            best, best_new = candidate, new
        if new == n_views:
            break
    assert best is not None
    return best


def recheck(
    spec: CalibrationSpec, hooks: CalibrationHooks, used: list[list[float]], n_views: int
) -> CalibrationOutcome:
    """Gather and track ``n_views`` views at poses the calibration did not use
    (:func:`recheck_plan`), through the routine and its motion checks (a dry run stops
    after them); nothing is solved. :func:`calibrate`'s errors."""
    spec = dataclasses.replace(spec, solve=False)

    def body(arm: Arm, camera: Camera) -> CalibrationOutcome:
        the_plan = recheck_plan(spec, arm, camera, used, n_views)
        return _plan_and_run(spec, arm, camera, hooks, (the_plan, None))

    return with_devices(spec, body)
