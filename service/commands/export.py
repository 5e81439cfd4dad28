"""``motioncal export RESULT_OR_JOB --format FMT``: write a result in another tool's format.

``RESULT_OR_JOB`` is a ``motioncal.result/1`` file, or the id of a job: in the
local data directory, or on a running service with ``--server URL``. Formats
are those of :mod:`service.exports`; the image size the camera formats need
comes from the job's observations, or ``--observations`` / ``--image-size``
for a result file.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

from service.client import ServiceClient, ServiceError
from service.commands.common import (
    EXIT_OK,
    BadInputError,
    add_server_options,
    fail,
    read_json_file,
    read_observations,
)
from service.config import ConfigError, load_settings
from service.exports import DEPTHAI_SOCKETS, FORMATS, ExportError, export
from service.store import SqliteStore, StoreError

JOB_ID = re.compile(r"^[0-9a-f]{32}$")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("export", help="export a result (file or job) to another tool's format")
    p.add_argument("source", metavar="RESULT_OR_JOB", help="a result JSON file or a job id")
    p.add_argument("--format", required=True, choices=FORMATS)
    p.add_argument("--out", help="write here instead of standard output")
    add_server_options(p, "take the job from a running service")
    p.add_argument("--data-dir", help="the local service data directory (for a job id)")
    p.add_argument("--observations", help="observations file (image size) for a result file")
    p.add_argument("--image-size", metavar="WxH", help="image size for a result file")
    p.add_argument("--camera", default="left", choices=["left", "right"])
    p.add_argument("--parent", default="tcp", help="urdf/xacro: the parent (TCP) link")
    p.add_argument("--child", default="camera_optical_frame", help="urdf/xacro: the camera link")
    p.add_argument("--socket", default="CAM_A", choices=DEPTHAI_SOCKETS, help="depthai socket")
    p.set_defaults(func=run)


def _image_size(args: argparse.Namespace) -> tuple[int, int] | None:
    if args.image_size:
        m = re.fullmatch(r"(\d+)[xX](\d+)", args.image_size)
        if not m or int(m[1]) <= 0 or int(m[2]) <= 0:
            raise BadInputError(f"--image-size: expected WIDTHxHEIGHT, got {args.image_size!r}")
        return int(m[1]), int(m[2])
    if args.observations:
        return read_observations(args.observations).image_size
    return None


def _local(args: argparse.Namespace) -> tuple[dict[str, Any], tuple[int, int] | None, str]:
    """The result, image size and file stem of a result file or a local job."""
    path = Path(args.source)
    if path.is_file():
        result = read_json_file(str(path))
        return result, _image_size(args), path.stem
    if not JOB_ID.match(args.source):
        raise BadInputError(f"{args.source}: no such file, and not a job id")
    try:
        settings = load_settings(data_dir=args.data_dir)
    except ConfigError as exc:
        raise BadInputError(str(exc)) from None
    if not settings.db_path.exists():
        raise BadInputError(f"no job store at {settings.db_path} (use --server or --data-dir)")
    try:
        store = SqliteStore(settings.db_path)
    except StoreError as exc:
        raise BadInputError(str(exc)) from None
    try:
        result, obs = store.get_result(args.source), store.get_observations(args.source)
    finally:
        store.close()
    if result is None:
        raise BadInputError(f"job {args.source} has no result in {settings.db_path}")
    size = _image_size(args) or (tuple(obs["image_size"]) if obs else None)
    return result, size, f"motioncal_{args.source[:8]}"


def run(args: argparse.Namespace) -> int:
    options = {"camera": args.camera, "parent": args.parent, "child": args.child}
    try:
        if args.server:
            with ServiceClient(args.server, insecure_token=args.insecure_token) as client:
                content, _ = client.export(args.source, args.format, socket=args.socket, **options)
        else:
            result, size, stem = _local(args)
            content = export(
                args.format, result, size, socket=args.socket, stem=stem, **options
            ).content
    except (BadInputError, ExportError, ServiceError) as exc:
        return fail(str(exc))
    if args.out:
        Path(args.out).write_text(content, encoding="utf-8")
    else:
        sys.stdout.write(content)
    return EXIT_OK
