"""``motioncal export RESULT_OR_JOB --format FMT``: write a result in another tool's format.

``RESULT_OR_JOB`` is a ``motioncal.result/1`` file, or the id of a job: in the
local data directory, or on a running service with ``--server URL``. Formats
are those of :mod:`service.exports`; the image size the camera formats need
comes from the job's observations, or ``--observations`` / ``--image-size``
for a result file.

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
from dataclasses import dataclass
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
from solver.documents.observations import ObservationError, Observations, parse_observations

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
    p.add_argument(
        "--factory",
        metavar="FILE|oak://[MXID]",
        help="the OAK's own calibration: compare with it, and export depthai over it",
    )
    p.add_argument("--lens-position", type=int, help="depthai: the mono camera's lens position")
    p.add_argument(
        "--flash", metavar="oak://[MXID]", help="write the result to the OAK's user area"
    )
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


@dataclass
class Source:
    """What an export starts from: the result, the image size, a file stem, the
    observations (when known) and the directory the job's files go to."""

    result: dict[str, Any]
    image_size: tuple[int, int] | None
    stem: str
    observations: Observations | None
    job_dir: Path


def _local(args: argparse.Namespace) -> Source:
    """The result, image size and file stem of a result file or a local job."""
    path = Path(args.source)
    if path.is_file():
        result = read_json_file(str(path))
        obs = read_observations(args.observations) if args.observations else None
        return Source(result, _image_size(args), path.stem, obs, path.resolve().parent)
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
    try:
        parsed = parse_observations(obs) if obs else None
    except ObservationError as exc:
        raise BadInputError(f"job {args.source}: its observations: {exc}") from None
    return Source(
        result, size, f"motioncal_{args.source[:8]}", parsed, settings.jobs_dir / args.source
    )


def _factory(args: argparse.Namespace, source: Source) -> dict[str, Any] | None:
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
        handler = read_factory(args.factory)
        if source.image_size is not None:
            rows = factory_comparison(source.result, handler, source.image_size, args.socket)
            sys.stderr.write(comparison_text(rows))
    except (OakCalibrationError, OakError) as exc:
        raise BadInputError(f"--factory {args.factory}: {exc}") from None
    return calibration_document(handler)


def _flash(args: argparse.Namespace, source: Source) -> None:
    """Write the result to the OAK of ``--flash`` (service.oak_calibration.write_to_oak)."""
    from drivers.oak import OakError, open_device, parse_oak_url
    from service.oak_calibration import OakCalibrationError, write_to_oak

    if source.observations is None:
        raise BadInputError("--flash checks the calibration on the job's stereo matches: "
                            "give --observations (or a job id)")  # fmt: skip
    try:
        device_id, _ = parse_oak_url(args.flash)
        device = open_device(device_id)
        try:
            out = write_to_oak(device, source.result, source.observations, source.job_dir)
        finally:
            device.close()
    except (OakCalibrationError, OakError, ValueError) as exc:
        raise BadInputError(f"--flash {args.flash}: {exc}") from None
    m = out["measured"]
    sys.stderr.write(
        f"written to the OAK's user area (epipolar RMS {m['epipolar_rms_px']:.3f} px, baseline "
        f"{m['baseline_mm']:.2f} mm, factory {m['factory_baseline_mm']:.2f} mm); the previous "
        f"calibration is saved in {out['before']}\n"
    )


def run(args: argparse.Namespace) -> int:
    options = {"camera": args.camera, "parent": args.parent, "child": args.child}
    if args.server and (args.factory or args.flash):
        return fail("--factory and --flash work on a local result or job, not with --server")
    if args.flash and args.format != "depthai":
        return fail("--flash writes a depthai calibration: use --format depthai")
    try:
        if args.server:
            with ServiceClient(args.server, insecure_token=args.insecure_token) as client:
                content, _ = client.export(args.source, args.format, socket=args.socket, **options)
        else:
            source = _local(args)
            base = _factory(args, source)
            content = export(
                args.format,
                source.result,
                source.image_size,
                socket=args.socket,
                stem=source.stem,
                base=base,
                lens_position=args.lens_position,
                **options,
            ).content
            if args.flash:
                _flash(args, source)
    except (BadInputError, ExportError, ServiceError) as exc:
        return fail(str(exc))
    if args.out:
        Path(args.out).write_text(content, encoding="utf-8")
    else:
        sys.stdout.write(content)
    return EXIT_OK
