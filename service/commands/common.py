"""Helpers shared by the CLI commands: reading observation files, exit codes."""

from __future__ import annotations

import sys
from pathlib import Path

from solver.documents.observations import ObservationError, Observations, parse_observations_json

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_VERDICT = 3


class BadInputError(Exception):
    """Input a user must fix; printed on stderr without a traceback."""


def read_observations(path: str) -> Observations:
    """Read and validate an observations file; :class:`BadInputError` names the problem."""
    try:
        text = Path(path).read_bytes()
    except OSError as exc:
        raise BadInputError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return parse_observations_json(text)
    except ObservationError as exc:
        raise BadInputError(f"{path}: {exc}") from None


def fail(message: str) -> int:
    print(f"motioncal: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT
