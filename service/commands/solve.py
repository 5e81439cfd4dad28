"""``motioncal solve OBS.json``: run a solver method on an observations file."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from service.client import ServiceError, remote_solve
from service.commands.common import (
    EXIT_OK,
    EXIT_VERDICT,
    BadInputError,
    add_server_options,
    fail,
    read_json_file,
    read_observations,
)
from service.commands.factory_args import (
    add_factory_options,
    factory_options,
    remote_factory_option,
)
from service.commands.progress import progress_bar, progress_sink
from service.review import ExclusionError, exclude, parse_ids, parse_numbers
from service.solve_progress import solve_reporting
from service.summary import summarise
from solver.methods import METHODS, resolve_method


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
    add_factory_options(p)
    p.add_argument("--json", action="store_true", help="print the motioncal.result/1 JSON")
    p.add_argument(
        "--exclude-views",
        metavar="K,K",
        help="leave these views out (numbered from 1, as motioncal review shows them; "
        "default none)",
    )
    p.add_argument(
        "--exclude-tracks",
        metavar="ID,ID",
        help="leave these tracks out (their ids in the observations; default none)",
    )
    p.add_argument(
        "--progress",
        choices=["auto", "bar", "lines"],
        default="auto",
        help="the refinement's stage and iteration on stderr: a line redrawn on a terminal, "
        "or one plain line per report (default auto: redrawn when stdout and stderr are "
        "terminals)",
    )
    add_server_options(p, "solve on a running motioncal service")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        obs = read_observations(args.observations)
        views = parse_numbers(args.exclude_views, "--exclude-views")
        obs = exclude(obs, views, parse_ids(args.exclude_tracks))
    except (BadInputError, ExclusionError) as exc:
        return fail(str(exc))
    try:
        name = resolve_method(obs, args.method)  # `auto` resolved once, as on the HTTP path
    except KeyError as exc:
        return fail(str(exc))
    given: dict[str, Any] = {"eq10": args.eq10, "formula": args.formula}
    if args.fundamental:
        try:
            given["F"] = read_json_file(args.fundamental)
        except BadInputError as exc:
            return fail(f"cannot read a 3x3 JSON matrix: {exc}")
    try:
        factory = {} if args.server else factory_options(args, obs, name)
        remote_factory = remote_factory_option(args) if args.server else None
    except BadInputError as exc:
        return fail(str(exc))
    try:
        if args.server:
            result = remote_solve(
                args.server, obs, args.method, args.eq10, args.formula, given.get("F"),
                insecure_token=args.insecure_token, factory=remote_factory,
                factory_prior=args.factory_prior,
            )  # fmt: skip
        else:
            shown = progress_sink(args.progress)
            result = solve_reporting(obs, name, shown, factory, **given)
            if shown is progress_bar:
                print(file=sys.stderr)  # the redrawn line ends
    except (KeyError, ValueError, ServiceError) as exc:
        return fail(str(exc))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(summarise(result, obs))
    return EXIT_OK if result["verdict"] == "ok" else EXIT_VERDICT
