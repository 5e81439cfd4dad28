"""motioncal track JOBDIR: track a job's saved frames again.

For an interrupted job (Ctrl-C, a lost connection, a cancel) or to try the
tracker again: reads the job directory the routine wrote (``plan.json``,
``observations.json``, ``frames/``), tracks every saved view
(:func:`service.routine.track_job`) and rewrites ``observations.json`` with the
points, ready for ``motioncal solve JOBDIR/observations.json``.
``--server URL`` does the same with a job of a running service (``JOBDIR`` is then
its job id; ``POST /v1/calibrations/{id}/track``, :func:`service.client.remote_track`).
Exit status: 0 tracked, 2 nothing to track (the message names the file) or the
service refused.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from service.client import ServiceError, remote_track
from service.commands.common import EXIT_OK, add_server_options, fail
from service.routine import JobDirError, track_job
from tracking import TrackingError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="track the saved frames of a job directory again (observations.json rewritten)",
        description="Track the saved frames of a job directory; observations.json rewritten.",
    )
    p.add_argument(
        "job_dir",
        metavar="JOBDIR",
        help="a job directory of motioncal calibrate (with --server: the service's job id)",
    )
    add_server_options(p, "track a job of a running motioncal service (JOBDIR: its job id)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "server", None):
        return run_remote(args)
    job_dir = Path(args.job_dir)
    try:
        report = track_job(job_dir)
    except (JobDirError, TrackingError) as exc:
        return fail(str(exc))
    print(report.summary())
    print(f"written: {job_dir / 'observations.json'}")
    print(f"solve it: motioncal solve {job_dir / 'observations.json'}")
    return EXIT_OK


def run_remote(args: argparse.Namespace) -> int:
    """The service's job ``args.job_dir`` (an id) tracked again there."""
    job_id = args.job_dir
    try:
        tracked = remote_track(args.server, job_id, insecure_token=args.insecure_token)
    except ServiceError as exc:
        return fail(str(exc))
    print(tracked.get("summary", ""))
    where = f"{args.server.rstrip('/')}/v1/calibrations/{job_id}/observations"
    print(f"written: job {job_id}'s observations ({where})")
    return EXIT_OK
