"""motioncal verify JOBDIR --views 3: check a calibration at poses it did not use.

Moves to ``--views`` new poses the planner designs (checked for reach and the
workspace before anything moves; ``--dry-run`` stops there), grabs, tracks the
calibration's scene points into the new frames, and compares where they are
with where the calibration predicts them (:mod:`service.verify`): the error in
px, in mm at the scene and in degrees of the camera's pose, and pass/fail
against the calibration's own uncertainty at a stated false-alarm rate.
Exit status: 0 passed (or a dry run), 2 bad input, 3 failed, 4 the routine
failed, 5 a device did not answer.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.calibration import PlanningError
from service.commands.common import EXIT_OK, EXIT_ROUTINE, EXIT_VERDICT, device_failure, fail
from service.registry import DeviceError, DeviceUrlError
from service.routine import JobDirError
from service.verify import verify_job
from solver.documents.result import to_jsonable
from solver.verification import VerificationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "verify",
        help="check a calibration at new poses: prediction error in px, mm, deg; pass/fail",
        description="Move to new poses, track the calibration's scene points there and test "
        "the prediction error against the calibration's own uncertainty.",
    )
    add_check_arguments(p, 3, "new poses to check at")
    p.set_defaults(func=run)


def add_check_arguments(p: argparse.ArgumentParser, views: int, views_help: str) -> None:
    """The options of a check of a job's calibration (``verify``, ``drift``)."""
    p.add_argument("job_dir", metavar="JOBDIR", help="a job directory of motioncal calibrate")
    p.add_argument("--views", type=int, default=views, help=f"{views_help} (default {views})")
    p.add_argument("--dry-run", action="store_true", help="plan and check the poses only")
    p.add_argument("--camera", default=None, help="another camera URL than the job's")
    p.add_argument("--json", action="store_true", help="the report as JSON on stdout")


def run_check_command(
    args: argparse.Namespace,
    check: Callable[..., dict[str, Any]],
    render: Callable[[dict[str, Any]], str],
    good: Callable[[dict[str, Any]], bool | None],
) -> int:
    """Run ``check`` on the job, print the report; the exit status (module docstrings):
    ``good(report)`` true, false, or ``None`` when the check estimated nothing."""
    if not 1 <= args.views <= 20:
        return fail("--views: between 1 and 20")
    try:
        report = check(Path(args.job_dir), args.views, dry_run=args.dry_run, camera_url=args.camera)
    except (JobDirError, VerificationError, PlanningError, DeviceUrlError) as exc:
        return fail(str(exc))
    except DeviceError as exc:
        return device_failure(exc)
    print(json.dumps(to_jsonable(report), indent=1) if args.json else render(report))
    if report["state"] == "dry_run":
        return EXIT_OK
    verdict = good(report) if report["state"] == "succeeded" else None
    if verdict is None:
        return EXIT_ROUTINE
    return EXIT_OK if verdict else EXIT_VERDICT


def summary(report: dict[str, Any]) -> str:
    """The report in a few lines."""
    lines = [f"verification: {report.get('verdict', report['state'])}  ({report['directory']})"]
    if "error" in report:
        lines.append(f"  {report['error']}")
    if "tests" not in report:
        return "\n".join(lines)
    pose = report["camera_pose_error"]
    lines += [
        f"  views {report['views']}, points {report['points']}, outliers {report['outliers']}",
        f"  prediction error  RMS {report['rms_px']:.3f} px (max {report['max_px']:.3f} px), "
        f"{report['rms_mm']:.3f} mm at the scene",
        f"  camera pose error {pose['rotation_deg']:.4f} deg, {pose['translation_mm']:.3f} mm",
    ]
    for name, t in report["tests"].items():
        lines.append(
            f"  test {name:9s} chi2 {t['chi2']:.1f} / {t['dof']} dof, p = {t['p_value']:.3g} "
            f"(fails above {t['threshold']:.1f})"
        )
    lines.append(f"  false-alarm rate {report['false_alarm_rate']:.0%}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    return run_check_command(args, verify_job, summary, lambda r: r.get("passed"))
