"""motioncal sim: run a device emulator in the foreground.

motioncal sim ur --host 127.0.0.2 [--model ur5e] serves a UR e-series
controller emulator (sim_backend.ur_emulator) on a loopback address: RTDE
30004, dashboard 29999, script ports 30001-30003, and the emulator's own
control port 30099 (fault injection). Point a real ur_rtde script, or
motioncal calibrate --robot ur://127.0.0.2, at it; Ctrl-C stops it.
Each device emulator is a sub-subcommand (ur; others may be added).
"""

from __future__ import annotations

import argparse

from sim_backend import ur_emulator


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run a device emulator in the foreground")
    devices = p.add_subparsers(dest="device", required=True, metavar="DEVICE")
    ur = devices.add_parser(
        "ur",
        help="a UR e-series controller for the real ur_rtde client (RTDE, dashboard, script)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ur_emulator.add_arguments(ur)
    say_defaults(ur)
    ur.set_defaults(func=run_ur)


def say_defaults(parser: argparse.ArgumentParser) -> None:
    """Append its default to the help of every option whose help does not say it."""
    for action in parser._actions:
        shown = action.help not in (None, argparse.SUPPRESS)
        default = action.default
        if (
            shown
            and default not in (None, False, argparse.SUPPRESS)
            and "default" not in action.help
        ):
            action.help = f"{action.help} (default {default})"


def run_ur(args: argparse.Namespace) -> int:
    return ur_emulator.serve(args.host, args.model, args.unlock_hold, args.verbose)
