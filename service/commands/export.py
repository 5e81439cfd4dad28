"""motioncal export RESULT_OR_JOB --format FMT: write a result in another tool's format.

RESULT_OR_JOB is a motioncal.result/1 file (a job directory's result.json, or
any other), a job directory, or the id of a job: in the local data directory,
or on a running service with --server URL. Formats are those of
:mod:`service.exports`. The image size the camera formats need is the
result's own; --image-size WxH or --observations give it for a result that
lacks it. The devices' record (camera name, OAK socket, the TCP offset in
force) is read from the job's observations (observations.json beside a result
file).

An OAK's own calibration (:mod:`service.oak_calibration`, local only):
``--factory FILE|oak://[MXID]`` reads a depthai JSON file or the device's factory
calibration, prints our values against it (difference and significance) on
standard error, and is the base a ``depthai`` export is written over (its identity
and factory data kept). ``--flash oak://[MXID]`` writes the result to the device's
user area: the device's calibration is saved first (to the job's directory, or
beside the result file), and nothing is written unless the checks pass.
"""

from __future__ import annotations

import argparse
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from service.client import ServiceClient, ServiceError
from service.commands.common import (
    EXIT_OK,
    BadInputError,
    add_server_options,
    device_failure,
    fail,
    parse_image_size,
    read_json_file,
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
from service.registry import DeviceError, device_errors
from service.store import SqliteStore, StoreError
from solver.documents.observations import ObservationError, Observations, parse_observations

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
    add_server_options(p, "take the job from a running service (default: local)")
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
    p.add_argument(
        "--factory",
        metavar="FILE|oak://[MXID]",
        help="the OAK's own calibration: compare with it, and export depthai over it "
        "(with --server: a file, or 'device' for the job's OAK on the server)",
    )
    p.add_argument(
        "--lens-position", type=int, help="depthai: the mono camera's lens position (default: none)"
    )
    p.add_argument(
        "--flash",
        metavar="oak://[MXID]",
        help="write the result to the OAK's user area (default: nothing is written; with "
        "--server: 'device', the job's OAK on the server)",
    )
    p.set_defaults(func=run)


def _image_size(args: argparse.Namespace) -> tuple[int, int] | None:
    if args.image_size:
        return parse_image_size(args.image_size, "--image-size")
    if args.observations:
        return read_observations(args.observations).image_size
    return None


def _read_json(path: Path, what: str) -> dict[str, Any]:
    doc = read_json_file(str(path))
    if not isinstance(doc, dict):
        raise BadInputError(f"{path}: not {what}")
    return doc


@dataclass
class Source:
    """What an export starts from: the result, the job's observations document (when
    known), a file stem and the directory the job's files go to."""

    result: dict[str, Any]
    observations: dict[str, Any] | None
    stem: str
    job_dir: Path
    devices: dict[str, Any] = field(default_factory=dict)

    def parsed_observations(self) -> Observations | None:
        try:
            return None if self.observations is None else parse_observations(self.observations)
        except ObservationError as exc:
            raise BadInputError(f"{self.stem}: its observations: {exc}") from None


def _job_files(path: Path, stem: str) -> Source:
    """A result file and the observations of its job directory, if it is in one."""
    result = _read_json(path, "a result")
    beside = path.parent / "observations.json"
    obs = _read_json(beside, "observations") if beside.is_file() else None
    return Source(result, obs, stem, path.resolve().parent)


def _local(args: argparse.Namespace) -> Source:
    """The result and the job's observations (if known) of a result file, a job
    directory or a local job."""
    path = Path(args.source)
    if path.is_dir():
        if not (path / "result.json").is_file():
            raise BadInputError(f"{path}: a job directory without result.json (not solved)")
        return _job_files(path / "result.json", path.name)
    if path.is_file():
        return _job_files(path, path.stem)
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
    return Source(result, obs, f"motioncal_{args.source[:8]}", settings.jobs_dir / args.source)


def _export_image_size(args: argparse.Namespace, source: Source) -> tuple[int, int] | None:
    """``--image-size`` / ``--observations``, else the result's own, else the job's."""
    size = _image_size(args) or _result_image_size(source.result, args.camera)
    if size is None and source.observations is not None:
        size = tuple(source.observations["image_size"])  # type: ignore[assignment]
    if size is None and args.format in SIZED_FORMATS:
        pinhole_camera(source.result, args.camera)  # a result without a camera says that first
        raise BadInputError(
            f"--format {args.format} needs the image size, which this result does not hold: "
            "give --image-size WxH or --observations OBS.json"
        )
    return size


def _devices(args: argparse.Namespace, source: Source) -> dict[str, Any]:
    """The job's devices' record (``meta["devices"]``), ``--camera-name`` applied."""
    meta = (source.observations or {}).get("meta")
    devices = dict((meta if isinstance(meta, dict) else {}).get("devices") or {})
    if args.camera_name:
        devices["camera"] = {**(devices.get("camera") or {}), "name": args.camera_name}
    return devices


def _local_export(args: argparse.Namespace, options: dict[str, Any]) -> str:
    source = _local(args)
    if source.observations is None and args.observations:
        source.observations = _read_json(Path(args.observations), "observations")
    size = _export_image_size(args, source)
    base = _factory(args, source, size)
    content = export(
        args.format,
        source.result,
        size,
        socket=args.socket,
        stem=source.stem,
        devices=_devices(args, source),
        base=base,
        lens_position=args.lens_position,
        **options,
    ).content
    if args.flash:
        _flash(args, source)
    return content


def _result_image_size(result: dict[str, Any], camera: str) -> tuple[int, int] | None:
    intrinsics = result.get("intrinsics") if isinstance(result, dict) else None
    if not isinstance(intrinsics, dict):
        return None
    cam = intrinsics.get(camera) if isinstance(intrinsics.get(camera), dict) else intrinsics
    size = cam.get("image_size") if isinstance(cam, dict) else None
    if isinstance(size, list) and len(size) == 2 and all(isinstance(v, int) for v in size):
        return int(size[0]), int(size[1])
    return None


def _factory(
    args: argparse.Namespace, source: Source, size: tuple[int, int] | None
) -> dict[str, Any] | None:
    """The OAK calibration of ``--factory`` as a depthai document, its comparison with
    the result printed on standard error; None without ``--factory``."""
    if not args.factory:
        return None
    from drivers.oak import OakError, calibration_document  # depthai only when asked
    from service.oak_calibration import (
        OakCalibrationError,
        comparison_text,
        factory_comparison,
        read_factory,
    )

    try:
        if args.factory.startswith("oak://"):
            with device_errors("camera", args.factory):
                handler = read_factory(args.factory)
        else:
            handler = read_factory(args.factory)
        if size is not None:
            rows = factory_comparison(source.result, handler, size, args.socket or "CAM_A")
            sys.stderr.write(comparison_text(rows))
    except (OakCalibrationError, OakError) as exc:
        raise BadInputError(f"--factory {args.factory}: {exc}") from None
    return calibration_document(handler)


def flash_text(out: dict[str, Any]) -> str:
    """What the write to the OAK did (service.oak_calibration.write_to_oak), in one line."""
    m = out["measured"]
    return (
        f"written to the OAK's user area (epipolar RMS {m['epipolar_rms_px']:.3f} px, baseline "
        f"{m['baseline_mm']:.2f} mm, factory {m['factory_baseline_mm']:.2f} mm); the previous "
        f"calibration is saved in {out['before']}"
    )


def _flash(args: argparse.Namespace, source: Source) -> None:
    """Write the result to the OAK of ``--flash`` (service.oak_calibration.write_to_oak)."""
    from drivers.oak import OakError
    from service.oak_calibration import (
        OakCalibrationError,
        flash_device,
        open_calibration_device,
    )

    observations = source.parsed_observations()
    if observations is None:
        raise BadInputError("--flash checks the calibration on the job's stereo matches: "
                            "give --observations, a job id or a job directory")  # fmt: skip
    try:
        with device_errors("camera", args.flash):
            device = open_calibration_device(args.flash)
        out = flash_device(device, source.result, observations, source.job_dir)
    except (OakCalibrationError, OakError, ValueError) as exc:
        raise BadInputError(f"--flash {args.flash}: {exc}") from None
    sys.stderr.write(flash_text(out) + "\n")


def _remote_export(args: argparse.Namespace, options: dict[str, Any]) -> str:
    """The export from a running service; ``--factory FILE`` sent as the base (``device``:
    the job's OAK on the server), ``--flash device`` written by the server."""
    remote = {**options, **({"socket": args.socket} if args.socket else {})}
    factory = None
    if args.factory:
        if args.format != "depthai":
            raise BadInputError("--factory with --server: the base of a --format depthai export")
        factory = (
            args.factory
            if args.factory == "device"
            else _read_json(Path(args.factory), "a depthai calibration")
        )
        remote = {k: v for k, v in remote.items() if k == "socket"}
    with ServiceClient(args.server, insecure_token=args.insecure_token) as client:
        content, _ = client.export(args.source, args.format, factory, **remote)
        if args.flash:
            sys.stderr.write(flash_text(client.flash(args.source)) + "\n")
    return content


def run(args: argparse.Namespace) -> int:
    options = {"camera": args.camera, "parent": args.parent, "child": args.child}
    if args.server and args.flash and args.flash != "device":
        return fail("--flash with --server writes the job's own OAK on the server: --flash device")
    if args.flash and args.format != "depthai":
        return fail("--flash writes a depthai calibration: use --format depthai")
    try:
        export_of = _remote_export if args.server else _local_export
        content = export_of(args, options)
    except DeviceError as exc:
        return device_failure(exc)
    except (BadInputError, ExportError, ServiceError) as exc:
        return fail(str(exc))
    if args.out:
        Path(args.out).write_text(content, encoding="utf-8")
    else:
        sys.stdout.write(content)
    return EXIT_OK
