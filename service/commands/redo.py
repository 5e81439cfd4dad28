"""motioncal redo JOBDIR --view K: gather one view of a calibration again.

For a view whose frame is bad (a blur, someone in the picture, a glint): the
job's devices (``job.json``) are opened, the view's planned pose goes through
the routine's checks (the plan's verdict, reach), the arm moves there, settles
and grabs; the old frame is kept beside the new one
(``view_NNN.before-redo-R.png``) and every view is tracked again
(:func:`service.routine.redo_view`). ``observations.json`` is rewritten; the
result is not: solve again (``motioncal solve JOBDIR/observations.json``).
Views count from 1, as everywhere the operator sees them.
``--server URL`` redoes the view of a job of a running service (``JOBDIR`` is then
its job id; ``POST /v1/calibrations/{id}/views/{K}/redo``), a job of its own that
holds the robot, followed on its event stream; Ctrl-C cancels it.
Exit status: 0 gathered and tracked, 2 bad input (no such job or view) or the
service refused, 4 the move was refused, failed or was cancelled, 5 a device did
not answer.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from drivers.interfaces import MotionError
from service.calibration import motion_caps, read_job, with_devices
from service.client import ServiceClient, ServiceError
from service.commands.common import (
    EXIT_OK,
    EXIT_ROUTINE,
    add_server_options,
    device_failure,
    fail,
)
from service.registry import DeviceError, DeviceUrlError
from service.routine import CancelledError, JobDirError, redo_view
from tracking import TrackingError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "redo",
        help="gather one view of a job again (the old frame kept), then track every view",
        description="Move to a view's planned pose again, grab, keep the old frame and "
        "track every view again; observations.json rewritten, the result not.",
    )
    p.add_argument(
        "job_dir",
        metavar="JOBDIR",
        help="a job directory of motioncal calibrate (with --server: the service's job id)",
    )
    p.add_argument("--view", type=int, required=True, metavar="K", help="the view, from 1")
    add_server_options(p, "redo a view of a job of a running motioncal service")
    p.set_defaults(func=run)


def _print_event(event: dict[str, Any]) -> None:
    kind = event.get("type")
    if kind == "pose_reached":
        print(f"motioncal: view {event['index'] + 1}: pose reached", file=sys.stderr)
    elif kind == "frame_grabbed":
        print(f"motioncal: grabbed {event['frame']} (old frame kept)", file=sys.stderr)
    elif kind == "progress":
        print(f"motioncal: {event.get('stage')}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "server", None):
        return run_remote(args)
    job_dir = Path(args.job_dir)
    try:
        spec, _, _ = read_job(job_dir)

        def on_devices(arm: Any, camera: Any) -> Any:
            speed, acceleration = motion_caps(spec, arm)
            return redo_view(
                arm, camera, job_dir, args.view, speed=speed, acceleration=acceleration,
                on_event=_print_event,
            )  # fmt: skip

        report = with_devices(spec, on_devices)
    except (JobDirError, TrackingError, DeviceUrlError) as exc:
        return fail(str(exc))
    except DeviceError as exc:
        return device_failure(exc)
    except (MotionError, CancelledError) as exc:
        print(f"motioncal: view {args.view} not gathered again: {exc}", file=sys.stderr)
        return EXIT_ROUTINE
    print(report.summary())
    print(f"written: {job_dir / 'observations.json'}")
    print(f"solve it: motioncal solve {job_dir / 'observations.json'}")
    return EXIT_OK


def run_remote(args: argparse.Namespace) -> int:
    """View ``args.view`` of the service's job ``args.job_dir`` (an id) redone there."""
    job_id, view = args.job_dir, args.view
    try:
        with ServiceClient(args.server, insecure_token=args.insecure_token) as client:
            path = f"/v1/calibrations/{job_id}/views/{view}/redo"
            redo_id = client.request("POST", path).json()["id"]
            print(f"motioncal: job {redo_id} redoes view {view} of job {job_id}", file=sys.stderr)
            try:
                for _, data in client.events(redo_id):
                    _print_event(data)
            except KeyboardInterrupt:
                client.cancel(redo_id)
                raise
            done = client.calibration(redo_id)
    except ServiceError as exc:
        return fail(str(exc))
    if done["state"] != "succeeded":
        print(f"motioncal: job {redo_id} {done['state']}: {done.get('error')}", file=sys.stderr)
        return EXIT_ROUTINE
    where = f"{args.server.rstrip('/')}/v1/calibrations/{job_id}/observations"
    print(f"view {view} gathered again and every view tracked: job {job_id}'s observations")
    print(f"written: {where}")
    return EXIT_OK
