"""``motioncal report RESULT.json --out DIR``: a calibration result as an HTML page with plots."""

from __future__ import annotations

import argparse

from service.commands.common import EXIT_OK, BadInputError, fail, read_json_file
from service.report import ReportError, build_report


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="write an HTML report (with PNG plots) of a result file")
    p.add_argument("result", help="a motioncal.result/1 JSON file (motioncal solve --json)")
    p.add_argument("--out", required=True, help="directory to write index.html and the plots to")
    p.add_argument("--title", help="the page's title")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        result = read_json_file(args.result)
    except BadInputError as exc:
        return fail(str(exc))
    try:
        report = build_report(result, args.out, args.title)
    except ReportError as exc:
        return fail(f"{args.result}: {exc}")
    except OSError as exc:
        return fail(f"{args.out}: cannot write: {exc.strerror}")
    print(report.html)
    for name, why in report.skipped.items():
        print(f"  (no {name} plot: {why})")
    return EXIT_OK
