"""Helpers shared by the CLI commands: reading JSON files (through the one pre-parse
guard, :mod:`service.input_guard`, as the HTTP API reads its bodies), exit codes, the
``--server`` options, the image size and the unit hints.

Exit status of every command: 0 success, 2 bad input (the message names the
flag or the field), 3 a verdict other than ``ok``, 4 a routine that failed or was
cancelled, 5 a device that did not answer (the message names it and what to
check). No traceback reaches the operator.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from pathlib import Path
from typing import Any

from service.input_guard import DocumentRefusedError, load_document
from solver.documents.observations import ObservationError, Observations, parse_observations
from solver.documents.reasons import UNIT_HINT_POSITION_M

EXIT_OK = 0
EXIT_BAD_INPUT = 2
EXIT_VERDICT = 3
EXIT_ROUTINE = 4
EXIT_DEVICE = 5

POSE_UNITS = "x, y, z in m, rx, ry, rz a rotation vector in rad"
"""How every surface of the CLI states the units of a UR pose."""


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


IMAGE_SIZE = re.compile(r"(\d+)x(\d+)")
IMAGE_SIZE_SYNTAX = "WxH"
"""The one ``--image-size`` syntax of every command: width x height in px, 1280x800."""


def parse_image_size(text: str, option: str = "--image-size") -> tuple[int, int]:
    """``WxH`` (px) as ``(width, height)``; :class:`BadInputError` names the option."""
    m = IMAGE_SIZE.fullmatch(text.strip().lower())
    if not m or int(m[1]) <= 0 or int(m[2]) <= 0:
        raise BadInputError(
            f"{option}: expected {IMAGE_SIZE_SYNTAX} in px (e.g. 1280x800), got {text!r}"
        )
    return int(m[1]), int(m[2])


DEG_HINT_RAD = 2 * math.pi
"""A rotation vector longer than a full turn is no angle in radians: the pose's
rotation was given in degrees. (A refusal, so a full turn rather than the pi of a
result's hint, :data:`solver.documents.reasons.UNIT_HINT_ROTATION_RAD`: a pose typed
the long way round is still a pose.)"""


def unit_hint(pose: list[float] | tuple[float, ...]) -> str | None:
    """What looks like the common unit mistake in a UR pose (mm for m, deg for rad)."""
    xyz, rvec = [abs(float(v)) for v in pose[:3]], [float(v) for v in pose[3:6]]
    hints = []
    if max(xyz) > UNIT_HINT_POSITION_M:
        hints.append(
            f"a position {max(xyz):g} m from the base is beyond any UR's reach: x, y, z are "
            "in metres (was it millimetres?)"
        )
    if len(rvec) == 3 and math.hypot(*rvec) > DEG_HINT_RAD:
        hints.append(
            f"a rotation of {math.hypot(*rvec):g} rad is more than a turn: rx, ry, rz are a "
            "rotation vector in radians (was it degrees?)"
        )
    return "; ".join(hints) or None


def fail(message: str) -> int:
    print(f"motioncal: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def device_failure(error: Exception) -> int:
    """A device that did not answer: one line on stderr, exit status :data:`EXIT_DEVICE`."""
    print(f"motioncal: {error}", file=sys.stderr)
    return EXIT_DEVICE
