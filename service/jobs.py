"""Background work of the service: solver worker processes and calibration routines.

:class:`SolvePool` runs ``solver.methods.solve`` and the planner in worker
processes so that a solve or plan that overruns its timeout is stopped for
real (its process is killed and replaced) instead of burning a core after the
client got its 504; it queues a bounded number of tasks and refuses the rest at
once (a 429), and its callers wait on futures, not on threads.

:class:`JobManager` runs the calibration routine (``service.routine.run_routine``)
of each job in its own thread: it opens the configured arm and camera through
``service.registry``, plans (``planner.plan``) or checks the operator's poses
(``planner.check``), and stores every event the routine emits, the
observations as they grow (the routine rewrites ``observations.json`` in the
job directory after every view) and the outcome. One job per robot at a time
is enforced by the store. On start-up :meth:`JobManager.recover` registers the
cell and marks jobs left active by a dead service ``interrupted`` (never a live
service's: ``service.store``), keeping their observations. Frames stay in the
job's directory; the store keeps their location (``host:jobs_dir``, the frames
under ``<id>/frames``). A store or frame write that fails fails the job, not the
robot (:class:`JobManager`). A cancel (:meth:`JobManager.cancel`) that is taken ends
the job ``cancelled`` in whatever stage it came (moving, tracking, solving); once the
routine has returned, the job's outcome is sealed and a cancel is refused
(:meth:`JobManager._seal`), so that the cancel's answer is the job's final state.

A job that stopped (interrupted, cancelled, failed) can be resumed
(:meth:`JobManager.resume`: a new job, in a new directory that holds the old one's
plan, observations and frames, goes on from the first view not gathered through
:func:`service.calibration.resume`; the old job is left as it was) and its saved
frames tracked again (:meth:`JobManager.track`: :func:`service.routine.track_job`
in the job's directory, its events on the job's stream).

Poses are UR's ``[x, y, z, rx, ry, rz]`` (``T_base_tcp``).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import dataclasses
import hashlib
import json
import multiprocessing
import os
import queue
import shutil
import socket
import threading
import time
from collections.abc import Callable, Mapping
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import anyio.to_thread

from drivers.interfaces import Arm, Camera
from planner import Plan, check, plan
from service.calibration import (
    JOB_FILE,
    CalibrationHooks,
    CalibrationOutcome,
    CalibrationSpec,
    PlanningError,
    calibrate,
    motion_caps,
    read_job,
    resume,
    with_devices,
)
from service.config import Settings
from service.media import build_job_report
from service.report import ReportError, report_numbers
from service.routine import (
    CancelledError,
    JobDirError,
    RoutineOutcome,
    read_job_plan,
    redo_view,
    track_job,
)
from service.store import Store, StoreFaultError
from service.verify import check_as_job
from solver.documents.observations import Observations
from solver.methods import solve
from tracking import TrackingError

OBSERVATIONS_FILE = "observations.json"
RESULT_FILE = "result.json"
# events after which the routine has rewritten observations.json
_OBSERVATION_EVENTS = ("frame_grabbed", "tracked", "solved", "failed", "cancelled")
_TERMINAL = ("succeeded", "failed", "cancelled", "dry_run")


# --------------------------------------------------------------------------- solver pool


class SolveTimeoutError(RuntimeError):
    """The task did not finish within the configured timeout (its worker was killed)."""


class SolverBusyError(RuntimeError):
    """The solve queue is full (or a worker did not start): a 429 whose ``Retry-After``
    is ``retry_after_s``."""

    def __init__(self, message: str, retry_after_s: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class SolveFailedError(RuntimeError):
    """The task refused its input (``bad_input``; ``field`` names it when known) or
    crashed (``internal``)."""

    def __init__(self, kind: str, message: str, field_path: str | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.field = field_path


class RequestTooLargeError(Exception):
    """A request within the byte limit but over another (image points): a 413."""


Task = Callable[..., Any]
TASKS: dict[str, Task] = {"solve": solve, "plan": plan, "check": check}
"""What a worker may run, by name: a pool is given this table (the HTTP solve adds its
``solve_document``) and hands it to its workers when it starts them; only task names
and their arguments cross the pipe."""
Reply = tuple[str, Any, str | None]  # kind, result or message, field path


def run_task(function: Task, args: tuple[Any, ...], kwargs: dict[str, Any]) -> Reply:
    """Run a task; refusals (``ValueError``: ObservationError, PlanError...) and crashes
    become replies, never exceptions."""
    try:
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


def _worker_main(conn: Connection, tasks: Mapping[str, Task]) -> None:
    """A worker process (its tasks' modules, the solvers, imported when ``tasks`` arrived):
    say so, answer (task, args, kwargs) messages."""
    conn.send(("ready", None, None))
    while True:
        try:
            task, args, kwargs = conn.recv()
        except (EOFError, OSError):
            return
        conn.send(run_task(tasks[task], args, kwargs))


class _Worker:
    def __init__(self, ctx: Any, tasks: Mapping[str, Task]) -> None:
        self._ctx = ctx
        self._tasks = tasks
        self.process: Any = None
        self.conn: Connection | None = None
        self.ready = False

    def launch(self) -> None:
        """Start the process if it is not running (it then imports, and says it is ready)."""
        if self.process is None or not self.process.is_alive():
            parent, child = self._ctx.Pipe()
            self.process = self._ctx.Process(
                target=_worker_main, args=(child, self._tasks), daemon=True, name="motioncal-solver"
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


SOLVE_QUEUE_PER_WORKER = 4
"""Tasks admitted to wait per worker, beyond those running; past them a 429. An ``auto``
solve of a usual document takes ~0.6 s on one core (bench/service.py), so a task
admitted last waits about 2.5 s; a client told to retry later loses less than one that
waits in a long queue, and the service's memory stays bounded by the queue."""
RETRY_AFTER_BOUNDS_S = (1.0, 60.0)
"""The ``Retry-After`` given with a 429 (:meth:`SolvePool.retry_after_s`) stays within these."""


INLINE_SLOTS = 1
"""Short tasks (:meth:`SolvePool.run_short_async`) run at once in a thread of the server's
pool, at most this many at a time; more go to the workers, their queue and its 429, as
any task. One: inline tasks share the server's GIL with its event loop, so concurrent
clients must still reach the workers' cores (with 2 slots, 4 clients got 49 solves/s
against 86 for the workers alone, bench/service.py --echo at load 20)."""
INLINE_TIMEOUT_MIN_S = 1.0
"""Short tasks run inline only where the timeout is at least this: 100x the longest a
short task is let to take (the solve route's ``INLINE_BODY_BYTES``: ~10 ms), so that a
timeout no thread could enforce is never reached. A shorter timeout (a test's) sends
every task to the workers, which enforce it."""


class PoolTask:
    """One admitted task: what to run, and the future its caller waits on."""

    def __init__(self, task: str, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
        self.task, self.args, self.kwargs = task, args, kwargs
        self.future: concurrent.futures.Future[Any] = concurrent.futures.Future()


def _payload_of(reply: Reply) -> Any:
    """The result of a :func:`run_task` reply, or its :class:`SolveFailedError`."""
    kind, payload, field_path = reply
    if kind != "ok":
        raise SolveFailedError(kind, payload, field_path)
    return payload


class SolvePool:
    """``workers`` processes that run solves and plans (``tasks``, by name) with a timeout;
    ``workers == 0`` runs them in one thread of this process, where a timeout cannot be
    enforced.

    A task is admitted (:meth:`submit`) while fewer than ``workers + queue_limit`` are
    in flight, else refused at once (:class:`SolverBusyError`: a 429, never a wait that
    holds a thread); one dispatcher thread per worker feeds it the queue. Callers wait
    on a future (:meth:`run_async` on the event loop, :meth:`run` in a thread), so a
    solve in flight holds no thread of the server's pool: cancel and health checks
    always find one.
    """

    def __init__(
        self,
        workers: int,
        timeout_s: float,
        tasks: Mapping[str, Task] | None = None,
        queue_limit: int | None = None,
    ) -> None:
        self.timeout_s = timeout_s
        self.workers = workers
        self.tasks = dict(TASKS if tasks is None else tasks)
        lanes = max(1, workers)
        self.capacity = lanes + (
            SOLVE_QUEUE_PER_WORKER * lanes if queue_limit is None else queue_limit
        )
        self._ctx = multiprocessing.get_context("spawn")
        self._all = [_Worker(self._ctx, self.tasks) for _ in range(workers)]
        self._queue: queue.Queue[PoolTask | None] = queue.Queue()
        self._lock = threading.Lock()
        self._in_flight = 0
        self._inline = 0  # short tasks running in the server's threads (run_short_async)
        self._mean_s = 1.0  # running mean of a task's duration, for Retry-After
        self._threads: list[threading.Thread] = []
        self._closed = False

    def start(self) -> None:
        """Start the worker processes (without waiting for them) and the lanes now rather
        than on the first task; once (a lane restarts its own worker after a kill)."""
        with self._lock:
            if self._threads or self._closed:
                return
            self._threads = [
                threading.Thread(target=self._dispatch, args=(w,), daemon=True, name="solve-lane")
                for w in (self._all or [None])
            ]
        for w in self._all:
            w.launch()
        for t in self._threads:
            t.start()

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def retry_after_s(self) -> float:
        """How long the tasks in flight take to drain: a task's mean duration times their
        number over the lanes. A client that waits this long finds the queue short again,
        and refused clients retry spread out rather than all at once."""
        lo, hi = RETRY_AFTER_BOUNDS_S
        return min(hi, max(lo, self._mean_s * self._in_flight / max(1, self.workers)))

    def submit(self, task: str, *args: Any, **kwargs: Any) -> concurrent.futures.Future[Any]:
        """Admit the task (:class:`SolverBusyError` if the queue is full); its future gives
        the result, or :class:`SolveFailedError` / :class:`SolveTimeoutError`."""
        if task not in self.tasks:
            raise KeyError(f"no task {task!r}")
        self.start()
        with self._lock:
            if self._closed:
                raise SolverBusyError("the service is stopping", RETRY_AFTER_BOUNDS_S[0])
            if self._in_flight >= self.capacity:
                raise SolverBusyError(
                    f"{self._in_flight} solves and plans in flight, the most this service "
                    f"queues; retry later",
                    self.retry_after_s(),
                )
            self._in_flight += 1
        item = PoolTask(task, args, kwargs)
        self._queue.put(item)
        return item.future

    def run(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """The task's result, waited for in this thread."""
        return self.submit(task, *args, **kwargs).result()

    async def run_async(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """The task's result, awaited on the event loop (no thread waits for it)."""
        return await asyncio.wrap_future(self.submit(task, *args, **kwargs))

    async def run_short_async(self, task: str, *args: Any, **kwargs: Any) -> Any:
        """A task its caller knows to take milliseconds (the solve route's small affine
        solve), run in a thread of the server's pool: without the hop to a worker and
        back (the arguments pickled, a pipe, two thread wake-ups; ~0.4 ms of CPU, issue
        14). Its refusals and crashes are the same :class:`SolveFailedError` as a
        worker's (:func:`run_task`). Where all :data:`INLINE_SLOTS` are taken, the
        timeout is under :data:`INLINE_TIMEOUT_MIN_S` or the pool is closing: as
        :meth:`run_async` (the workers, the queue's 429, the timeout)."""
        if task not in self.tasks:
            raise KeyError(f"no task {task!r}")
        with self._lock:
            inline = (
                not self._closed
                and self.timeout_s >= INLINE_TIMEOUT_MIN_S
                and self._inline < INLINE_SLOTS
            )
            self._inline += inline
        if not inline:
            return await self.run_async(task, *args, **kwargs)
        try:
            reply = await anyio.to_thread.run_sync(run_task, self.tasks[task], args, kwargs)
        finally:
            with self._lock:
                self._inline -= 1
        return _payload_of(reply)

    def solve(self, obs: Observations, method: str, options: dict[str, Any]) -> dict[str, Any]:
        return self.run("solve", obs, method, **options)

    def _dispatch(self, worker: _Worker | None) -> None:
        """A lane: take admitted tasks one by one and run them on ``worker`` (in this
        thread when there is none)."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            if not item.future.set_running_or_notify_cancel():
                self._finished(0.0)
                continue
            t0 = time.monotonic()
            try:
                if worker is None:
                    reply = run_task(self.tasks[item.task], item.args, item.kwargs)
                else:
                    reply = self._remote(worker, item.task, item.args, item.kwargs)
                item.future.set_result(_payload_of(reply))
            except BaseException as exc:  # SolveFailedError, SolveTimeoutError, SolverBusyError
                item.future.set_exception(exc)
            finally:
                self._finished(time.monotonic() - t0)

    def _finished(self, duration_s: float) -> None:
        with self._lock:
            self._in_flight -= 1
            if duration_s > 0:
                self._mean_s += 0.2 * (duration_s - self._mean_s)

    def _remote(
        self, worker: _Worker, task: str, args: tuple[Any, ...], kwargs: dict[str, Any]
    ) -> Reply:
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

    def close(self) -> None:
        """Refuse new tasks, fail the queued ones, stop the lanes and the workers."""
        with self._lock:
            self._closed = True
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None and item.future.set_running_or_notify_cancel():
                item.future.set_exception(SolverBusyError("the service is stopping"))
        for _ in self._threads:
            self._queue.put(None)
        for w in self._all:
            w.kill()
        for t in self._threads:
            t.join(timeout=5)


# --------------------------------------------------------------------------- routines


def read_observations_file(job_dir: Path) -> dict[str, Any] | None:
    """The routine's ``observations.json``, or ``None`` if absent or half-written."""
    try:
        return json.loads((job_dir / OBSERVATIONS_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


STORE_RETRY_S = 2.0
"""How often the final state of a job that the store refused (disk full, read-only) is
written again until it takes: the robot is free as soon as it does, and ``/readyz``
says not ready until then."""
PROBE_BYTES = 4096
"""The data directory's write probe: one filesystem block. A directory that cannot take
it cannot take a frame either (a frame is 0.1-3 MB of PNG)."""
PROBE_FILE = ".write-probe"


def token_hash(token: str | None) -> str | None:
    """What a shared database keeps of a cell's token (its SHA-256, hex)."""
    return None if not token else hashlib.sha256(token.encode("utf-8")).hexdigest()


def probe_directory(directory: Path) -> str | None:
    """Write, sync and remove :data:`PROBE_BYTES` in ``directory``; the error, or ``None``."""
    path = directory / PROBE_FILE
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
        try:
            os.write(fd, b"\0" * PROBE_BYTES)
            os.fsync(fd)
        finally:
            os.close(fd)
            path.unlink(missing_ok=True)
    except OSError as exc:
        return f"{directory}: {exc.strerror or exc}"
    return None


class JobManager:
    """Starts, tracks and cancels calibration routines, one thread per job.

    A store fault (:class:`StoreFaultError`) or a frame that cannot be written is the
    job's failure, never the robot's: the routine stops and the arm is stopped and
    released; if even the job's final state cannot be stored it is kept here and
    written again every :data:`STORE_RETRY_S` until it takes, and :meth:`storage_checks`
    (``/readyz``) is false meanwhile."""

    def __init__(self, store: Store, settings: Settings) -> None:
        self.store = store
        self.settings = settings
        self.host = socket.gethostname()
        self._lock = threading.Lock()
        self._threads: dict[str, threading.Thread] = {}
        self._tasks: dict[str, threading.Thread] = {}  # job id -> a tracking of its frames
        self._cancels: dict[str, threading.Event] = {}
        self._sealed: set[str] = set()  # job ids whose outcome is decided: no cancel taken
        self._unsaved: dict[str, dict[str, Any]] = {}  # job id -> final fields not yet stored
        self._faulted: dict[str, str] = {}  # running job id -> the store error that stopped it
        self._retrier: threading.Thread | None = None
        self._stopping = False

    def job_dir(self, job_id: str) -> Path:
        return self.settings.jobs_dir / job_id

    def recover(self) -> list[str]:
        """Register this service's cell; mark jobs that dead services left active
        ``interrupted`` (never a live service's); keep their observations."""
        s = self.settings
        self.store.register_cell(
            s.cell, ", ".join(d.name for d in s.robots), ", ".join(d.name for d in s.cameras),
            self.host, token_hash(s.token),
        )  # fmt: skip
        ids = self.store.mark_interrupted()
        for job_id in ids:
            doc = read_observations_file(self.job_dir(job_id))
            if doc is not None:
                self.store.put_observations(job_id, doc)
            self.store.append_event(job_id, {"type": "interrupted"})
        return ids

    def start(self, spec: CalibrationSpec, request: dict[str, Any]) -> str:
        """Create the job and start its thread; :class:`RobotBusyError` if the robot is busy,
        :class:`StoreFaultError` (nothing left queued) if the store or the job's directory
        cannot be written."""
        return self._launch(spec, request, lambda job_dir, hooks: calibrate(spec, hooks))

    def resume(self, job_id: str) -> str:
        """A new job that goes on with the stopped job ``job_id`` from its first view not
        gathered: the same devices (as configured now), plan, method and motion caps, the
        views gathered kept (their frames linked into the new job's directory), the old
        job left as it was. :class:`JobDirError` when there is nothing to resume (the
        message names the file), :class:`RobotBusyError` when another job holds the
        robot, :class:`RefusedError` when its devices are no longer configured."""
        old_dir = self.job_dir(job_id)
        spec = self._configured_spec(old_dir)
        old = self.store.get_job(job_id)
        request = {**((old.request if old is not None else None) or {}), "resume_of": job_id}

        def go_on(job_dir: Path, hooks: CalibrationHooks) -> CalibrationOutcome:
            copy_gathered(old_dir, job_dir)
            return resume(job_dir, hooks, limits=spec.limits)

        return self._launch(spec, request, go_on)

    def _configured_spec(self, job_dir: Path) -> CalibrationSpec:
        """The spec a job directory recorded, its devices as configured now and the
        configured motion limits (:class:`RefusedError` for a device no longer there)."""
        spec, _, _ = read_job(job_dir)
        return dataclasses.replace(
            spec,
            robot=self.settings.device("robot", spec.robot.name),
            camera=self.settings.device("camera", spec.camera.name),
            limits=self.settings.motion,
        )

    def redo(self, job_id: str, view: int) -> str:
        """Gather view ``view`` (from 1) of the stopped job ``job_id`` again
        (:func:`service.routine.redo_view`: its old frame kept, every view tracked
        again, the job's observations stored), as a job of its own that holds the robot
        meanwhile (``request.redo_of``, ``request.view``); its id. Raises as
        :meth:`resume` does."""
        job_dir = self.job_dir(job_id)
        spec = self._configured_spec(job_dir)
        request = {"redo_of": job_id, "view": view, "robot": spec.robot.name}

        def again(_: Path, hooks: CalibrationHooks) -> CalibrationOutcome:
            the_plan = read_job_plan(job_dir)

            def on_devices(arm: Arm, camera: Camera) -> CalibrationOutcome:
                speed, acceleration = motion_caps(spec, arm)
                outcome = RoutineOutcome("failed", the_plan, None, None, None)
                try:
                    report = redo_view(
                        arm, camera, job_dir, view, speed=speed, acceleration=acceleration,
                        on_event=hooks.on_event, cancel=hooks.cancel,
                    )  # fmt: skip
                except CancelledError:
                    outcome.state = "cancelled"
                    outcome.error = f"the redo of view {view} of job {job_id} was cancelled"
                    return CalibrationOutcome(the_plan, outcome)
                outcome.state = "succeeded"
                outcome.observations = read_observations_file(job_dir)
                if outcome.observations is not None:
                    self.store.put_observations(job_id, outcome.observations)
                summary = {"tracks": report.complete_tracks, "summary": report.summary()}
                hooks.on_event(
                    {"type": "tracked", "index": view - 1, "stage": "tracking", **summary}
                )
                return CalibrationOutcome(the_plan, outcome)

            return with_devices(spec, on_devices)

        with self._lock:
            if self._busy(job_id):
                raise JobBusyError(f"job {job_id} is busy with another task")
        new_id = self._launch(spec, request, again)
        with self._lock:
            self._tasks[job_id] = self._threads[new_id]  # the job is busy while its view is redone
        return new_id

    def check(self, job_id: str, kind: str, n_views: int, dry_run: bool = False) -> str:
        """Check the calibration of the finished job ``job_id`` at ``n_views`` new poses
        (``kind`` ``verify`` or ``drift``: :func:`service.verify.check_as_job`) as a job of
        its own that holds the robot meanwhile (``request.check_of``); its id. Raises as
        :meth:`resume` does."""
        job_dir = self.job_dir(job_id)
        spec = dataclasses.replace(self._configured_spec(job_dir), dry_run=dry_run)
        request = {"check_of": job_id, "check": kind, "views": n_views, "dry_run": dry_run,
                   "robot": spec.robot.name}  # fmt: skip

        def body(check_dir: Path, hooks: CalibrationHooks) -> CalibrationOutcome:
            return check_as_job(job_dir, kind, n_views, check_dir, hooks, spec)

        return self._launch(spec, request, body)

    def _launch(
        self,
        spec: CalibrationSpec,
        request: dict[str, Any],
        body: Callable[[Path, CalibrationHooks], CalibrationOutcome],
    ) -> str:
        """Create the job (the robot claimed), its directory and its thread, which runs
        ``body(job_dir, hooks)``."""
        self._save_unsaved()
        if self._unsaved:
            raise StoreFaultError(
                "the store cannot write: the outcome of job(s) "
                f"{', '.join(sorted(self._unsaved))} is not stored yet"
            )
        job = self.store.create_job(
            request, spec.robot.name, spec.camera.name, spec.dry_run,
            cell=self.settings.cell, frames_location=f"{self.host}:{self.settings.jobs_dir}",
        )  # fmt: skip
        try:
            self.job_dir(job.id).mkdir(mode=0o700, parents=True, exist_ok=True)
        except OSError as exc:
            error = f"cannot create the job's directory: {exc}"
            self._finish(job.id, state="failed", error=error, finished_at=time.time())
            raise StoreFaultError(error) from exc
        cancel = threading.Event()
        thread = threading.Thread(
            target=self._run, args=(job.id, body, cancel), name=f"job-{job.id[:8]}", daemon=True
        )
        with self._lock:
            self._cancels[job.id] = cancel
            self._threads[job.id] = thread
        thread.start()
        return job.id

    def track(self, job_id: str) -> int:
        """Track the saved frames of the stopped job ``job_id`` again, in a thread
        (:func:`service.routine.track_job`; ``observations.json`` rewritten and stored).
        Its events (``track_started``, then ``tracked`` or ``track_failed``) go to the
        job's stream; the id of the event after which they follow is returned."""
        with self._lock:
            if self._busy(job_id):
                raise JobBusyError(f"job {job_id} is being tracked already")
            seq = self.store.append_event(job_id, {"type": "track_started", "stage": "tracking"})
            thread = threading.Thread(
                target=self._track, args=(job_id,), name=f"track-{job_id[:8]}", daemon=True
            )
            self._tasks[job_id] = thread
        thread.start()
        return seq - 1

    def busy(self, job_id: str) -> bool:
        """Whether a tracking of the job's frames is running (:meth:`track`)."""
        with self._lock:
            return self._busy(job_id)

    def _busy(self, job_id: str) -> bool:
        task = self._tasks.get(job_id)
        return task is not None and task.is_alive()

    def _track(self, job_id: str) -> None:
        job_dir = self.job_dir(job_id)
        try:
            report = track_job(job_dir)
            doc = read_observations_file(job_dir)
            if doc is not None:
                self.store.put_observations(job_id, doc)
            event = {
                "type": "tracked", "stage": "tracking", "tracks": report.complete_tracks,
                "summary": report.summary(), "report": report.to_dict(),
            }  # fmt: skip
        except (JobDirError, TrackingError, OSError) as exc:
            event = {"type": "track_failed", "stage": "tracking", "error": str(exc)}
        except Exception as exc:  # reported on the job's stream, never a dead thread only
            event = {
                "type": "track_failed",
                "stage": "tracking",
                "error": f"{type(exc).__name__}: {exc}",
            }
        with contextlib.suppress(StoreFaultError):
            self.store.append_event(job_id, event)

    def cancel(self, job_id: str, before: Callable[[], Any] | None = None) -> bool:
        """Ask a running job to stop (the routine stops the arm); false if not running here
        or past the point where its outcome is decided (:meth:`_seal`). A cancel that
        returns true ends the job ``cancelled`` whatever stage it was in (moving,
        tracking, solving). ``before`` (the request's event) runs just before the cancel,
        only when the cancel is accepted."""
        with self._lock:
            event = self._cancels.get(job_id)
            if event is None or job_id in self._sealed:
                return False
            if before is not None:
                before()
            event.set()
        return True

    def _seal(self, job_id: str) -> bool:
        """From now on a cancel of the job is refused (:meth:`cancel` answers false); whether
        one was accepted before. Called once the routine has returned (the outcome then
        decided) and again when the job thread ends."""
        with self._lock:
            self._sealed.add(job_id)
            event = self._cancels.get(job_id)
        return event is not None and event.is_set()

    def _cancelled_late(self, job_id: str, outcome: RoutineOutcome) -> None:
        """A cancel accepted after the routine's last look at it (the routine returned
        ``succeeded`` or ``failed`` meanwhile): the job ends ``cancelled`` all the same,
        as the cancel's answer said; a result is not kept (``result.json`` removed)."""
        why = f" ({outcome.error})" if outcome.state == "failed" else " after it finished"
        outcome.state, outcome.error = "cancelled", f"cancelled{why}; no result kept"
        outcome.result = None
        with contextlib.suppress(OSError):
            (self.job_dir(job_id) / RESULT_FILE).unlink(missing_ok=True)
        event = {"type": "cancelled", "error": outcome.error}
        self._store_quietly(job_id, lambda: self.store.append_event(job_id, event))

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
        self._save_unsaved()

    # ----------------------------------------------------------------- storage faults

    def storage_checks(self) -> dict[str, bool]:
        """``/readyz``'s checks: ``store``, it answers, takes a write and holds every finished
        job's outcome; ``data_dir``, the jobs directory exists and takes a block."""
        self._save_unsaved()
        try:
            self.store.check_writable()
            store_ok = not self._unsaved
        except StoreFaultError:
            store_ok = False
        jobs_dir = self.settings.jobs_dir
        return {
            "store": store_ok and self.store.ping(),
            "data_dir": jobs_dir.is_dir() and probe_directory(jobs_dir) is None,
        }

    def _finish(self, job_id: str, **fields: Any) -> None:
        """Store a job's final fields, or keep them to write again (the robot stays held in
        the database until they are stored)."""
        try:
            self.store.update_job(job_id, **fields)
        except StoreFaultError:
            with self._lock:
                self._unsaved[job_id] = fields
                if self._retrier is None or not self._retrier.is_alive():
                    self._retrier = threading.Thread(
                        target=self._retry_unsaved, name="store-retry", daemon=True
                    )
                    self._retrier.start()

    def _save_unsaved(self) -> None:
        with self._lock:
            pending = list(self._unsaved.items())
        for job_id, fields in pending:
            try:
                self.store.update_job(job_id, **fields)
            except StoreFaultError:
                return
            with self._lock:
                self._unsaved.pop(job_id, None)

    def _retry_unsaved(self) -> None:
        while self._unsaved and not self._stopping:
            time.sleep(STORE_RETRY_S)
            self._save_unsaved()

    def _store_quietly(self, job_id: str, write: Callable[[], Any]) -> None:
        """A write after the job has failed: its own fault is kept, never raised."""
        try:
            write()
        except StoreFaultError as exc:
            self._faulted.setdefault(job_id, str(exc))

    # ----------------------------------------------------------------- the worker thread

    def _event(self, job_id: str, job_dir: Path, event: dict[str, Any]) -> None:
        """Store an event; a store fault stops the routine (raised once: the events that
        follow, the routine's own ``failed`` among them, are dropped)."""
        if job_id in self._faulted:
            return
        try:
            self._store_event(job_id, job_dir, event)
        except StoreFaultError as exc:
            self._faulted[job_id] = str(exc)
            raise

    def _store_event(self, job_id: str, job_dir: Path, event: dict[str, Any]) -> None:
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

    def _run(
        self,
        job_id: str,
        body: Callable[[Path, CalibrationHooks], CalibrationOutcome],
        cancel: threading.Event,
    ) -> None:
        """The job's calibration (``body``: :func:`service.calibration.calibrate` or
        :func:`~service.calibration.resume`), its outcome stored."""
        store, job_dir = self.store, self.job_dir(job_id)
        state, error, verdict = "failed", None, None
        try:
            store.update_job(job_id, state="running", started_at=time.time())
            # the routine refuses a plan whose verdict is not ok before anything moves
            outcome = body(job_dir, _JobHooks(self, job_id, job_dir, cancel)).routine
            assert outcome is not None  # the job's hooks always run the routine
            if self._seal(job_id) and outcome.state != "cancelled":
                self._cancelled_late(job_id, outcome)
            state, error = outcome.state, outcome.error
            if outcome.observations is not None:
                store.put_observations(job_id, outcome.observations)
            if outcome.result is not None:
                store.put_result(job_id, outcome.result)
                verdict = outcome.result.get("verdict")
                self._store_report_numbers(job_id, outcome.result)
        except Exception as exc:  # the devices, the planner or the store (the arm is stopped)
            cause = exc.__cause__ if isinstance(exc, PlanningError) else exc
            state, error = "failed", f"{type(cause).__name__}: {exc}"
            if self._seal(job_id):  # a cancel was accepted: it wins over the failure
                state, error = "cancelled", f"cancelled ({error})"
            doc = read_observations_file(job_dir)
            if doc is not None:
                self._store_quietly(job_id, lambda: store.put_observations(job_id, doc))
            kind = "cancelled" if state == "cancelled" else "failed"
            self._store_quietly(
                job_id, lambda: store.append_event(job_id, {"type": kind, "error": error})
            )
        finally:
            if state == "cancelled" and self._stopping:
                state, error = "interrupted", error or "the service was stopped"
            if state not in _TERMINAL and state != "interrupted":
                state = "failed"
            fault = self._faulted.pop(job_id, None)
            if fault is not None and state != "failed":
                state = "failed"
            if fault is not None and fault not in (error or ""):
                error = f"{error}; {fault}" if error else fault
            self._finish(job_id, state=state, error=error, verdict=verdict, finished_at=time.time())
            with self._lock:
                self._cancels.pop(job_id, None)
                self._sealed.discard(job_id)

    def _store_report_numbers(self, job_id: str, result: dict[str, Any]) -> None:
        """The report's numbers (the fleet's parameter history), when the result has them."""
        try:
            numbers = report_numbers(result)
        except (ReportError, ValueError, KeyError, TypeError):
            return
        self.store.put_report(job_id, numbers)


class JobBusyError(RuntimeError):
    """The job is busy with another task (a tracking of its frames): a 409."""


GATHERED_FILES = (JOB_FILE, "plan.json", "observations.json")
"""What a resumed job takes from the job it goes on with, besides the frames."""


def copy_gathered(old_dir: Path, new_dir: Path) -> None:
    """The record, plan, observations and frames of ``old_dir`` into ``new_dir``: the
    small files copied, the frames hard-linked (copied across file systems); the old
    directory is only read."""
    for name in GATHERED_FILES:
        shutil.copy2(old_dir / name, new_dir / name)
    frames = old_dir / "frames"
    (new_dir / "frames").mkdir(exist_ok=True)
    for frame in sorted(frames.glob("*.png")) if frames.is_dir() else ():
        target = new_dir / "frames" / frame.name
        try:
            os.link(frame, target)
        except OSError:
            shutil.copy2(frame, target)


class _JobHooks(CalibrationHooks):
    """A job's side of the calibration: the plan stored, the routine run in the job's
    directory with its events stored and its cancel."""

    def __init__(
        self, jobs: JobManager, job_id: str, job_dir: Path, cancel: threading.Event
    ) -> None:
        self.jobs, self.job_id, self.job_dir, self.cancel = jobs, job_id, job_dir, cancel
        self.on_event = lambda event: jobs._event(job_id, job_dir, event)

    def planned(self, the_plan: Plan) -> Path:
        self.jobs.store.update_job(self.job_id, plan=the_plan.to_document())
        return self.job_dir

    def run(self, routine: Callable[[], RoutineOutcome]) -> RoutineOutcome:
        """The routine, its outcome sealed (a cancel accepted until it returned ends the
        job ``cancelled``: :meth:`JobManager._seal`), then its report (service.media: a
        GET only reads it)."""
        outcome = routine()
        if self.jobs._seal(self.job_id) and outcome.state != "cancelled":
            self.jobs._cancelled_late(self.job_id, outcome)
        if outcome.result is not None:
            try:
                build_job_report(self.job_dir, outcome.result, f"motioncal job {self.job_id}")
            except (ReportError, OSError, ValueError) as exc:
                self.on_event({"type": "report_skipped", "reason": f"{type(exc).__name__}: {exc}"})
        return outcome
