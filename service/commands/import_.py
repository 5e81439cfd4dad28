"""``motioncal import``: observations from another tool's files (:mod:`service.importers`).

    motioncal import easy-handeye NAME.samples --camera-info CAMERA.yaml --marker-size 0.1
    motioncal import easy-handeye NAME.samples --K FX,FY,CX,CY --image-size WxH
    motioncal import folder DIR --poses poses.csv [--board checkerboard:9x6:0.025]

Writes a ``motioncal.observations/1`` file (``--out``, default standard output) that
``motioncal solve`` reads.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from service import importers
from service.commands.common import EXIT_OK, BadInputError, fail, parse_image_size
from solver.camera_model import camera_matrix
from solver.documents.observations import ObservationError, observations_to_document


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "import",
        help="observations from another tool's files (easy_handeye, "
        "a folder of images with a poses CSV)",
    )
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")
    e = kinds.add_parser("easy-handeye", help="easy_handeye2's saved samples (YAML)")
    e.add_argument("samples", help="the .samples file easy_handeye2 saved")
    e.add_argument("--camera-info", help="the camera's ROS camera_info YAML (K, image size)")
    e.add_argument("--K", metavar="FX,FY,CX,CY", help="the camera matrix, instead of --camera-info")
    e.add_argument("--image-size", metavar="WxH", help="with --K: the image size in px")
    e.add_argument(
        "--marker-size",
        type=float,
        default=0.1,
        help="the tracked marker's side in metres (default 0.1)",
    )
    f = kinds.add_parser("folder", help="a folder of images and a CSV of UR poses")
    f.add_argument("folder", help="the directory of the images")
    f.add_argument(
        "--poses",
        required=True,
        help="CSV: x,y,z,rx,ry,rz per image (m, rad; optionally an image column)",
    )
    f.add_argument("--board", help="a known board, KIND:COLSxROWS:PITCH_M (default: target-free)")
    for q in (e, f):
        q.add_argument("--out", help="write here (default: standard output)")
    p.set_defaults(func=run)


def _yaml(path: str) -> object:
    try:
        return yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise BadInputError(f"{path}: cannot read YAML: {exc}") from None


def _camera(args: argparse.Namespace) -> tuple[np.ndarray, tuple[int, int]]:
    if args.camera_info:
        return importers.camera_info_K(_yaml(args.camera_info), args.camera_info)
    if not (args.K and args.image_size):
        raise BadInputError("give the camera: --camera-info CAMERA.yaml, or --K and --image-size")
    try:
        fx, fy, cx, cy = (float(v) for v in args.K.split(","))
    except ValueError:
        raise BadInputError("--K: expected FX,FY,CX,CY (px)") from None
    return camera_matrix(fx, fy, cx, cy), parse_image_size(args.image_size)


def run(args: argparse.Namespace) -> int:
    try:
        if args.kind == "easy-handeye":
            K, size = _camera(args)
            doc = _yaml(args.samples)
            obs = importers.easy_handeye_observations(doc, K, size, args.marker_size, args.samples)
        else:
            obs = importers.folder_observations(Path(args.folder), Path(args.poses), args.board)
    except (BadInputError, importers.ImporterError, ObservationError) as exc:
        return fail(str(exc))
    text = json.dumps(observations_to_document(obs), indent=2) + "\n"
    if args.out:
        Path(args.out).write_text(text, encoding="utf-8")
        sys.stderr.write(f"{len(obs.views)} views written to {args.out}\n")
    else:
        sys.stdout.write(text)
    return EXIT_OK
