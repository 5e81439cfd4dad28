"""motioncal drift JOBDIR --views 4: has the camera moved since its calibration?

A short re-check run (``--views`` new poses, planned and checked like any
routine; ``--dry-run`` stops after the checks) against the job's stored
calibration (:mod:`service.drift`): every estimated parameter's change with
its 1-sigma and z (a stereo rig's right camera's and ``T_right_left``'s too),
the significance per block and the verdict, ``drift`` or ``no_drift``. Exit
status: 0 no drift (or a dry run), 2 bad input, 3 drift, 4 the routine failed, 5 a
device did not answer.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from service.calibration import CalibrationSpec
from service.commands.common import fail
from service.commands.verify import add_check_arguments, run_check_command
from service.config import Device
from service.drift import drift_job, factory_drift
from solver.factory_prior import SIGNIFICANT_SIGMAS
from solver.verification import VerificationError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "drift",
        help="re-check a stored calibration at a few new poses: change of every parameter",
        description="A short re-check run against a job's calibration: the change of every "
        "parameter with its 1-sigma, its significance and a verdict (drift / no_drift).",
    )
    add_check_arguments(p, 4, "re-check poses")
    p.add_argument("--factory", metavar="SOURCE", default=None,
                   help="against a factory calibration instead (oak://[MXID] or a depthai JSON "
                   "file): a short calibration of --robot and --camera into JOBDIR, a new "
                   "directory")  # fmt: skip
    p.add_argument("--robot", default="sim", help="with --factory: the arm's URL (default sim)")
    p.add_argument(
        "--socket", default="CAM_A", help="with --factory: the mono camera's socket (default CAM_A)"
    )
    p.set_defaults(func=run)


def _number(v: float | None, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def table(report: dict[str, Any]) -> str:
    """The verdict and one line per parameter."""
    lines = [f"drift check: {report.get('verdict', report['state'])}  ({report['directory']})"]
    if "error" in report:
        lines.append(f"  {report['error']}")
    if "parameters" not in report:
        return "\n".join(lines)
    stored = "factory" if "against" in report else "stored"
    lines.append(f"  {'parameter':16s} {stored:>12s} {'re-check':>12s} {'change':>11s} "
                 f"{'1-sigma':>10s} {'z':>6s}")  # fmt: skip
    for p in report["parameters"]:
        lines.append(
            f"  {p['name']:16s} {p['stored']:12.6g} {p['recheck']:12.6g} {p['change']:11.3e} "
            f"{_number(p['sigma'], '10.3e'):>10s} {_number(p['z'], '6.2f'):>6s}"
        )
    for name, t in report.get("tests", {}).items():
        mark = "significant" if t["significant"] else "not significant"
        lines.append(
            f"  {name:21s} chi2 {t['chi2']:7.2f} / {t['dof']}, p = {t['p_value']:.3g}: {mark}"
        )
    if "against" in report:
        lines.append(
            f"  against {report['against']}: significant beyond {SIGNIFICANT_SIGMAS:g} sigma "
            "(ours alone: the factory keeps no 1-sigma)"
        )
        return "\n".join(lines)
    shift = report["mount_position_change_mm"]
    xyz = ", ".join(f"{v:+.3f}" for v in shift["xyz"])
    sd = ", ".join(f"{v:.3f}" for v in shift["sigma_xyz"])
    where = "in the cell" if shift.get("frame") == "base" else "on the tool"
    frame = "base" if shift.get("frame") == "base" else "TCP"
    lines.append(f"  camera position {where} moved [{xyz}] mm (1-sigma [{sd}] mm, {frame} frame)")
    rl = report.get("right_left_change")
    if rl is not None:
        t = ", ".join(f"{v:+.3f}" for v in rl["translation_mm_xyz"])
        t_sd = ", ".join(f"{v:.3f}" for v in rl["sigma_translation_mm_xyz"])
        w = ", ".join(f"{v:+.4f}" for v in rl["rotation_deg_xyz"])
        w_sd = ", ".join(f"{v:.4f}" for v in rl["sigma_rotation_deg_xyz"])
        lines.append(f"  T_right_left moved [{t}] mm (1-sigma [{t_sd}] mm), turned [{w}] deg "
                     f"(1-sigma [{w_sd}] deg), right camera frame")  # fmt: skip
    lines.append(f"  false-alarm rate {report['false_alarm_rate']:.0%}")
    return "\n".join(lines)


def _no_drift(report: dict[str, Any]) -> bool | None:
    return None if "verdict" not in report else report["verdict"] == "no_drift"


def run(args: argparse.Namespace) -> int:
    if args.factory is None:
        return run_check_command(args, drift_job, table, _no_drift)
    if Path(args.job_dir).exists():
        return fail(f"{args.job_dir}: with --factory, JOBDIR is the new job's directory")
    camera = args.camera or "sim"
    spec = CalibrationSpec(Device(args.robot, args.robot), Device(camera, camera))

    def check(job_dir: Path, views: int, dry_run: bool, camera_url: str | None) -> dict:
        from service.oak_calibration import OakCalibrationError  # depthai: only here

        try:
            return factory_drift(
                dataclasses.replace(spec, dry_run=dry_run), args.factory, views, job_dir,
                socket=args.socket,
            )  # fmt: skip
        except OakCalibrationError as exc:
            raise VerificationError(str(exc)) from None

    return run_check_command(args, check, table, _no_drift)
