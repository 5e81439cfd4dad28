"""Background work of the service: solver worker processes and calibration routines.

:class:`SolvePool` runs ``solver.methods.solve`` and the planner in worker
processes so that a solve or plan that overruns its timeout is stopped for
real (its process is killed and replaced) instead of burning a core after the
client got its 504.

:class:`JobManager` runs the calibration routine (``service.routine.run_routine``)
of each job in its own thread: it opens the configured arm and camera through
``drivers.registry``, plans (``planner.plan``) or checks the operator's poses
(``planner.check``), and stores every event the routine emits, the
observations as they grow (the routine rewrites ``observations.json`` in the
job directory after every view) and the outcome. One job per robot at a time
is enforced by the store. On start-up :meth:`JobManager.recover` marks jobs
left ``running`` by a dead process ``interrupted``, keeping their observations.

Poses are UR's ``[x, y, z, rx, ry, rz]`` (``T_base_tcp``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import multiprocessing
import queue
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from service.config import Device, Settings
from service.store import Store
from solver.observations import Observations

OBSERVATIONS_FILE = "observations.json"
RESULT_FILE = "result.json"
# events after which the routine has rewritten observations.json
_OBSERVATION_EVENTS = ("frame_grabbed", "tracked", "solved", "failed", "cancelled")
PLANNER_API = ("PlanRequest", "plan", "check")
ROUTINE_PLAN_ARGS = ("n_views", "scene_distance", "scene_radius", "noise_px", "seed")
ROUTINE_PARTS = {
    "service.registry": ("open_arm", "open_camera"),
    "planner": PLANNER_API,
    "service.routine": ("run_routine", "plan_request_for"),
}
_TERMINAL = ("succeeded", "failed", "cancelled", "dry_run")


# --------------------------------------------------------------------------- solver pool


class SolveTimeoutError(RuntimeError):
    """The task did not finish within the configured timeout (its worker was killed)."""


class SolverBusyError(RuntimeError):
    """Every worker stayed busy for a whole timeout."""


class SolveFailedError(RuntimeError):
    """The task refused its input (``bad_input``; ``field`` names it when known) or
    crashed (``internal``)."""

    def __init__(self, kind: str, message: str, field_path: str | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.field = field_path


class RequestTooLargeError(Exception):
    """A request within the byte limit but over another (image points): a 413."""


# What a worker may run: task name -> (module, function). Nothing else crosses the pipe.
TASKS = {
    "solve": ("solver.methods", "solve"),
    "solve_document": ("service.api.solve", "solve_document"),
    "plan": ("planner", "plan"),
    "check": ("planner", "check"),
}
Reply = tuple[str, Any, str | None]  # kind, result or message, field path


def run_task(task: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Reply:
    """Run one of :data:`TASKS`; refusals (``ValueError``: ObservationError, PlanError...)
    and crashes become replies, never exceptions."""
    module, name = TASKS[task]
    try:
        function = getattr(importlib.import_module(module), name)
        return "ok", function(*args, **kwargs), None
    except RequestTooLargeError as exc:
        return "too_large", str(exc), None
    except KeyError as exc:
        return "bad_input", str(exc.args[0]) if exc.args else "unknown key", None
    except (ValueError, TypeError) as exc:
        # ObservationError and PlanError name the field and say why apart
        return "bad_input", str(getattr(exc, "reason", exc)), getattr(exc, "field", None)
    except Exception as exc:
        return "internal", f"{type(exc).__name__}: {exc}", None


WORKER_START_TIMEOUT_S = 120.0
"""How long a (re)started worker may take to import the solvers before it is given
up; not part of any task's timeout (a worker killed by a timeout must not make the
next task time out while its replacement imports numpy and scipy)."""


def _worker_main(conn: Connection) -> None:
    """A worker process: import the solvers, say so, answer (task, args, kwargs) messages."""
    importlib.import_module("solver.methods")
    conn.send(("ready", None, None))
    while True:
        try:
            task, args, kwargs = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(run_task(task, args, kwargs))


class _Worker:
    def __init__(self, ctx: Any) -> None:
        self._ctx = ctx
        self.process: Any = None
        self.conn: Connection | None = None
        self.ready = False

    def launch(self) -> None:
        """Start the process if it is not running (it then imports, and says it is ready)."""
        if self.process is None or not self.process.is_alive():
            parent, child = self._ctx.Pipe()
            self.process = self._ctx.Process(
                target=_worker_main, args=(child,), daemon=True, name="motioncal-solver"
            )
            self.process.start()
            child.close()
            self.conn, self.ready = parent, False

    def ensure(self) -> Connection:
        """The connection to a running worker that has finished starting."""
        self.launch()
        assert self.conn is not None
        if not self.ready:
            if not self.conn.poll(WORKER_START_TIMEOUT_S) or self.conn.recv()[0] != "ready":
                self.kill()
                raise SolverBusyError("a solver worker did not start; retry later")
            self.ready = True
        return self.conn

    def kill(self) -> None:
        if self.process is not None and self.process.pid is not None:
            self.process.kill()
            self.process.join(timeout=5)
        if self.conn is not None:
            self.conn.close()
        self.process = self.conn = None


class SolvePool:
    """``workers`` processes that run solves and plans with a timeout; ``workers == 0``
    runs them in the calling thread, where a timeout cannot be enforced."""

    def __init__(self, workers: int, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self.workers = workers
        self._ctx = multiprocessing.get_context("spawn")
        self._idle: queue.Queue[_Worker] = queue.Queue()
        self._all = [_Worker(self._ctx) for _ in range(workers)]
        for w in self._all:
            self._idle.put(w)

    def start(self) -> None:
        """Start the worker processes now (without waiting for them) rather than on the
        first task."""
        for w in self._all:
            w.launch()

    def run(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """The task's result; :class:`SolveFailedError`, :class:`SolveTimeoutError`,
        :class:`SolverBusyError` otherwise."""
        if self.workers == 0:
            kind, payload, field_path = run_task(task, args, kwargs)
        else:
            kind, payload, field_path = self._remote(task, args, kwargs)
        if kind != "ok":
            raise SolveFailedError(kind, payload, field_path)
        return payload

    def solve(self, obs: Observations, method: str, options: dict[str, Any]) -> dict[str, Any]:
        return self.run("solve", obs, method, **options)

    def _remote(self, task: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Reply:
        try:
            worker = self._idle.get(timeout=self.timeout_s)
        except queue.Empty:
            raise SolverBusyError("every solver worker is busy; retry later") from None
        try:
            conn = worker.ensure()  # a worker's start-up does not count against the timeout
            conn.send((task, args, kwargs))
            if not conn.poll(self.timeout_s):
                worker.kill()
                raise SolveTimeoutError(f"the {task} took longer than {self.timeout_s:g} s")
            return conn.recv()
        except (EOFError, OSError):
            worker.kill()
            return "internal", f"the worker process died during the {task}", None
        finally:
            self._idle.put(worker)

    def close(self) -> None:
        for w in self._all:
            w.kill()


# --------------------------------------------------------------------------- routines


@dataclass(frozen=True)
class RoutineSpec:
    """A calibration job as the API accepted it (devices resolved from the configuration)."""

    robot: Device
    camera: Device
    method: str = "auto"
    dry_run: bool = False
    speed: float = 0.1
    acceleration: float = 0.5
    start_pose: list[float] | None = None
    poses: list[list[float]] | None = None
    plan_overrides: dict[str, Any] = field(
        default_factory=dict
    )  # PlanRequest fields the client set


class UnavailableError(RuntimeError):
    """A part of motioncal this installation lacks (the planner, the drivers, the routine)."""


def load_module(name: str, *attrs: str) -> Any:
    """Import a module another engineer provides; :class:`UnavailableError` if it (or one
    of ``attrs``) is not there."""
    try:
        module = importlib.import_module(name)
    except ModuleNotFoundError as exc:
        raise UnavailableError(f"{name} is not available in this installation ({exc})") from None
    missing = [a for a in attrs if not hasattr(module, a)]
    if missing:
        raise UnavailableError(f"{name} has no {', '.join(missing)} in this installation")
    return module


def read_observations_file(job_dir: Path) -> dict[str, Any] | None:
    """The routine's ``observations.json``, or ``None`` if absent or half-written."""
    try:
        return json.loads((job_dir / OBSERVATIONS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


class JobManager:
    """Starts, tracks and cancels calibration routines, one thread per job."""

    def __init__(self, store: Store, settings: Settings) -> None:
        self.store = store
        self.settings = settings
        self._lock = threading.Lock()
        self._threads: dict[str, threading.Thread] = {}
        self._cancels: dict[str, threading.Event] = {}
        self._stopping = False

    def job_dir(self, job_id: str) -> Path:
        return self.settings.jobs_dir / job_id

    def recover(self) -> list[str]:
        """Mark jobs a dead process left active ``interrupted``; keep their observations."""
        ids = self.store.mark_interrupted()
        for job_id in ids:
            doc = read_observations_file(self.job_dir(job_id))
            if doc is not None:
                self.store.put_observations(job_id, doc)
            self.store.append_event(job_id, {"type": "interrupted"})
        return ids

    def start(self, spec: RoutineSpec, request: dict[str, Any]) -> str:
        """Create the job and start its thread; :class:`RobotBusyError` if the robot is busy,
        :class:`UnavailableError` if the drivers, the planner or the routine are missing."""
        for module, attrs in ROUTINE_PARTS.items():
            load_module(module, *attrs)
        job = self.store.create_job(request, spec.robot.name, spec.camera.name, spec.dry_run)
        self.job_dir(job.id).mkdir(parents=True, exist_ok=True)
        cancel = threading.Event()
        thread = threading.Thread(
            target=self._run, args=(job.id, spec, cancel), name=f"job-{job.id[:8]}", daemon=True
        )
        with self._lock:
            self._cancels[job.id] = cancel
            self._threads[job.id] = thread
        thread.start()
        return job.id

    def cancel(self, job_id: str) -> bool:
        """Ask a running job to stop (the routine stops the arm); false if not running here."""
        with self._lock:
            event = self._cancels.get(job_id)
        if event is None:
            return False
        event.set()
        return True

    def running(self) -> list[str]:
        with self._lock:
            return [j for j, t in self._threads.items() if t.is_alive()]

    def wait(self, job_id: str, timeout: float | None = None) -> bool:
        with self._lock:
            thread = self._threads.get(job_id)
        if thread is not None:
            thread.join(timeout)
            return not thread.is_alive()
        return True

    def shutdown(self, timeout: float = 10.0) -> None:
        """Cancel every running job (each stops its arm) and wait for them."""
        self._stopping = True
        with self._lock:
            threads = list(self._threads.items())
            for event in self._cancels.values():
                event.set()
        deadline = time.monotonic() + timeout
        for _, thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))

    # ----------------------------------------------------------------- the worker thread

    def _event(self, job_id: str, job_dir: Path, event: dict[str, Any]) -> None:
        self.store.append_event(job_id, event)
        progress = {k: event[k] for k in ("index", "total", "stage") if k in event}
        if progress:
            self.store.update_job(job_id, progress={**progress, "type": event.get("type")})
        if event.get("type") == "plan" and isinstance(event.get("plan"), dict):
            self.store.update_job(job_id, plan=event["plan"])
        if event.get("type") in _OBSERVATION_EVENTS:
            doc = read_observations_file(job_dir)
            if doc is not None:
                self.store.put_observations(job_id, doc)

    def _run(self, job_id: str, spec: RoutineSpec, cancel: threading.Event) -> None:
        store, job_dir = self.store, self.job_dir(job_id)
        store.update_job(job_id, state="running", started_at=time.time())
        state, error, verdict = "failed", None, None
        arm = camera = None
        try:
            registry = load_module("service.registry", *ROUTINE_PARTS["service.registry"])
            arm = registry.open_arm(spec.robot.url, self.settings.motion)
            camera = registry.open_camera(spec.camera.url, arm)
            plan = self._plan(spec, arm, camera)
            store.update_job(job_id, plan=plan.to_document())
            # the routine refuses a plan whose verdict is not ok before anything moves
            outcome = load_module("service.routine", "run_routine").run_routine(
                arm,
                camera,
                plan,
                job_dir,
                method=spec.method,
                speed=spec.speed,
                acceleration=spec.acceleration,
                dry_run=spec.dry_run,
                on_event=lambda e: self._event(job_id, job_dir, e),
                cancel=cancel,
            )
            state, error = outcome.state, outcome.error
            if outcome.observations is not None:
                store.put_observations(job_id, outcome.observations)
            if outcome.result is not None:
                store.put_result(job_id, outcome.result)
                verdict = outcome.result.get("verdict")
            if state == "cancelled" and self._stopping:
                state, error = "interrupted", error or "the service was stopped"
        except Exception as exc:
            state, error = "failed", f"{type(exc).__name__}: {exc}"
            if arm is not None:
                with contextlib.suppress(Exception):
                    arm.stop()
            doc = read_observations_file(job_dir)
            if doc is not None:
                store.put_observations(job_id, doc)
            store.append_event(job_id, {"type": "failed", "error": error})
        finally:
            for device in (camera, arm):
                if device is not None:
                    with contextlib.suppress(Exception):
                        device.close()
            if state not in _TERMINAL and state != "interrupted":
                state = "failed"
            store.update_job(
                job_id, state=state, error=error, verdict=verdict, finished_at=time.time()
            )
            with self._lock:
                self._cancels.pop(job_id, None)

    def _plan(self, spec: RoutineSpec, arm: Any, camera: Any) -> Any:
        """The plan request the routine derives from the devices (model, mount, field of
        view, image size, where the arm is), with what the client set; then plan, or
        check the client's poses."""
        planner = load_module("planner", *PLANNER_API)
        routine = load_module("service.routine", "plan_request_for")
        overrides = dict(spec.plan_overrides)
        passed = {k: overrides.pop(k) for k in ROUTINE_PLAN_ARGS if k in overrides}
        request = routine.plan_request_for(
            arm,
            camera,
            method=overrides.pop("method", "auto"),
            robot=spec.robot.model,
            limits=self.settings.motion,
            **passed,
        )
        if spec.poses is not None:
            overrides["start_pose"] = list(spec.poses[0])
        elif spec.start_pose is not None:
            overrides["start_pose"] = list(spec.start_pose)
        request = dataclasses.replace(request, **overrides)
        if spec.poses is not None:
            return planner.check([list(p) for p in spec.poses], request)
        return planner.plan(request)
