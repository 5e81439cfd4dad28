"""Background work of the service: calibration routines, one thread per job (the solve
pool, its worker processes, is :mod:`service.solve_pool`).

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

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from drivers.interfaces import Arm, Camera
from planner import Plan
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
from tracking import TrackingError

OBSERVATIONS_FILE = "observations.json"
RESULT_FILE = "result.json"
# events after which the routine has rewritten observations.json
_OBSERVATION_EVENTS = ("frame_grabbed", "tracked", "solved", "failed", "cancelled")
_TERMINAL = ("succeeded", "failed", "cancelled", "dry_run")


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
