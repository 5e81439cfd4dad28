"""The calibration routine: plan -> for each pose: move, settle, grab -> track -> solve.

One function, :func:`run_routine`, drives any :class:`~drivers.interfaces.Arm`
and :class:`~drivers.interfaces.Camera` (the simulated cell now, real devices
through ``service.registry``) through a :class:`~planner.Plan`:

- before anything moves, the plan's verdict and every pose's reachability are
  checked; a dry run stops there;
- each view: ``move_linear`` with the speed and acceleration caps, settle, read
  the TCP pose the arm actually reached, grab, write
  ``job_dir/observations.json`` (every pose so far) and then the frame(s) to
  ``job_dir/frames/view_NNN.png`` (``view_NNN_right.png`` for a stereo pair),
  each file atomically, so that a crash loses nothing, a frame is never on disk
  without its pose, and memory does not grow with the views;
- after every view its saved frame is tracked in the background
  (:class:`_Tracking`, a :class:`tracking.IncrementalTracker` that keeps the
  tracks between views, so each view is tracked once, overlapping the next
  move): ``observations.json`` carries the points of the views tracked so far,
  so an interrupted run keeps usable observations; on cancel or failure the
  routine finishes tracking what was gathered after the arm has stopped;
- then the views not tracked yet are tracked (the same incremental tracker,
  which returns the solver's
  :class:`~solver.documents.observations.Observations`), the observations
  rewritten with the points, and that same value solved
  through :func:`service.solve_progress.solve_reporting` (nothing is parsed back;
  the refinement's stages and iterations reported as ``solve_progress`` events,
  rate-limited); ``result.json``.
  Each write serialises the value once
  (:func:`solver.documents.observations.observations_to_document`).

A run can be resumed (``gathered``: the observations of the views already
gathered, as ``observations.json`` kept them, with their frames in
``job_dir/frames``): the routine goes on from the next view of the plan.
:func:`track_job` tracks the saved frames of a job directory again;
:func:`redo_view` gathers one view of a job again (its old frame kept) and
tracks them all.

Progress is reported through ``on_event`` as JSON-ready dicts (``type`` among
``plan``, ``progress``, ``pose_reached``, ``frame_grabbed``, ``tracked``,
``solve_progress``, ``solved``, ``failed``, ``cancelled``, with ``index``,
``total``, ``stage``).
Setting ``cancel`` stops the arm at once (from a watcher thread, also during a
move); on cancel or any error ``arm.stop()`` is called, no further motion is
sent, and the observations gathered so far are kept. A cancel after the last view
still ends the run ``cancelled``: during tracking, the views are tracked (the points
kept) and nothing is solved; during solving, the solve is abandoned at its next
progress report, or dropped when it returns (no ``result.json``).

The plan request for a pair of devices is built by :mod:`service.calibration`.
The contract is in docs/contracts.md (ROUTINE). Poses are ``T_base_tcp`` in
UR's ``[x, y, z, rx, ry, rz]``.
"""

from __future__ import annotations

import dataclasses
import json
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from drivers.interfaces import Arm, Camera, MotionError
from planner import Plan
from service.solve_progress import solve_reporting
from solver.documents.observations import (
    ObservationError,
    Observations,
    View,
    observations_to_document,
    parse_observations_json,
)
from solver.documents.result import to_jsonable
from tracking import (
    IncrementalTracker,
    TrackingError,
    TrackingOptions,
    TrackingReport,
    track_views,
)

STATES = ("succeeded", "failed", "cancelled", "dry_run")

DEFAULT_SETTLE_S = 0.3
"""Wait after a move before grabbing, for an arm without its own ``settle()``:
a UR's tool vibration after a moveL at calibration speeds dies down in ~0.2 s."""

ROI_MARGIN = 1.1
"""The plan's predicted scene circle in the first view (``predicted["views"][0]``),
its radius enlarged by 10 % for the uncertainty of the nominal camera mount: always
inside the tracked region (:func:`scene_roi`)."""

CLOSED_FORM_METHODS = ("affine", "stereo")
"""Methods that track the plan's scene circle only: seed 000's affine camera models a
small central scene (tracks beyond it add perspective bias, docs/seed_notes.md), and
seed 001's stereo closed form has no lens distortion, which grows towards the corners
(tests/service/test_routine.py: its focal lengths off by more than 3 % on the whole
image). The refinement models both and gains from the whole image."""

DEFAULT_ROI_FRACTION = 0.15
"""Without a predicted scene circle: a circle of this fraction of the image width
around the image centre (the planner keeps the scene there)."""

SCENE_ROI_FRACTION = 0.9
"""The tracked region of the first view: the central 90 % of the image's width and
height (a 5 % border left to the detector's own border and to points that leave the
image in the next views). A user's scene fills the image, and features over all of it
are what make fx and the lens distortion observable. Measured on the simulated cell
(bench/end_to_end.py, 8 views, mono): tracking only the planner's 5 cm scene circle
(features within ~90 px RMS of the principal point) gave RMS errors of 0.099 deg /
0.16 mm / 0.079 % fx (seeds 0-1) and distortion ``auto`` chose ``none``; the central
90 % (~390 px RMS) gives 0.003 deg / 0.02 mm / 0.002 % over 20 seeds, and ``auto``
picks ``full`` (19 seeds) or ``full_k3`` (1); seed 0 recovers the simulated lens's
k1 = -0.035 to 1 %."""

CANCEL_POLL_S = 0.02
"""How often the cancel watcher looks at the cancel event."""

EventSink = Callable[[dict[str, Any]], None]


@dataclass
class RoutineOutcome:
    """What a routine did (docs/contracts.md, ROUTINE)."""

    state: str  # "succeeded" | "failed" | "cancelled" | "dry_run"
    plan: Plan
    observations: dict[str, Any] | None  # motioncal.observations/1 as written, of what was gathered
    result: dict[str, Any] | None  # motioncal.result/1 when solved
    error: str | None  # a clear message when failed


class CancelledError(Exception):
    """Raised inside the routine when ``cancel`` is set."""


class JobDirError(ValueError):
    """A job directory lacks what a command needs (resume, track); the message names
    the file."""


# --------------------------------------------------------------------------- helpers


def plan_mount(plan: Plan) -> str:
    """Where the plan's camera is: ``fixed`` for an eye-to-hand plan, else ``hand``."""
    predicted = plan.predicted if isinstance(plan.predicted, dict) else {}
    return "fixed" if predicted.get("mount") == "fixed" else "hand"


def scene_roi(
    plan: Plan, image_size: tuple[int, int], method: str = "auto"
) -> tuple[float, float, float, float]:
    """The region of the first view to track (``(u0, v0, u1, v1)``, pixels): the central
    :data:`SCENE_ROI_FRACTION` of the image, grown to hold the plan's predicted scene
    circle enlarged by :data:`ROI_MARGIN` where that reaches further (clipped to the
    image). For the closed forms (:data:`CLOSED_FORM_METHODS`), and for a camera fixed
    in the cell (whose background does not move with the carried scene), the scene
    circle only (without one, a circle of :data:`DEFAULT_ROI_FRACTION` of the width
    about the centre)."""
    w, h = image_size
    views = plan.predicted.get("views") if isinstance(plan.predicted, dict) else None
    first = views[0] if views else None
    if isinstance(first, dict) and "scene_centre_px" in first and "scene_radius_px" in first:
        cu, cv = (float(v) for v in first["scene_centre_px"])
        r = float(first["scene_radius_px"]) * ROI_MARGIN
    else:
        cu, cv, r = (w - 1) / 2, (h - 1) / 2, DEFAULT_ROI_FRACTION * w
    u0, v0, u1, v1 = cu - r, cv - r, cu + r, cv + r
    if method not in CLOSED_FORM_METHODS and plan_mount(plan) != "fixed":
        b = (1.0 - SCENE_ROI_FRACTION) / 2
        u0, v0 = min(u0, b * (w - 1)), min(v0, b * (h - 1))
        u1, v1 = max(u1, (1 - b) * (w - 1)), max(v1, (1 - b) * (h - 1))
    return (max(u0, 0.0), max(v0, 0.0), min(u1, w - 1.0), min(v1, h - 1.0))


class SavedFrames:
    """The frames of a job directory as a lazy sequence: each is read when indexed."""

    def __init__(self, job_dir: Path, count: int, stereo: bool) -> None:
        self.job_dir, self.count, self.stereo = Path(job_dir), count, stereo

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, i: int) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        if not 0 <= i < self.count:
            raise IndexError(i)
        left = _read_image(self.job_dir / frame_path(i))
        if not self.stereo:
            return left
        return left, _read_image(self.job_dir / frame_path(i, right=True))


def frame_path(index: int, right: bool = False) -> str:
    """A frame's path relative to the job directory."""
    return f"frames/view_{index:03d}{'_right' if right else ''}.png"


def _read_image(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise TrackingError(f"{path}: cannot read the frame")
    return image


def _write_image(path: Path, image: np.ndarray) -> None:
    """Write a PNG atomically (a kill never leaves half a frame under its name)."""
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise OSError(f"{path}: cannot encode the frame")
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(png.tobytes())
    os.replace(tmp, path)


def _write_json(path: Path, doc: dict[str, Any]) -> None:
    """Write atomically (a crash never leaves half a file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(to_jsonable(doc), indent=1))
    os.replace(tmp, path)


def _gathered(
    poses: list[list[float]], stereo: bool, image_size: tuple[int, int], meta: dict[str, Any]
) -> Observations:
    """The observations of the views gathered so far, before tracking (no points)."""
    views = tuple(View(tuple(p), {}) for p in poses)
    return Observations("stereo" if stereo else "mono", image_size, views, meta=meta)


class _CancelWatcher:
    """Calls ``arm.stop()`` the moment ``cancel`` is set (also during a blocking move)."""

    def __init__(self, arm: Arm, cancel: threading.Event | None) -> None:
        self._arm, self._cancel = arm, cancel
        self._done = threading.Event()
        self._thread: threading.Thread | None = None
        if cancel is not None:
            self._thread = threading.Thread(target=self._watch, daemon=True)
            self._thread.start()

    def _watch(self) -> None:
        assert self._cancel is not None
        while not self._done.is_set():
            if self._cancel.wait(CANCEL_POLL_S):
                self._arm.stop()
                return

    def close(self) -> None:
        self._done.set()
        if self._thread is not None:
            self._thread.join()


# --------------------------------------------------------------------------- the routine


def run_routine(
    arm: Arm,
    camera: Camera,
    plan: Plan,
    job_dir: Path,
    *,
    method: str = "auto",
    speed: float = 0.1,
    acceleration: float = 0.5,
    dry_run: bool = False,
    on_event: EventSink | None = None,
    cancel: threading.Event | None = None,
    settle_s: float | None = None,
    tracking: TrackingOptions | None = None,
    gathered: Observations | None = None,
    meta: dict[str, Any] | None = None,
    solve_options: Callable[[Observations], dict[str, Any]] | None = None,
    solve_views: bool = True,
) -> RoutineOutcome:
    """Run ``plan`` on the devices; everything goes to ``job_dir`` (see the module
    docstring). ``settle_s`` overrides the wait after each move (default: the
    arm's own ``settle()`` when it has one, else :data:`DEFAULT_SETTLE_S`);
    ``tracking`` overrides the tracker's options (default: most of the image, or the
    plan's scene circle for a closed-form method or a fixed camera, :func:`scene_roi`).
    ``gathered``: the views of an interrupted run of the same plan, the routine goes on
    from the next one; ``meta``: recorded in the observations' ``meta`` (the devices);
    ``solve_options``: the solver's options for the tracked observations (a factory
    calibration to start from); ``solve_views=False``: no solve."""
    run = _Run(arm, camera, plan, Path(job_dir), on_event, cancel)
    run.solve_options = solve_options
    run.resume(gathered, meta)
    run.tracking.options = tracking or TrackingOptions(
        roi=scene_roi(plan, tuple(camera.image_size), method)
    )
    (run.job_dir / "frames").mkdir(parents=True, exist_ok=True)
    _write_json(run.job_dir / "plan.json", plan.to_document())
    run.emit("plan", plan=plan.to_document())
    outcome = run.outcome
    problem = _check_before_moving(arm, camera, plan, run.poses, method)
    if problem is not None:
        outcome.error = problem
        run.emit("failed", error=problem)
        return outcome
    if dry_run:
        outcome.state = "dry_run"
        return outcome

    watcher = _CancelWatcher(arm, cancel)
    try:
        for i in range(len(run.reached), run.total):
            run.gather(i, run.poses[i], speed, acceleration, settle_s)
            run.tracking.request(len(run.reached))
        watcher.close()
        observations = run.track()
        if solve_views:  # a re-check gathers and tracks only (service.verify, service.drift)
            run.solve(observations, method)
        outcome.state = "succeeded"
        return outcome
    except CancelledError:
        arm.stop()
        run.tracking.finish()
        return run.cancelled()
    except Exception as exc:  # any failure: stop the arm, keep what was gathered
        arm.stop()
        run.tracking.finish()
        if cancel is not None and cancel.is_set():
            return run.cancelled()
        outcome.error = _describe(exc, run.state, run.total)
        run.emit("failed", error=outcome.error)
        return outcome
    except BaseException:  # KeyboardInterrupt, SystemExit: stop the arm, then let it go
        arm.stop()
        raise
    finally:
        watcher.close()


class _Run:
    """One run of the routine: the devices, the job directory, where it is (``state``:
    ``stage`` and view ``index``, carried by every event) and what it gathered."""

    def __init__(
        self,
        arm: Arm,
        camera: Camera,
        plan: Plan,
        job_dir: Path,
        on_event: EventSink | None,
        cancel: threading.Event | None,
    ) -> None:
        self.arm, self.camera, self.plan, self.job_dir = arm, camera, plan, job_dir
        self.on_event, self.cancel = on_event, cancel
        self.poses = [[float(v) for v in p] for p in plan.poses]
        self.total = len(self.poses)
        self.state: dict[str, Any] = {"stage": "planning", "index": 0}
        self.outcome = RoutineOutcome("failed", plan, None, None, None)
        self.reached: list[list[float]] = []
        self.meta: dict[str, Any] = {"source": "service.routine", "frames": []}
        if camera.stereo:
            self.meta["frames_right"] = []
        self.tracking = _Tracking(self)
        self._write_lock = threading.Lock()
        self.solve_options: Callable[[Observations], dict[str, Any]] | None = None
        self.mount = plan_mount(plan)  # "fixed": an eye-to-hand plan (planner.eye_to_hand)

    def resume(self, gathered: Observations | None, meta: dict[str, Any] | None) -> None:
        """Start from the views an interrupted run gathered (their frames are on disk)."""
        if meta:
            self.meta.update(meta)
        if gathered is None:
            return
        if len(gathered.views) > self.total:
            raise ValueError(f"{len(gathered.views)} views gathered but the plan has {self.total}")
        self.reached = [[float(v) for v in view.tcp_pose or ()] for view in gathered.views]
        for key in ("frames", "frames_right"):
            if key in self.meta:
                self.meta[key] = list(gathered.meta.get(key) or [])[: len(self.reached)]

    def emit(self, kind: str, **fields: Any) -> None:
        if self.on_event is not None:
            event = {"type": kind, "index": self.state["index"], "total": self.total}
            event["stage"] = self.state["stage"]
            event.update(fields)
            self.on_event(to_jsonable(event))

    def write_observations(self, observations: Observations) -> None:
        """The one serialisation of the observations: kept in the outcome, written to disk;
        the views tracked so far carry their points (:meth:`_Tracking.merged`)."""
        with self._write_lock:
            merged = dataclasses.replace(self.tracking.merged(observations), mount=self.mount)
            doc = observations_to_document(merged)
            self.outcome.observations = doc
            _write_json(self.job_dir / "observations.json", doc)

    def gathered_so_far(self) -> Observations:
        """The observations of every view gathered so far (poses, no points)."""
        size = tuple(self.camera.image_size)
        reached = list(self.reached)
        meta = _meta_of(self.meta, len(reached))
        return _gathered(reached, self.camera.stereo, size, meta)  # type: ignore[arg-type]

    def gather(
        self, i: int, pose: list[float], speed: float, acceleration: float, settle_s: float | None
    ) -> None:
        """View ``i``: move, settle, read the pose reached, grab, write the frame(s) and the
        observations so far."""
        arm, camera = self.arm, self.camera
        self.state.update(index=i, stage="moving")
        _check_cancel(self.cancel)
        self.emit("progress")
        arm.move_linear(pose, speed, acceleration)
        _check_cancel(self.cancel)
        _settle(arm, settle_s)
        actual = [float(v) for v in arm.actual_tcp_pose()]
        self.emit("pose_reached", pose=actual, commanded=pose)
        self.state["stage"] = "grabbing"
        frame = camera.grab()
        images = {frame_path(i): frame.image}
        fields: dict[str, Any] = {"frame": frame_path(i), "timestamp": frame.timestamp}
        if camera.stereo:
            if frame.image_right is None:
                raise RuntimeError(f"view {i + 1}: the stereo camera returned no right image")
            images[frame_path(i, right=True)] = frame.image_right
            self.meta["frames_right"].append(frame_path(i, right=True))
            fields["frame_right"] = frame_path(i, right=True)
        del frame
        self.meta["frames"].append(frame_path(i))
        self.reached.append(actual)
        size = tuple(camera.image_size)
        # the pose on disk before the frame: a kill at any moment leaves no frame without it
        self.write_observations(_gathered(self.reached, camera.stereo, size, dict(self.meta)))
        for name, image in images.items():
            _write_image(self.job_dir / name, image)
        del images
        self.emit("frame_grabbed", **fields)

    def track(self) -> Observations:
        """Every view's saved frames tracked (read back one at a time, or the background
        tracking's value when it covered every view); the observations rewritten."""
        self.state.update(index=self.total - 1, stage="tracking")
        self.emit("progress")
        observations, report = self.tracking.all_views()
        self.write_observations(observations)
        self.emit(
            "tracked",
            tracks=report.complete_tracks,
            summary=report.summary(),
            report=report.to_dict(),
        )
        _check_cancel(self.cancel)  # a cancel during tracking: the points kept, no solve
        return observations

    def solve(self, observations: Observations, method: str) -> None:
        """The tracked observations solved; ``result.json``. A cancel abandons the solve
        at its next progress report (the refinement's stages and iterations) and, in any
        case, once it returns: no ``result.json``."""
        self.state["stage"] = "solving"
        _check_cancel(self.cancel)
        self.emit("progress")
        options = self.solve_options(observations) if self.solve_options else {}

        def report(event: dict[str, Any]) -> None:
            _check_cancel(self.cancel)
            self.emit(event.pop("type"), **event)

        result = solve_reporting(
            dataclasses.replace(observations, mount=self.mount), method, report, options
        )
        _check_cancel(self.cancel)
        self.outcome.result = result
        _write_json(self.job_dir / "result.json", result)
        self.emit("solved", verdict=result["verdict"], method=result.get("method"))

    def cancelled(self) -> RoutineOutcome:
        state = self.state
        self.outcome.state, self.outcome.result = "cancelled", None
        self.outcome.error = (
            f"cancelled at view {state['index'] + 1} of {self.total} ({state['stage']})"
        )
        self.emit("cancelled", error=self.outcome.error)
        return self.outcome


class _Tracking:
    """Each view's saved frames tracked after it, in a background thread, one
    tracking at a time (an :class:`~tracking.IncrementalTracker`: only the views new
    since the last one are tracked) (a request made while one runs is served when it ends, with
    every view gathered by then). ``latest`` is the newest value, of its first views."""

    def __init__(self, run: _Run) -> None:
        self.run = run
        self.options = TrackingOptions()
        self.latest: tuple[Observations, TrackingReport] | None = None
        self._tracker: IncrementalTracker | None = None  # the tracks so far, grown per view
        self._track_lock = threading.Lock()
        self._wanted = 0
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def _track(self, count: int) -> tuple[Observations, TrackingReport]:
        run = self.run
        frames = SavedFrames(run.job_dir, count, run.camera.stereo)
        meta = _meta_of(run.meta, count)
        with self._track_lock:  # only the new views are tracked (one at a time)
            if self._tracker is None or self._tracker.options != self.options:
                self._tracker = IncrementalTracker(self.options)
            self._tracker.extend(frames, run.reached[:count])
            return self._tracker.observations(meta)

    def request(self, count: int) -> None:
        """Track the first ``count`` views (in the background)."""
        with self._lock:
            self._wanted = max(self._wanted, count)
            if self._thread is None or not self._thread.is_alive():
                self._thread = threading.Thread(target=self._serve, daemon=True)
                self._thread.start()

    def _serve(self) -> None:
        while True:
            with self._lock:
                done = 0 if self.latest is None else len(self.latest[0].views)
                count = self._wanted
                if count <= done:
                    return
            try:
                tracked = self._track(count)
            except Exception:  # e.g. no corners yet: the final tracking reports it
                with self._lock:
                    if self._wanted <= count:
                        return
                continue
            with self._lock:
                self.latest = tracked
            try:
                self.run.write_observations(self.run.gathered_so_far())
            except OSError:  # a full or read-only disk: the routine's own next write says so
                return

    def wait(self) -> None:
        thread = self._thread
        if thread is not None:
            thread.join()

    def all_views(self) -> tuple[Observations, TrackingReport]:
        """Every view tracked: the background value when it covers them all."""
        self.wait()
        count = len(self.run.reached)
        if self.latest is None or len(self.latest[0].views) != count:
            tracked = self._track(count)
            with self._lock:
                self.latest = tracked
        return self.latest

    def finish(self) -> None:
        """After a cancel or a failure (the arm stopped): track what was gathered, so
        the kept observations carry points; a tracking failure leaves them as they are."""
        if not self.run.reached:
            return
        try:
            self.all_views()
        except Exception:  # the routine's own error is the one to report
            return
        self.run.write_observations(self.run.gathered_so_far())

    def merged(self, gathered: Observations) -> Observations:
        """``gathered`` with the points of the views tracked so far (the others: poses)."""
        if self.latest is None:
            return gathered
        tracked = self.latest[0]
        k = len(tracked.views)
        if k >= len(gathered.views):
            return tracked
        meta = {**tracked.meta, **_frames_meta(gathered.meta), "tracked_views": k}
        return dataclasses.replace(tracked, views=tracked.views + gathered.views[k:], meta=meta)


def _frames_meta(meta: dict[str, Any]) -> dict[str, Any]:
    return {k: meta[k] for k in ("frames", "frames_right") if k in meta}


def _meta_of(meta: dict[str, Any], count: int) -> dict[str, Any]:
    """``meta`` with the frame lists of the first ``count`` views."""
    return {**meta, **{k: list(v[:count]) for k, v in _frames_meta(meta).items()}}


def track_job(job_dir: Path, tracking: TrackingOptions | None = None) -> TrackingReport:
    """Track the saved frames of a job directory (``plan.json``, ``observations.json``
    and ``frames/``, as the routine wrote them) again; ``observations.json`` rewritten
    with the points of every view. :class:`JobDirError` when there is nothing to track."""
    job_dir = Path(job_dir)
    obs = read_job_observations(job_dir)
    plan = read_job_plan(job_dir)
    frames = obs.meta.get("frames") or []
    count = min(len(obs.views), len(frames))
    if count == 0:
        raise JobDirError(f"{job_dir}: no saved frames to track")
    poses = [list(v.tcp_pose) if v.tcp_pose is not None else None for v in obs.views[:count]]
    options = tracking or TrackingOptions(roi=scene_roi(plan, obs.image_size))
    saved = SavedFrames(job_dir, count, obs.rig == "stereo")
    tracked, report = track_views(saved, poses, options, meta=_meta_of(obs.meta, count))
    tracked = dataclasses.replace(tracked, mount=obs.mount)
    _write_json(job_dir / "observations.json", observations_to_document(tracked))
    return report


def kept_frame_path(name: str, redo: int) -> str:
    """Where a frame replaced by the ``redo``-th redo of its view is kept."""
    stem, _, suffix = name.rpartition(".")
    return f"{stem}.before-redo-{redo}.{suffix}"


def redo_view(
    arm: Arm,
    camera: Camera,
    job_dir: Path,
    view: int,
    *,
    speed: float,
    acceleration: float,
    on_event: EventSink | None = None,
    cancel: threading.Event | None = None,
    settle_s: float | None = None,
) -> TrackingReport:
    """View ``view`` (numbered from 1) of the job in ``job_dir`` again: the routine's
    checks of its planned pose (:func:`_check_before_moving`: the plan's verdict, 6
    finite numbers, reachable), a move there (the driver's own checks of the straight
    move), settle, grab; the old frame kept (:func:`kept_frame_path`), the new one in
    its place, the view's pose the one reached, then every view tracked again
    (:func:`track_job`; the tracks run through the views). :class:`JobDirError` names
    what the job lacks, :class:`~drivers.interfaces.MotionError` what the checks refused,
    :class:`CancelledError` a cancel (the arm stopped)."""
    job_dir = Path(job_dir)
    the_plan = read_job_plan(job_dir)
    doc = json.loads((job_dir / "observations.json").read_text(encoding="utf-8"))
    views, meta = doc["views"], doc.setdefault("meta", {})
    frames = [meta.get("frames") or []] + (
        [meta.get("frames_right") or []] if camera.stereo else []
    )
    if not 1 <= view <= min(len(views), len(the_plan.poses), *(len(f) for f in frames)):
        raise JobDirError(f"{job_dir}: no view {view} with a saved frame to redo")
    i, pose = view - 1, [float(v) for v in the_plan.poses[view - 1]]
    problem = _check_before_moving(arm, camera, the_plan, [pose], "auto")
    if problem is not None:
        raise MotionError(f"view {view}: {problem}")

    def emit(kind: str, stage: str, **fields: Any) -> None:
        if on_event is not None:
            event = {"type": kind, "index": i, "total": len(views), "stage": stage}
            on_event(to_jsonable({**event, **fields}))

    watcher = _CancelWatcher(arm, cancel)
    try:
        _check_cancel(cancel)
        emit("progress", "moving")
        arm.move_linear(pose, speed, acceleration)
        _check_cancel(cancel)
        _settle(arm, settle_s)
        actual = [float(v) for v in arm.actual_tcp_pose()]
        emit("pose_reached", "moving", pose=actual, commanded=pose)
        frame = camera.grab()
    except BaseException:
        arm.stop()
        raise
    finally:
        watcher.close()
    images = [frame.image] + ([frame.image_right] if camera.stereo else [])
    if any(image is None for image in images):
        raise RuntimeError(f"view {view}: the stereo camera returned no right image")
    redo = 1 + sum(1 for r in meta.get("redone") or [] if r.get("view") == view)
    kept = []
    for names, image in zip(frames, images, strict=True):
        name = names[i]
        os.replace(job_dir / name, job_dir / kept_frame_path(name, redo))
        _write_image(job_dir / name, image)
        kept.append(kept_frame_path(name, redo))
    views[i]["tcp_pose"] = actual
    meta.setdefault("redone", []).append({"view": view, "kept": kept, "time": time.time()})
    _write_json(job_dir / "observations.json", doc)
    emit("frame_grabbed", "grabbing", frame=frames[0][i], kept=kept)
    emit("progress", "tracking")
    return track_job(job_dir)


def read_job_observations(job_dir: Path) -> Observations:
    """The observations a job directory kept; :class:`JobDirError` names the file."""
    path = Path(job_dir) / "observations.json"
    try:
        return parse_observations_json(path.read_bytes())
    except OSError as exc:
        raise JobDirError(f"{path}: cannot read: {exc.strerror}") from None
    except ObservationError as exc:
        raise JobDirError(f"{path}: {exc}") from None


def read_job_plan(job_dir: Path) -> Plan:
    """The plan a job directory kept (``plan.json``)."""
    path = Path(job_dir) / "plan.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        return Plan(
            poses=[[float(v) for v in p] for p in doc["poses"]],
            verdict=str(doc["verdict"]),
            reasons=list(doc.get("reasons") or []),
            predicted=dict(doc.get("predicted") or {}),
        )
    except OSError as exc:
        raise JobDirError(f"{path}: cannot read: {exc.strerror}") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise JobDirError(f"{path}: not a plan document: {exc}") from None


def _check_before_moving(
    arm: Arm, camera: Camera, plan: Plan, poses: list[list[float]], method: str
) -> str | None:
    """Why the plan cannot be run on these devices, or ``None``."""
    if not poses:
        return "the plan has no poses"
    if plan.verdict != "ok":
        why = "; ".join(plan.reasons) if plan.reasons else "no reason given"
        return f"the plan's verdict is {plan.verdict!r} ({why}); nothing was moved"
    if method == "stereo" and not camera.stereo:
        return "method 'stereo' needs a stereo camera; this one is mono"
    for i, pose in enumerate(poses):
        if len(pose) != 6 or not all(np.isfinite(pose)):
            return f"pose {i + 1} of {len(poses)} is not 6 finite numbers: {pose}"
        if not arm.is_reachable(pose):
            shown = "[" + ", ".join(f"{v:.4f}" for v in pose) + "]"
            return (
                f"pose {i + 1} of {len(poses)} {shown} is unreachable by the arm "
                "(inverse kinematics within the joint limits and the workspace box); "
                "nothing was moved"
            )
    return None


def _check_cancel(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise CancelledError


def _settle(arm: Arm, settle_s: float | None) -> None:
    settle = getattr(arm, "settle", None)
    if settle_s is None and callable(settle):
        settle()
    else:
        time.sleep(DEFAULT_SETTLE_S if settle_s is None else settle_s)


def _describe(exc: Exception, state: dict[str, Any], total: int) -> str:
    where = f"view {state['index'] + 1} of {total}, {state['stage']}"
    if isinstance(exc, MotionError):
        kind = "the arm refused or failed"
    elif isinstance(exc, TrackingError):
        kind = "tracking failed"
    elif isinstance(exc, ObservationError):
        kind = "the tracked observations are invalid"
    else:
        kind = type(exc).__name__
    return f"{kind} ({where}): {exc}"
