"""``motioncal calibrate --server URL``: the calibration routine as a job of a running service.

``--robot`` and ``--camera`` name devices the service has configured;
``--resume ID`` goes on with the service's stopped job ``ID`` (a new job, from its
first view not gathered). The job's events are followed on stderr as ``motioncal
calibrate`` shows its own (``--progress``: a bar on a terminal, plain lines in a log
or a pipe; :func:`service.client.remote_calibrate`; Ctrl-C cancels the job, which
stops the arm), the result is printed as ``motioncal calibrate`` prints it
(:func:`service.summary.summarise`).
"""

from __future__ import annotations

import sys
from typing import Any

from service.client import ServiceError, remote_calibrate
from service.commands.common import EXIT_OK, EXIT_VERDICT, BadInputError, fail
from service.commands.factory_args import remote_factory_option
from service.commands.progress import progress_bar, progress_sink
from service.commands.routine_args import plan_fields
from service.summary import summarise


def calibrate_remote(args: Any) -> int:
    """``motioncal calibrate --server URL``: ``--robot`` and ``--camera`` name devices the
    service has configured; progress on stderr, the result on stdout; the exit status
    of ``motioncal calibrate`` (0 ok, 2 refused, 3 a verdict, 4 failed or cancelled)."""
    body = {
        "robot": args.robot,
        "camera": args.camera,
        "method": args.method,
        "dry_run": args.dry_run,
        "plan": plan_fields(args),
    }
    body.update({k: v for k in ("speed", "acceleration") if (v := getattr(args, k)) is not None})
    if getattr(args, "factory", None):
        try:
            body["factory"] = remote_factory_option(args)
        except BadInputError as exc:
            return fail(str(exc))
        if isinstance(body["factory"], str):
            return fail("--factory with --server takes a depthai JSON file, not a device")
        body["factory_prior"] = args.factory_prior

    shown = progress_sink(args.progress)

    def progress(event: str, data: dict[str, Any]) -> None:
        if event != "end":
            shown({"type": event, **data})

    resume_of = getattr(args, "resume", None)
    try:
        job = remote_calibrate(
            args.server, None if resume_of else body, progress, args.insecure_token, resume_of
        )
    except ServiceError as exc:
        return fail(str(exc))
    if shown is progress_bar:
        print(file=sys.stderr)  # the redrawn line ends
    if resume_of:
        print(f"resumed  job {resume_of} as a new job")
    print(f"job      {job['id']} on {args.server}: {job['state']}")
    if job["state"] == "dry_run":
        return EXIT_OK
    if job["state"] != "succeeded" or job.get("result") is None:
        print(f"routine {job['state']}: {job.get('error')}")
        plan_verdict = (job.get("plan") or {}).get("verdict", "ok")
        return EXIT_VERDICT if plan_verdict != "ok" else 4
    print(summarise(job["result"]))
    return EXIT_OK if job["result"]["verdict"] == "ok" else EXIT_VERDICT
