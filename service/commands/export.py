"""motioncal export RESULT_OR_JOB --format FMT: write a result in another tool's format.

RESULT_OR_JOB is a motioncal.result/1 file (a job directory's result.json, or
any other), a job directory, or the id of a job: in the local data directory,
or on a running service with --server URL. Formats are those of
:mod:`service.exports`. The image size the camera formats need is the
result's own; --image-size WxH or --observations give it for a result that
lacks it. The devices' record (camera name, OAK socket, the TCP offset in
force) is read from the job's observations (observations.json beside a result
file).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any

from service.client import ServiceClient, ServiceError
from service.commands.common import (
    EXIT_OK,
    BadInputError,
    fail,
    parse_image_size,
    read_observations,
)
from service.config import ConfigError, load_settings
from service.exports import (
    CAMERAS,
    DEFAULT_PARENT,
    DEPTHAI_SOCKETS,
    FORMATS,
    ExportError,
    export,
    pinhole_camera,
)
from service.store import SqliteStore, StoreError

JOB_ID = re.compile(r"^[0-9a-f]{32}$")
SIZED_FORMATS = ("opencv", "camera_info", "depthai")
"""The formats that need the image size."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export",
        help="export a result (file, job directory or job id) to another tool's format",
        description="Write a calibration result in another tool's format.",
    )
    p.add_argument(
        "source",
        metavar="RESULT_OR_JOB",
        help="a result JSON file, a job directory, or a job id",
    )
    p.add_argument("--format", required=True, choices=FORMATS, help="the output format")
    p.add_argument("--out", help="write here (default: standard output)")
    p.add_argument(
        "--server", metavar="URL", help="take the job from a running service (default: local)"
    )
    p.add_argument(
        "--data-dir",
        help="the local data directory, for a job id (default: the configuration's)",
    )
    p.add_argument(
        "--observations",
        help="an observations file giving the image size (default: the result's own)",
    )
    p.add_argument(
        "--image-size", metavar="WxH", help="the image size in px (default: the result's own)"
    )
    stereo_camera = "the camera of a stereo result (default left)"
    p.add_argument("--camera", default="left", choices=CAMERAS, help=stereo_camera)
    p.add_argument(
        "--parent",
        default=DEFAULT_PARENT,
        help=f"urdf/xacro: the parent (TCP) link (default {DEFAULT_PARENT})",
    )
    p.add_argument(
        "--child",
        default="camera_optical_frame",
        help="urdf/xacro: the camera link (default camera_optical_frame)",
    )
    p.add_argument(
        "--socket",
        choices=DEPTHAI_SOCKETS,
        help="depthai: the socket of a mono camera (default: the job's camera's, else CAM_A)",
    )
    p.add_argument(
        "--camera-name",
        help="camera_info: camera_name (default: the job's camera device, else camera)",
    )
    p.set_defaults(func=run)


def _image_size(args: argparse.Namespace) -> tuple[int, int] | None:
    if args.image_size:
        return parse_image_size(args.image_size, "--image-size")
    if args.observations:
        return read_observations(args.observations).image_size
    return None


def _read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise BadInputError(f"{path}: cannot read {what}: {exc}") from None
    if not isinstance(doc, dict):
        raise BadInputError(f"{path}: not {what}")
    return doc


def _job_files(path: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """A result file and the observations of its job directory, if it is in one."""
    result = _read_json(path, "a result")
    beside = path.parent / "observations.json"
    obs = _read_json(beside, "observations") if beside.is_file() else None
    return result, obs


Source = tuple[dict[str, Any], dict[str, Any] | None, str]


def _local(args: argparse.Namespace) -> Source:
    """The result, the job's observations (if known) and the file stem of a result file,
    a job directory or a local job."""
    path = Path(args.source)
    if path.is_dir():
        if not (path / "result.json").is_file():
            raise BadInputError(f"{path}: a job directory without result.json (not solved)")
        return (*_job_files(path / "result.json"), path.name)
    if path.is_file():
        return (*_job_files(path), path.stem)
    if not JOB_ID.match(args.source):
        raise BadInputError(f"{args.source}: no such file, and not a job id or a job directory")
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
    return result, obs, f"motioncal_{args.source[:8]}"


def _local_export(args: argparse.Namespace, options: dict[str, Any]) -> str:
    result, obs, stem = _local(args)
    size = _image_size(args) or _result_image_size(result, args.camera)
    if size is None and obs is not None:
        size = tuple(obs["image_size"])  # type: ignore[assignment]
    if size is None and args.format in SIZED_FORMATS:
        pinhole_camera(result, args.camera)  # a result without a camera says that first
        raise BadInputError(
            f"--format {args.format} needs the image size, which this result does not hold: "
            "give --image-size WxH or --observations OBS.json"
        )
    meta = (obs or {}).get("meta") if isinstance(obs, dict) else None
    devices = dict((meta or {}).get("devices") or {})
    if args.camera_name:
        devices["camera"] = {**(devices.get("camera") or {}), "name": args.camera_name}
    return export(
        args.format, result, size, socket=args.socket, stem=stem, devices=devices, **options
    ).content


def _result_image_size(result: dict[str, Any], camera: str) -> tuple[int, int] | None:
    intrinsics = result.get("intrinsics") if isinstance(result, dict) else None
    if not isinstance(intrinsics, dict):
        return None
    cam = intrinsics.get(camera) if isinstance(intrinsics.get(camera), dict) else intrinsics
    size = cam.get("image_size") if isinstance(cam, dict) else None
    if isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) for v in size):
        return int(size[0]), int(size[1])
    return None


def run(args: argparse.Namespace) -> int:
    options = {"camera": args.camera, "parent": args.parent, "child": args.child}
    try:
        if args.server:
            remote = {**options, **({"socket": args.socket} if args.socket else {})}
            with ServiceClient(args.server) as client:
                content, _ = client.export(args.source, args.format, **remote)
        else:
            content = _local_export(args, options)
    except (BadInputError, ExportError, ServiceError) as exc:
        return fail(str(exc))
    if args.out:
        Path(args.out).write_text(content, encoding="utf-8")
    else:
        sys.stdout.write(content)
    return EXIT_OK
