"""motioncal calibrate --robot URL --camera URL: plan, move, grab, track, solve.

Runs the one calibration sequence (:func:`service.calibration.calibrate`:
devices opened by URL, ``sim``, ``sim:stereo``, ``ur://HOST``, ``oak://``...;
views planned from where the arm is; the routine) with the flags as the
operator's part of its :class:`~service.calibration.CalibrationSpec`; prints
the plan and its predicted accuracy, the progress (a bar on a terminal, one
plain line per step otherwise), the result and, on the simulator, its error
against the ground truth. Ctrl-C cancels: the arm is stopped and what was
gathered is kept, tracked, in the job directory (under the data directory's
``jobs/`` unless ``--job-dir`` says where); ``--resume JOBDIR`` goes on from the
view where it stopped (:func:`service.calibration.resume`).

Exit status: 0 a result with verdict ``ok``; 2 bad input (device URLs, plan
request); 3 a verdict other than ``ok`` (the plan's or the solver's); 4 the
routine failed or was cancelled; 5 a device did not answer (one line naming it
and what to check); 130 cancelled by Ctrl-C (SIGINT; the shell's convention,
128 + 2): the arm stopped, what was gathered kept and named.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from scipy.spatial.transform import Rotation

from planner import Plan
from service.calibration import (
    CalibrationHooks,
    CalibrationOutcome,
    CalibrationSpec,
    PlanningError,
    calibrate,
    resume,
)
from service.commands.calibrate_remote import calibrate_remote
from service.commands.common import (
    EXIT_OK,
    EXIT_ROUTINE,
    EXIT_VERDICT,
    POSE_UNITS,
    BadInputError,
    add_server_options,
    device_failure,
    fail,
)
from service.commands.factory_args import add_factory_options, factory_document
from service.commands.progress import progress_sink
from service.commands.routine_args import add_routine_arguments, plan_fields
from service.config import ConfigError, Device, load_settings
from service.registry import DeviceError, DeviceUrlError
from service.routine import JobDirError, RoutineOutcome
from service.summary import summarise

EXIT_INTERRUPTED = 130
"""Ctrl-C (SIGINT) cancelled the routine: 128 + the signal's number, as a shell reports it."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate",
        help="run the calibration routine: plan, move, grab, track, solve",
        description="Plan, move, grab, track and solve on a robot arm and its camera.",
    )
    add_routine_arguments(p)
    p.add_argument(
        "--robot", default="sim", help="arm URL: sim, sim:ur10e, ur://HOST, ... (default sim)"
    )
    p.add_argument(
        "--camera",
        default="sim",
        help="camera URL: sim, sim:stereo, oak://, uvc://INDEX, ... (default sim)",
    )
    add_job_arguments(p)
    add_factory_options(p)
    p.add_argument("--dry-run", action="store_true", help="plan and check only, no motion")
    p.add_argument(
        "--resume",
        metavar="JOBDIR",
        help="go on with an interrupted job from the view where it stopped (its devices, "
        "plan, method and motion caps; the other options are ignored); with --server, "
        "JOBDIR is the service's job id",
    )
    add_server_options(p, "run on a service; --robot/--camera name its devices")
    p.set_defaults(func=run)


def add_job_arguments(p: argparse.ArgumentParser) -> None:
    """Where the job goes and how progress is shown (``calibrate``, ``demo``)."""
    p.add_argument(
        "--job-dir",
        metavar="DIR",
        help="the job directory for frames and results (default: a new one under the data "
        "directory's jobs/)",
    )
    p.add_argument(
        "--data-dir",
        metavar="DIR",
        help="the data directory (default: the configuration's, $XDG_DATA_HOME/motioncal "
        "or ~/.local/share/motioncal)",
    )
    p.add_argument(
        "--progress",
        choices=["auto", "bar", "lines"],
        default="auto",
        help="a bar redrawn on a terminal, or one plain line per step (default auto: the "
        "bar when stdout and stderr are terminals)",
    )


def run(args: argparse.Namespace) -> int:
    if getattr(args, "server", None):
        return calibrate_remote(args)
    return run_local(args, args.robot, args.camera)


def spec_of(args: argparse.Namespace, robot_url: str, camera_url: str) -> CalibrationSpec:
    """The flags as a :class:`CalibrationSpec` (no configuration: the drivers' limits)."""
    return CalibrationSpec(
        robot=Device(robot_url, robot_url), camera=Device(camera_url, camera_url),
        method=args.method, dry_run=args.dry_run, speed=args.speed,
        acceleration=args.acceleration, plan=plan_fields(args),
        factory=factory_document(args), factory_prior=getattr(args, "factory_prior", None),
    )  # fmt: skip


def run_local(
    args: argparse.Namespace, robot_url: str, camera_url: str, out: TextIO | None = None
) -> int:
    """Plan, print the plan, run the routine (or stop after the checks), print the outcome."""
    out = out or sys.stdout
    resumed = getattr(args, "resume", None)
    try:
        job_dir = Path(resumed) if resumed else new_job_dir(args)
    except ConfigError as exc:
        return fail(str(exc))
    hooks = _TerminalHooks(out, job_dir, progress_sink(args.progress))
    try:
        if resumed:
            print(f"resuming the job in {job_dir}", file=out)
            done = resume(job_dir, hooks)
            if hooks.job_dir is None and done.routine is not None:
                print("nothing to resume: every view was gathered and solved", file=out)
        else:
            done = calibrate(spec_of(args, robot_url, camera_url), hooks)
    except DeviceUrlError as exc:
        return fail(str(exc))
    except DeviceError as exc:
        return device_failure(exc)
    except PlanningError as exc:
        return fail(f"cannot plan: {exc}")
    except JobDirError as exc:
        return fail(f"cannot resume: {exc}")
    except BadInputError as exc:
        return fail(str(exc))
    return report(done, hooks.job_dir, out, interrupted=hooks.interrupted)


def new_job_dir(args: argparse.Namespace) -> Path:
    """``--job-dir``, else a new directory under the data directory's ``jobs/``
    (named by the time it was made, UTC, and a random suffix)."""
    if args.job_dir:
        return Path(args.job_dir)
    settings = load_settings(data_dir=args.data_dir)
    stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    return settings.jobs_dir / f"cli-{stamp}-{secrets.token_hex(3)}"


class _TerminalHooks(CalibrationHooks):
    """The plan printed, the job directory made, the routine run with its progress on
    stderr; Ctrl-C cancels."""

    def __init__(
        self, out: TextIO, job_dir: Path, on_event: Callable[[dict[str, Any]], None]
    ) -> None:
        self.out, self.planned_dir = out, job_dir
        self.job_dir: Path | None = None
        self.on_event = on_event
        self.cancel = threading.Event()
        self.interrupted = False  # Ctrl-C set the cancel

    def planned(self, the_plan: Plan) -> Path | None:
        print(describe_plan(the_plan), file=self.out)
        if the_plan.verdict != "ok":
            return None
        self.job_dir = self.planned_dir
        self.job_dir.mkdir(parents=True, exist_ok=True)
        print(f"\njob directory  {self.job_dir}", file=self.out)
        return self.job_dir

    def run(self, routine: Callable[[], RoutineOutcome]) -> RoutineOutcome:
        """The routine in a worker thread; Ctrl-C in this one sets the cancel. The worker
        says it is done through an event it sets last: ``Thread.join`` interrupted by
        Ctrl-C can report a live thread dead (issue 12, finding 11: ``KeyError: 'outcome'``)."""
        box: dict[str, Any] = {}
        done = threading.Event()

        def work() -> None:
            try:
                box["outcome"] = routine()
            except BaseException as exc:  # handed to this thread, raised here
                box["error"] = exc
            finally:
                done.set()

        threading.Thread(target=work, daemon=True).start()
        while not done.is_set():
            try:
                done.wait(0.2)
            except KeyboardInterrupt:
                print("\ncancelling: stopping the arm...", file=sys.stderr)
                self.interrupted = True
                self.cancel.set()
        print(file=sys.stderr)
        if "error" in box:
            raise box["error"]
        return box["outcome"]


def report(
    done: CalibrationOutcome, job_dir: Path | None, out: TextIO, interrupted: bool = False
) -> int:
    """The routine's outcome for the operator, and the exit status (``interrupted``:
    Ctrl-C cancelled it)."""
    outcome = done.routine
    if outcome is None:  # the plan's verdict is not ok
        return EXIT_VERDICT
    if outcome.state == "dry_run":
        print("dry run: every pose is reachable; nothing was moved", file=out)
        return EXIT_OK
    if outcome.state != "succeeded" or outcome.result is None:
        print(f"\nroutine {outcome.state}: {outcome.error}", file=out)
        if outcome.observations and job_dir is not None:
            n = len(outcome.observations.get("views", []))
            print(f"kept: {job_dir / 'observations.json'} and the frames of {n} views", file=out)
            print(f"go on from where it stopped: motioncal calibrate --resume {job_dir}", file=out)
        else:
            print(f"kept: nothing was gathered ({job_dir} has the plan)", file=out)
        return EXIT_INTERRUPTED if interrupted and outcome.state == "cancelled" else EXIT_ROUTINE
    print("\n" + summarise(outcome.result), file=out)
    if done.ground_truth is not None:
        print("\nagainst the simulator's ground truth", file=out)
        for line in truth_lines(outcome.result, done.ground_truth):
            print("  " + line, file=out)
    return EXIT_OK if outcome.result["verdict"] == "ok" else EXIT_VERDICT


def describe_plan(the_plan: Plan) -> str:
    """The plan and its predicted accuracy, for the operator."""
    pred = the_plan.predicted or {}
    lines = [f"plan     {len(the_plan.poses)} views, verdict {the_plan.verdict}"]
    lines += [f"  reason   {r}" for r in the_plan.reasons]
    for key, label, unit in (
        ("rotation_error_deg", "predicted hand-eye rotation error", "deg"),
        ("rotation_error_p90_deg", "  90th percentile", "deg"),
        ("perspective_bias_deg", "predicted affine bias (perspective)", "deg"),
        ("noise_px", "for a pixel noise of", "px"),
        ("motion_time_s", "motion time", "s"),
        ("travel_m", "travel", "m"),
    ):
        value = pred.get(key)
        if isinstance(value, int | float):
            lines.append(f"  {label:38s} {value:.3g} {unit}")
    lines.append(f"  poses: base<-TCP, {POSE_UNITS}; pose 1 is the start")
    for i, pose in enumerate(the_plan.poses):
        shown = ", ".join(f"{v:+.4f}" for v in pose)
        lines.append(f"  pose {i + 1:2d}  [{shown}]")
    return "\n".join(lines)


def truth_lines(result: dict[str, Any], truth: Any) -> list[str]:
    """The result's errors against a simulated camera's ground truth."""
    lines = []
    hand_eye = result.get("hand_eye") or {}
    if "R_camera_tcp" in hand_eye:
        R = np.asarray(hand_eye["R_camera_tcp"])
        err = np.degrees(Rotation.from_matrix(R @ truth.R_camera_tcp.T).magnitude())
        lines.append(f"hand-eye rotation error    {err:.3f} deg")
    if "t_camera_tcp" in hand_eye:
        dt = np.asarray(hand_eye["t_camera_tcp"]) - truth.T_camera_tcp[:3, 3]
        lines.append(f"hand-eye translation error {1000 * np.linalg.norm(dt):.2f} mm")
    lines += fixed_truth_lines(result, truth)
    intr = result.get("intrinsics") or {}
    for name, K_true in (("", truth.K), ("right ", getattr(truth, "K_right", None))):
        K = _estimated_K(intr, name.strip())
        if K is None or K_true is None:
            continue
        rel = abs(K[0, 0] - K_true[0, 0]) / K_true[0, 0]
        pp = np.hypot(K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2])
        lines.append(
            f"{name}focal length fx        {K[0, 0]:.1f} px (true {K_true[0, 0]:.1f}, "
            f"{100 * rel:.2f} % off); principal point {pp:.1f} px off"
        )
    if intr.get("model") == "affine":
        true_ratio = truth.K[1, 1] / truth.K[0, 0]
        lines.append(
            f"aspect ratio fy/fx         {intr['aspect_ratio']:.4f} (true {true_ratio:.4f})"
        )
    return lines


def fixed_truth_lines(result: dict[str, Any], truth: Any) -> list[str]:
    """A fixed camera's pose errors (``T_base_camera``) against a simulated cell's truth."""
    base_camera = result.get("base_camera") or {}
    if "R_base_camera" not in base_camera:
        return []
    R_true = truth.T_base_camera[:3, :3]
    R = np.asarray(base_camera["R_base_camera"])
    err = np.degrees(Rotation.from_matrix(R @ R_true.T).magnitude())
    lines = [f"camera-in-base rotation error    {err:.3f} deg"]
    if "t_base_camera" in base_camera:
        dt = np.asarray(base_camera["t_base_camera"]) - truth.T_base_camera[:3, 3]
        lines.append(f"camera-in-base translation error {1000 * np.linalg.norm(dt):.2f} mm")
    return lines


def _estimated_K(intrinsics: dict[str, Any], side: str) -> np.ndarray | None:
    """The estimated ``K`` of the left/only (``side=""``) or right camera, if any."""
    if side == "right":
        right = intrinsics.get("right")
        K = right.get("K") if isinstance(right, dict) else intrinsics.get("K_right")
    else:
        left = intrinsics.get("left")
        K = left.get("K") if isinstance(left, dict) else intrinsics.get("K")
    return None if K is None else np.asarray(K, float)
