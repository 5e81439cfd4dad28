"""``motioncal calibrate --robot URL --camera URL``: plan, move, grab, track, solve.

Runs the one calibration sequence (:func:`service.calibration.calibrate`:
devices opened by URL, ``sim``, ``sim:stereo``, ``ur://HOST``, ``oak://``...;
views planned from where the arm is; the routine) with the flags as the
operator's part of its :class:`~service.calibration.CalibrationSpec`; prints
the plan and its predicted accuracy, a progress bar, the result and, on the
simulator, its error against the ground truth. Ctrl-C cancels:
the arm is stopped and what was gathered is kept in the data directory.

Exit status: 0 a result with verdict ``ok``; 2 bad input (devices, plan
request); 3 a verdict other than ``ok`` (the plan's or the solver's); 4 the
routine failed or was cancelled; 130 cancelled by Ctrl-C (SIGINT; the shell's
convention, 128 + 2): the arm stopped, what was gathered kept and named.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import threading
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
)
from service.commands.calibrate_remote import calibrate_remote
from service.commands.common import EXIT_OK, EXIT_VERDICT, add_server_options, fail
from service.commands.routine_args import add_routine_arguments, plan_fields
from service.config import Device
from service.registry import DeviceUrlError
from service.routine import RoutineOutcome
from service.summary import summarise

EXIT_ROUTINE = 4
EXIT_INTERRUPTED = 130
"""Ctrl-C (SIGINT) cancelled the routine: 128 + the signal's number, as a shell reports it."""
BAR_WIDTH = 24


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="run the calibration routine: plan, move, grab, track, solve"
    )
    add_routine_arguments(p)
    p.add_argument("--robot", default="sim", help="arm URL: sim, sim:ur10e, ur://HOST, ...")
    p.add_argument("--camera", default="sim", help="camera URL: sim, sim:stereo, oak://, ...")
    p.add_argument("--data-dir", help="job directory for frames and results (default: a new one)")
    p.add_argument("--dry-run", action="store_true", help="plan and check only, no motion")
    add_server_options(p, "run on a service; --robot/--camera name its devices")
    p.set_defaults(func=run)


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
    )  # fmt: skip


def run_local(
    args: argparse.Namespace, robot_url: str, camera_url: str, out: TextIO | None = None
) -> int:
    """Plan, print the plan, run the routine (or stop after the checks), print the outcome."""
    out = out or sys.stdout
    hooks = _TerminalHooks(out, args.data_dir)
    try:
        done = calibrate(spec_of(args, robot_url, camera_url), hooks)
    except DeviceUrlError as exc:
        return fail(str(exc))
    except PlanningError as exc:
        return fail(f"cannot plan: {exc}")
    return report(done, hooks.job_dir, out, interrupted=hooks.interrupted)


class _TerminalHooks(CalibrationHooks):
    """The plan printed, the job directory made, the routine run with a progress bar
    on stderr; Ctrl-C cancels."""

    def __init__(self, out: TextIO, data_dir: str | None) -> None:
        self.out, self.data_dir = out, data_dir
        self.job_dir: Path | None = None
        self.on_event = progress_bar
        self.cancel = threading.Event()
        self.interrupted = False  # Ctrl-C set the cancel

    def planned(self, the_plan: Plan) -> Path | None:
        print(describe_plan(the_plan), file=self.out)
        if the_plan.verdict != "ok":
            return None
        self.job_dir = (
            Path(self.data_dir) if self.data_dir else Path(tempfile.mkdtemp(prefix="motioncal-"))
        )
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
        if outcome.observations:
            n = len(outcome.observations.get("views", []))
            print(f"kept: {job_dir / 'observations.json'} and the frames of {n} views", file=out)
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
    intr = result.get("intrinsics") or {}
    for name, K_true in (("", truth.K), ("right ", truth.K_right)):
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


def _estimated_K(intrinsics: dict[str, Any], side: str) -> np.ndarray | None:
    """The estimated ``K`` of the left/only (``side=""``) or right camera, if any."""
    if side == "right":
        right = intrinsics.get("right")
        K = right.get("K") if isinstance(right, dict) else intrinsics.get("K_right")
    else:
        left = intrinsics.get("left")
        K = left.get("K") if isinstance(left, dict) else intrinsics.get("K")
    return None if K is None else np.asarray(K, float)


def progress_bar(event: dict[str, Any], stream: TextIO | None = None) -> None:
    """One line on ``stream`` (stderr) redrawn at every event."""
    stream = stream or sys.stderr
    total = max(int(event.get("total") or 1), 1)
    stage = event.get("stage", "")
    done = int(event.get("index", 0)) + (1 if event["type"] == "frame_grabbed" else 0)
    if stage in ("tracking", "solving") or event["type"] in ("tracked", "solved"):
        done = total
    filled = round(BAR_WIDTH * done / total)
    text = f"[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {done}/{total} {stage:9s}"
    if event["type"] == "tracked":
        text += f" {event.get('tracks', 0)} tracks"
    elif event["type"] == "solved":
        text += f" verdict {event.get('verdict')}"
    elif event["type"] in ("failed", "cancelled"):
        text += f" {event['type']}"
    stream.write("\r" + text.ljust(60))
    stream.flush()
