"""The operator CLI ``motioncal``: one subcommand per module in ``service/commands``.

Each command module exposes ``register(subparsers)``, which adds its parser
and sets ``func`` (``args -> exit status``). Exit status: 0 success, 2 bad
input (message on stderr, no traceback), 3 a verdict other than ``ok``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

COMMAND_MODULES = [
    "service.commands.solve",
    "service.commands.demo",
    "service.commands.calibrate",
    "service.commands.serve",
    "service.commands.export",
    "service.commands.config",
    "service.commands.plan",
    "service.commands.sim",
    "service.commands.report",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="motioncal",
        description="Calibrate a robot-mounted camera from known robot motions.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
