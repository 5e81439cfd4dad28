"""motioncal track JOBDIR: track a job's saved frames again.

For an interrupted job (Ctrl-C, a lost connection, a cancel) or to try the
tracker again: reads the job directory the routine wrote (``plan.json``,
``observations.json``, ``frames/``), tracks every saved view
(:func:`service.routine.track_job`) and rewrites ``observations.json`` with the
points, ready for ``motioncal solve JOBDIR/observations.json``.
Exit status: 0 tracked, 2 nothing to track (the message names the file).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from service.commands.common import EXIT_OK, fail
from service.routine import JobDirError, track_job
from tracking import TrackingError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="track the saved frames of a job directory again (observations.json rewritten)",
        description="Track the saved frames of a job directory; observations.json rewritten.",
    )
    p.add_argument("job_dir", metavar="JOBDIR", help="a job directory of motioncal calibrate")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    job_dir = Path(args.job_dir)
    try:
        report = track_job(job_dir)
    except (JobDirError, TrackingError) as exc:
        return fail(str(exc))
    print(report.summary())
    print(f"written: {job_dir / 'observations.json'}")
    print(f"solve it: motioncal solve {job_dir / 'observations.json'}")
    return EXIT_OK
