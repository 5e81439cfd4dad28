"""motioncal review JOB: each view of a calibration, to decide what to exclude or redo.

Per view (numbered from 1): the tracked points, the reprojection RMS of its inliers
(px) and the mismatches the robust refit set aside, from the job's result, and the
robot's TCP pose (:func:`service.review.review_views`). ``JOB`` is a job directory
(``observations.json``, ``result.json``) or, with ``--server URL``, a job id of a
running service (``GET /v1/calibrations/{id}/views``). Exclude what looks wrong and
solve again: ``motioncal solve JOB/observations.json --exclude-views 3,5
--exclude-tracks 17`` (or ``POST /v1/calibrations/{id}/resolve``).
Exit status: 0 shown, 2 nothing to review (the message names the file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from service.client import ServiceClient, ServiceError
from service.commands.common import EXIT_OK, POSE_UNITS, add_server_options, fail
from service.review import review_views


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "review",
        help="each view of a calibration: points, residual RMS, mismatches, robot pose",
        description="Each view of a calibration job: tracked points, reprojection RMS (px), "
        "mismatches and the robot's TCP pose; views numbered from 1.",
    )
    p.add_argument(
        "job", metavar="JOB", help="a job directory (with --server: the service's job id)"
    )
    p.add_argument("--json", action="store_true", help="print the rows as JSON")
    add_server_options(p, "review a job of a running motioncal service (JOB: its job id)")
    p.set_defaults(func=run)


def _read(path: Path) -> dict[str, Any] | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None


def local_rows(job_dir: Path) -> list[dict[str, Any]]:
    """The rows of a job directory; :class:`ValueError` names the file at fault."""
    path = job_dir / "observations.json"
    try:
        observations = _read(path)
        result = _read(job_dir / "result.json")
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path.parent}: cannot read the job: {exc}") from None
    if observations is None:
        raise ValueError(f"{path}: no such file (a job directory of motioncal calibrate?)")
    return [row.to_dict() for row in review_views(observations, result)]


def _number(value: Any, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(rows: list[dict[str, Any]]) -> str:
    """The rows for the operator, with their units."""
    stereo = any(r.get("points_right") is not None for r in rows)
    head = f"{'view':>4}  {'points':>6}  {'RMS px':>7}"
    head += f"  {'right':>6}  {'RMS px':>7}" if stereo else ""
    lines = [head + f"  {'mismatches':>10}  TCP pose (base<-TCP)"]
    for r in rows:
        pose = r.get("tcp_pose")
        shown = "-" if pose is None else "[" + ", ".join(f"{v:+.4f}" for v in pose) + "]"
        line = f"{r['view']:>4}  {r['points']:>6}  {_number(r.get('rms_px'), '7.3f'):>7}"
        if stereo:
            line += f"  {_number(r.get('points_right'), '6d'):>6}"
            line += f"  {_number(r.get('rms_px_right'), '7.3f'):>7}"
        lines.append(line + f"  {r.get('outliers', 0):>10}  {shown}")
    lines.append(f"poses: {POSE_UNITS}; RMS of the view's inliers (- : not reported)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        if args.server:
            with ServiceClient(args.server, insecure_token=args.insecure_token) as client:
                rows = client.views(args.job)
        else:
            rows = local_rows(Path(args.job))
    except (ServiceError, ValueError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(rows, indent=1))
        return EXIT_OK
    print(table(rows))
    where = "OBS.json" if args.server else str(Path(args.job) / "observations.json")
    print(
        f"exclude and solve again: motioncal solve {where} --exclude-views 3,5 --exclude-tracks 17"
    )
    return EXIT_OK
