"""Helpers shared by the CLI commands: reading JSON files (through the one pre-parse
guard, :mod:`service.input_guard`, as the HTTP API reads its bodies), exit codes, the
``--server`` options."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from service.input_guard import DocumentRefusedError, load_document
from solver.documents.observations import ObservationError, Observations, parse_observations

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_VERDICT = 3


class BadInputError(Exception):
    """Input a user must fix; printed on stderr without a traceback."""


MAX_FILE_BYTES = 256 * 1024 * 1024
"""Largest JSON file a command reads: far over any observation file (a 12 x 132 one
is 75 KB; 100 views of 5,000 points about 20 MB)."""


def read_json_file(path: str) -> Any:
    """A JSON file, guarded (depth, UTF-8, lone surrogates, huge integers) and parsed;
    :class:`BadInputError` names the file and the field."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise BadInputError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return load_document(data, MAX_FILE_BYTES)
    except DocumentRefusedError as exc:
        raise BadInputError(f"{path}: {exc.field}: {exc.reason}") from None


def read_observations(path: str) -> Observations:
    """Read and validate an observations file; :class:`BadInputError` names the problem."""
    doc = read_json_file(path)
    try:
        return parse_observations(doc)
    except ObservationError as exc:
        raise BadInputError(f"{path}: {exc}") from None


def add_server_options(parser: argparse.ArgumentParser, help: str) -> None:
    """``--server URL`` (``help`` says what is done there) and ``--insecure-token``."""
    parser.add_argument("--server", metavar="URL", help=help)
    parser.add_argument(
        "--insecure-token",
        action="store_true",
        help="send the token over plain http to a host other than this one (readable on "
        "the network: prefer https or a tunnel)",
    )


def fail(message: str) -> int:
    print(f"motioncal: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT
