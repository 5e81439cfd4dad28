"""``motioncal solve OBS.json``: run a solver method on an observations file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from service.client import ServiceError, remote_solve
from service.commands.common import EXIT_OK, EXIT_VERDICT, BadInputError, fail, read_observations
from service.summary import summarise
from solver.methods import METHODS, pick_auto_method, solve


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solve", help="solve an observations file (motioncal.observations/1)")
    p.add_argument("observations", help="path to a motioncal.observations/1 JSON file")
    p.add_argument(
        "--method",
        default="auto",
        choices=[*sorted(METHODS), "auto"],
        help="the solver's method (default auto: the rig's closed form, then refine)",
    )
    p.add_argument(
        "--eq10",
        default="substituted",
        choices=["substituted", "paper"],
        help="affine method: eq. (10) with eq. (9) substituted (default) or as printed",
    )
    p.add_argument(
        "--formula",
        default="auto",
        choices=["auto", "eq22", "eq25"],
        help="stereo method: seed 001's eq. (22) (general motions), eq. (25) (needs the "
        "aspect_ratio prior), or auto (from the motions; the default)",
    )
    p.add_argument(
        "--fundamental",
        metavar="F.json",
        help="stereo method: a known fundamental matrix (JSON 3x3, x_right^T F x_left = 0)",
    )
    p.add_argument("--json", action="store_true", help="print the motioncal.result/1 JSON")
    p.add_argument("--server", metavar="URL", help="solve on a running motioncal service")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        obs = read_observations(args.observations)
    except BadInputError as exc:
        return fail(str(exc))
    options: dict[str, Any] = {}
    method = args.method
    if method == "affine" or (method == "auto" and obs.rig == "mono"):
        options["eq10"] = args.eq10
    resolved = pick_auto_method(obs) if method == "auto" else method
    if resolved == "stereo" or (resolved == "refine" and obs.rig == "stereo"):
        # seed 001's closed form: alone, or as the start of the refinement
        options["formula"] = args.formula
        if args.fundamental:
            try:
                options["F"] = json.loads(Path(args.fundamental).read_text())
            except (OSError, ValueError) as exc:
                return fail(f"{args.fundamental}: cannot read a 3x3 JSON matrix: {exc}")
    try:
        if args.server:
            result = remote_solve(args.server, obs, method, args.eq10)
        else:
            result = solve(obs, method, **options)
    except (KeyError, ValueError, ServiceError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(summarise(result))
    return EXIT_OK if result["verdict"] == "ok" else EXIT_VERDICT
