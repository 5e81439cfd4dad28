"""The operator CLI ``motioncal``: one subcommand per module in ``service/commands``.

Each command module exposes ``register(subparsers)``, which adds its parser
and sets ``func`` (``args -> exit status``). Exit status
(:mod:`service.commands.common`): 0 success, 2 bad input (message on stderr, no
traceback), 3 a verdict other than ``ok``, 4 a routine that failed or was
cancelled, 5 a device that did not answer, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from importlib import metadata

from service.commands import (
    calibrate,
    config,
    demo,
    drift,
    export,
    import_,
    plan,
    redo,
    report,
    review,
    serve,
    sim,
    solve,
    track,
    verify,
)
from service.commands.common import device_failure
from service.registry import DeviceError

COMMANDS = (
    solve,
    demo,
    calibrate,
    track,
    review,
    redo,
    serve,
    export,
    config,
    plan,
    sim,
    report,
    import_,
    verify,
    drift,
)
"""The subcommand modules, in the order ``motioncal --help`` lists them."""

EXIT_INTERRUPTED = 130
"""Ctrl-C outside a routine (a routine turns it into a cancel): 128 + SIGINT."""


def version() -> str:
    """The installed package's version (``unknown`` when run from a source tree only)."""
    try:
        return metadata.version("motioncal")
    except metadata.PackageNotFoundError:
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motioncal",
        description="Calibrate a robot-mounted camera from known robot motions.",
    )
    parser.add_argument("--version", action="version", version=f"motioncal {version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except DeviceError as exc:  # a device that stopped answering outside a routine
        return device_failure(exc)
    except KeyboardInterrupt:
        print("motioncal: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
