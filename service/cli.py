"""The operator CLI ``motioncal``: one subcommand per module in ``service/commands``.

Each command module exposes ``register(subparsers)``, which adds its parser
and sets ``func`` (``args -> exit status``). Exit status: 0 success, 2 bad
input (message on stderr, no traceback), 3 a verdict other than ``ok``.
"""

from __future__ import annotations

import argparse
import sys

from service.commands import calibrate, config, demo, export, plan, report, serve, sim, solve

COMMANDS = (solve, demo, calibrate, serve, export, config, plan, sim, report)
"""The subcommand modules, in the order ``motioncal --help`` lists them."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motioncal",
        description="Calibrate a robot-mounted camera from known robot motions.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
