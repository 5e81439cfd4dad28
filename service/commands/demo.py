"""motioncal demo: the main job end to end on the simulated cell, against the truth.

A simulated UR5e with a camera on its flange looks at a textured frustum and
two boxes on a table: the planner designs the views, the routine moves the
arm, renders and saves the frames, tracks them and solves, then the result is
printed beside the simulator's ground truth. The same code path as
``motioncal calibrate --robot sim --camera sim`` (:mod:`service.commands.calibrate`,
:func:`service.calibration.calibrate`);
``--stereo`` uses an OAK-D-like pair instead. Takes a few seconds.
"""

from __future__ import annotations

import argparse

from service.commands.calibrate import add_job_arguments, run_local
from service.commands.routine_args import add_routine_arguments


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="calibrate the simulated cell end to end, against the truth")
    add_routine_arguments(p)
    p.add_argument("--stereo", action="store_true", help="an OAK-D-like stereo pair")
    add_job_arguments(p)
    p.set_defaults(func=run, dry_run=False)


def run(args: argparse.Namespace) -> int:
    print(
        "simulated cell: UR5e, "
        + ("OAK-D-like stereo pair" if args.stereo else "1280x800 camera")
        + " on the flange, a textured frustum and two boxes 0.5 m below\n"
    )
    return run_local(args, "sim", "sim:stereo" if args.stereo else "sim")
