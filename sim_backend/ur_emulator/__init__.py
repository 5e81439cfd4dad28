"""A loopback emulator of a Universal Robots e-series controller, for the real
``ur_rtde`` client (``rtde_control``, ``rtde_receive``, ``dashboard_client``).

It serves, on one loopback address, RTDE (30004), the dashboard server
(29999) and the script ports (30001-30003); when ``ur_rtde`` uploads its
control script the emulator plays that script's part (register handshake,
moveL/moveJ, IK, stops) over a UR kinematic model moving in real time
(:mod:`~sim_backend.ur_emulator.controller`), and it takes fault injections
(protective stop, emergency stop, dropped connection, frozen stream) on its
own control port (:mod:`~sim_backend.ur_emulator.servers`).

Run one in the foreground with ``motioncal sim ur --host 127.0.0.2`` (or
``python -m sim_backend.ur_emulator``), or from a test with
:class:`EmulatorProcess` (its own process: ``ur_rtde``'s constructors hold
the GIL while they wait for the controller).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys

from sim_backend.ur_emulator.process import (
    EXIT_PORT_IN_USE,
    EmulatorError,
    EmulatorProcess,
    control_request,
    pick_loopback_host,
)
from sim_backend.ur_emulator.protocol import CONTROL_PORT
from sim_backend.ur_emulator.servers import FAULT_KINDS, Emulator

__all__ = [
    "CONTROL_PORT",
    "FAULT_KINDS",
    "Emulator",
    "EmulatorError",
    "EmulatorProcess",
    "add_arguments",
    "control_request",
    "main",
    "pick_loopback_host",
    "serve",
]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.2", help="loopback address to serve on")
    parser.add_argument(
        "--model", default="ur5e", choices=["ur3e", "ur5e", "ur10e", "ur16e"], help="robot model"
    )
    parser.add_argument(
        "--unlock-hold",
        type=float,
        default=5.0,
        help="seconds a protective stop lasts before the dashboard can unlock it",
    )
    parser.add_argument("--verbose", action="store_true", help="log every controller event")
    parser.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)


def serve(
    host: str,
    model: str = "ur5e",
    unlock_hold_s: float = 5.0,
    verbose: bool = False,
    parent_pid: int | None = None,
) -> int:
    """Serve until SIGINT/SIGTERM, a ``shutdown`` on the control port, or (with
    ``parent_pid``) the end of that process; returns the exit status."""
    logging.basicConfig(level=logging.DEBUG if verbose else logging.INFO, format="%(message)s")
    if not host.startswith("127."):
        print(f"ur emulator: {host} is not a loopback address", file=sys.stderr)
        return 2
    emulator = Emulator(host, model, unlock_hold_s=unlock_hold_s)
    try:
        emulator.start()
    except OSError as exc:
        print(f"ur emulator: cannot serve on {host}: {exc}", file=sys.stderr)
        return EXIT_PORT_IN_USE
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: emulator.shutdown())
    print(
        f"UR emulator ({model}) on {host}: RTDE 30004, dashboard 29999, "
        f"script 30001-30003, emulator control {CONTROL_PORT}",
        flush=True,
    )
    while not emulator.wait(0.2):
        if parent_pid is not None and os.getppid() != parent_pid:
            emulator.shutdown()  # the process that started us is gone
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_backend.ur_emulator")
    add_arguments(parser)
    args = parser.parse_args(argv)
    return serve(args.host, args.model, args.unlock_hold, args.verbose, args.parent_pid)
