"""Checking a finished calibration at new poses: ``motioncal verify JOB --views 3``.

1. The job's devices, plan, observations and result are read (``job.json``,
   ``plan.json``, ``observations.json``, ``result.json``).
2. A re-check run (:func:`service.calibration.recheck`): the planner designs
   ``--views`` views after the start with poses the calibration did not use;
   the routine checks them (reach, workspace) before anything moves, moves,
   grabs and saves the frames under ``JOB/verify/NNN/`` (a dry run stops after
   the checks). Nothing is solved.
3. The calibration's frames and the new ones are tracked together, the way the
   routine tracked the calibration (a :class:`tracking.IncrementalTracker`: each view
   from the nearest earlier one, in the order they were gathered): the calibration's
   views get back exactly the calibration's tracks (same ids, same positions), and its
   scene points are found in the new views, each tracked from its nearest calibration
   view. (Tracking all the poses at once, :func:`tracking.track_views`, builds a
   spanning tree over them: the calibration's views then come out up to 0.4 px from the
   tracks the calibration fitted, 0.035 px RMS, and views reached through long parent
   chains carry a shift shared by all their tracks; on the eye-to-hand cell that alone
   made right calibrations fail the pose test, docs/eye_to_hand.md.)
4. :func:`solver.verification.verify_views` predicts where those points must
   appear from the calibration (K, distortion, hand-eye, scene points, the
   robot poses reached; a stereo rig's right camera through ``T_right_left``, both
   cameras tested together) and tests the error against the calibration's own
   uncertainty propagated with the tracking noise (a stated false-alarm rate);
   ``verification.json`` in the run's directory.

:mod:`service.drift` runs steps 1-3 the same way (:func:`gather_and_track`). On a
service a check is a job of its own (:func:`check_as_job`, run by
:meth:`service.jobs.JobManager.check`): the robot held through the store's lock, its
events on its stream, its report in a ``checked`` event and in the check job's
``check.json``, cancelled like any job until it has compared.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from service.calibration import (
    CalibrationHooks,
    CalibrationOutcome,
    CalibrationSpec,
    is_new_pose,
    read_job,
    recheck,
)
from service.routine import EventSink, JobDirError, RoutineOutcome, SavedFrames, scene_roi
from solver.documents.result import to_jsonable
from solver.drift import drift_estimate
from solver.verification import (
    CalibratedModel,
    calibrated_model,
    perturbed_result,
    verify_views,
)
from tracking import IncrementalTracker, TrackingOptions

VERIFY_DIR = "verify"
VERIFICATION_FILE = "verification.json"
CHECKS = {
    "verify": ("motioncal.verification/1", VERIFICATION_FILE),
    "drift": ("motioncal.drift/1", "drift.json"),
}
"""Each check's report format and file, by the directory it runs in."""
CHECK_FILE = "check.json"
"""A check job's report, in the check job's own directory (:func:`check_as_job`)."""
ESTIMATES: dict[str, Callable[[CalibratedModel, Any], dict[str, Any]]] = {
    "verify": verify_views,
    "drift": drift_estimate,
}
"""What each check estimates from the new views."""

NewViews = list[tuple[list[float], dict[str, tuple[float, float]], Any]]
"""The new views: (pose reached, the left camera's points by track, a stereo rig's right
camera's points by track or ``None``)."""


class DirectoryHooks(CalibrationHooks):
    """Hooks that run the routine in ``directory`` (a re-check's, a benchmark's job), with
    the caller's events."""

    def __init__(self, directory: Path, on_event: EventSink | None) -> None:
        self.directory, self.on_event = directory, on_event

    def planned(self, the_plan: Any) -> Path:
        return self.directory


class _RunHooks(CalibrationHooks):
    """A check job's hooks (its events, cancel, plan stored) with the routine run in the
    check's directory ``JOB/<kind>/NNN``, in the calling thread: not through the job's
    own ``run``, which decides the job's outcome once its body returns
    (:meth:`service.jobs.JobManager._seal`); a check's body returns after tracking and
    comparing (:func:`check_as_job`), so a cancel is taken until then."""

    def __init__(self, hooks: CalibrationHooks, directory: Path) -> None:
        self.hooks, self.directory = hooks, directory
        self.on_event, self.cancel = hooks.on_event, hooks.cancel

    def planned(self, the_plan: Any) -> Path:
        self.hooks.planned(the_plan)
        return self.directory


class _Joined(Sequence):
    """The calibration's saved frames then the re-check's, read when indexed."""

    def __init__(self, first: SavedFrames, second: SavedFrames) -> None:
        self.first, self.second = first, second

    def __len__(self) -> int:
        return len(self.first) + len(self.second)

    def __getitem__(self, i: int):  # type: ignore[override]
        n = len(self.first)
        return self.first[i] if i < n else self.second[i - n]


def read_result(job_dir: Path) -> dict[str, Any]:
    """The job's ``result.json``; :class:`JobDirError` names the file."""
    path = Path(job_dir) / "result.json"
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise JobDirError(f"{path}: cannot read: {exc.strerror}; solve the job first") from None
    except ValueError as exc:
        raise JobDirError(f"{path}: not JSON: {exc}") from None


def next_run_dir(job_dir: Path, kind: str) -> Path:
    """``JOB/<kind>/NNN``, the next free number."""
    base = Path(job_dir) / kind
    base.mkdir(parents=True, exist_ok=True)
    taken = [int(p.name) for p in base.iterdir() if p.name.isdigit()]
    return base / f"{max(taken, default=0) + 1:03d}"


def gather_and_track(
    job_dir: Path,
    kind: str,
    n_views: int,
    *,
    dry_run: bool = False,
    camera_url: str | None = None,
    on_event: EventSink | None = None,
    hooks: CalibrationHooks | None = None,
    spec: CalibrationSpec | None = None,
) -> tuple[CalibrationOutcome, Path, NewViews]:
    """Steps 1-3 of the module docstring: the re-check's outcome, its directory and the
    new views (pose reached, the calibration's tracks found there); no views on a dry
    run or a failed routine. ``camera_url`` replaces the job's camera (the simulated
    cell's perturbations, ``sim?mount_shift=...``); ``hooks`` (a job's) replace
    ``on_event``, ``spec`` the job's recorded devices (a service's configured ones)."""
    job_dir = Path(job_dir)
    recorded, cal_plan, cal_obs = read_job(job_dir)
    spec = recorded if spec is None else spec
    if camera_url is not None:
        spec = dataclasses.replace(spec, camera=dataclasses.replace(spec.camera, url=camera_url))
    spec = dataclasses.replace(spec, dry_run=dry_run)
    used = [list(v.tcp_pose) for v in cal_obs.views if v.tcp_pose is not None]
    run_dir = next_run_dir(job_dir, kind)
    run_hooks = DirectoryHooks(run_dir, on_event) if hooks is None else _RunHooks(hooks, run_dir)
    outcome = recheck(spec, run_hooks, used, n_views)
    routine = outcome.routine
    if routine is None or routine.state != "succeeded" or routine.observations is None:
        return outcome, run_dir, []
    new_poses = [list(v["tcp_pose"]) for v in routine.observations["views"]]
    stereo = cal_obs.rig == "stereo"
    frames = _Joined(
        SavedFrames(job_dir, len(cal_obs.views), stereo),
        SavedFrames(run_dir, len(new_poses), stereo),
    )
    options = TrackingOptions(roi=scene_roi(cal_plan, cal_obs.image_size, recorded.method))
    tracker = IncrementalTracker(options)  # as the routine tracked: the calibration's tracks
    tracker.extend(frames, [*used, *new_poses])
    tracked, _ = tracker.observations()
    views = [
        (list(v.tcp_pose), dict(v.points), dict(v.points_right or {}) if stereo else None)
        for v in tracked.views[len(used) :]
        if v.tcp_pose is not None and is_new_pose(list(v.tcp_pose), used)
    ]
    return outcome, run_dir, views


def run_check(
    job_dir: Path,
    kind: str,
    n_views: int,
    estimate: Callable[[CalibratedModel, NewViews], dict[str, Any]],
    *,
    result: dict[str, Any] | None = None,
    dry_run: bool = False,
    camera_url: str | None = None,
    on_event: EventSink | None = None,
    hooks: CalibrationHooks | None = None,
    spec: CalibrationSpec | None = None,
) -> dict[str, Any]:
    """A check of the job's calibration (``result``: the job's own when ``None``): the
    re-check run (:func:`gather_and_track`), then ``estimate(model, views)``; the report,
    also written to ``JOB/<kind>/NNN/<kind>.json`` (:data:`CHECKS`)."""
    _, report, run_dir = _check(
        job_dir, kind, n_views, estimate, result=result, dry_run=dry_run,
        camera_url=camera_url, on_event=on_event, hooks=hooks, spec=spec,
    )  # fmt: skip
    _write_run_report(run_dir, kind, report)
    return report


def _check(
    job_dir: Path,
    kind: str,
    n_views: int,
    estimate: Callable[[CalibratedModel, NewViews], dict[str, Any]],
    *,
    result: dict[str, Any] | None,
    **gather: Any,
) -> tuple[CalibrationOutcome, dict[str, Any], Path]:
    """The re-check run, then the estimate (skipped when a job's cancel is set once the
    views are tracked); the outcome, the report and the run's directory."""
    model = calibrated_model(read_result(job_dir) if result is None else result)
    outcome, run_dir, views = gather_and_track(job_dir, kind, n_views, **gather)
    report: dict[str, Any] = {"format": CHECKS[kind][0], "directory": str(run_dir)}
    report["checked_at"] = time.time()
    report["plan"] = {"poses": outcome.plan.poses, "verdict": outcome.plan.verdict}
    routine = outcome.routine
    report["state"] = routine.state if routine is not None else "not_run"
    if routine is not None and routine.error:
        report["error"] = routine.error
    if views and not _cancel_set(gather.get("hooks")):
        report.update(estimate(model, views))
    elif report["state"] == "succeeded" and not views:
        report["error"] = "no view at a new pose: nothing to check against"
    return outcome, report, run_dir


def _cancel_set(hooks: CalibrationHooks | None) -> bool:
    return hooks is not None and hooks.cancel is not None and hooks.cancel.is_set()


def _write_run_report(run_dir: Path, kind: str, report: dict[str, Any]) -> None:
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / CHECKS[kind][1]).write_text(json.dumps(to_jsonable(report), indent=1))


def check_as_job(
    job_dir: Path,
    kind: str,
    n_views: int,
    check_dir: Path,
    hooks: CalibrationHooks,
    spec: CalibrationSpec,
) -> CalibrationOutcome:
    """The body of a check job (:meth:`service.jobs.JobManager.check`): the check of the
    calibration in ``job_dir`` run with the job's ``hooks`` and ``spec`` (its devices as
    configured, ``dry_run``), the report in a ``checked`` event, in ``check_dir/check.json``
    and in the run's directory; the re-check's outcome (the job's state).

    The whole check (moving, tracking, comparing) is what the job's ``hooks.run`` runs, so
    a cancel is taken until it has compared: one taken while the routine moves ends it
    there (the routine's own ``cancelled``), one taken after it returned ends the job
    ``cancelled`` at the next stage (after tracking, after comparing) or, taken after
    that, when the job's outcome is decided (``JobManager._cancelled_late``). A cancelled
    check writes no report and sends no ``checked`` event: it checked nothing."""
    done: dict[str, Any] = {}

    def whole_check() -> RoutineOutcome:
        done["outcome"], done["report"], done["run_dir"] = _check(
            job_dir, kind, n_views, ESTIMATES[kind], result=None, hooks=hooks, spec=spec,
            dry_run=spec.dry_run,
        )  # fmt: skip
        routine = done["outcome"].routine
        assert routine is not None  # _RunHooks always runs the routine
        if routine.state != "cancelled" and _cancel_set(hooks):
            stage = "comparing" if "tests" in done["report"] else "tracking"
            routine.state = "cancelled"
            routine.error = f"cancelled after the re-check's routine ({stage})"
            if hooks.on_event is not None:
                hooks.on_event({"type": "cancelled", "error": routine.error})
        return routine

    routine = hooks.run(whole_check)  # the job's outcome decided when this returns
    outcome = done["outcome"]
    outcome.routine = routine
    if routine.state == "cancelled":
        return outcome
    report = to_jsonable(done["report"])
    _write_run_report(done["run_dir"], kind, report)
    Path(check_dir).mkdir(parents=True, exist_ok=True)
    (Path(check_dir) / CHECK_FILE).write_text(json.dumps(report, indent=1))
    if hooks.on_event is not None:
        hooks.on_event({"type": "checked", "check": kind, "report": report})
    return outcome


def read_check_report(check_dir: Path) -> dict[str, Any] | None:
    """A check job's report (:data:`CHECK_FILE`), or ``None`` when it wrote none."""
    try:
        return json.loads((Path(check_dir) / CHECK_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def verify_job(
    job_dir: Path,
    n_views: int = 3,
    *,
    dry_run: bool = False,
    camera_url: str | None = None,
    on_event: EventSink | None = None,
    perturb: tuple[Any, Any] | None = None,
) -> dict[str, Any]:
    """Verify the job's calibration at ``n_views`` new poses (module docstring); the
    report (also ``verification.json``). ``perturb``: ``(w rad, dt m)`` applied to the
    calibration's hand-eye first (camera frame; for the benchmark and the tests)."""
    result = read_result(job_dir)
    if perturb is not None:
        result = perturbed_result(result, *perturb)
    return run_check(
        job_dir, VERIFY_DIR, n_views, verify_views, result=result, dry_run=dry_run,
        camera_url=camera_url, on_event=on_event,
    )  # fmt: skip
