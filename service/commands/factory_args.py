"""``--factory FILE|oak://[MXID]`` and ``--factory-prior SPEC`` of ``solve`` and
``calibrate``: the refinement starts from an OAK's own calibration (a depthai JSON
file, or the device's factory area through depthai) instead of the closed form, and
holds the intrinsics ``SPEC`` names by a prior of that 1-sigma
(:func:`service.oak_calibration.parse_prior`: ``fx=0.5,cx=2``, ``all=1``, 0 to hold
a parameter at the factory value). Only the ``refine`` method takes them.
"""

from __future__ import annotations

import argparse
from typing import Any

from service.commands.common import BadInputError, read_json_file
from service.registry import device_errors
from solver.documents.observations import Observations

FACTORY_METHODS = ("refine",)
"""The methods that start from a factory calibration."""


def add_factory_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--factory",
        metavar="FILE|oak://[MXID]",
        help="refine: start from an OAK's calibration (depthai JSON file or the device)",
    )
    p.add_argument(
        "--factory-prior",
        metavar="NAME=SIGMA,...",
        help="with --factory: hold these intrinsics by a prior of this 1-sigma "
        "(e.g. fx=0.5,cx=2, all=1, right.k1=0.01; 0 fixes one at the factory value)",
    )


def read_factory_handler(source: str) -> Any:
    """The depthai calibration of a file or an ``oak://`` device (depthai only when asked)."""
    from drivers.oak import OakError
    from service.oak_calibration import OakCalibrationError, read_factory

    try:
        if source.startswith("oak:"):
            with device_errors("camera", source):
                return read_factory(source)
        return read_factory(source)
    except (OakCalibrationError, OakError) as exc:
        raise BadInputError(f"--factory {source}: {exc}") from None


def factory_options(args: argparse.Namespace, obs: Observations, method: str) -> dict[str, Any]:
    """``{"factory": FactoryRig}`` for the method's options, or ``{}`` without ``--factory``."""
    if args.factory_prior and not args.factory:
        raise BadInputError("--factory-prior needs --factory FILE|oak://")
    if not args.factory:
        return {}
    if method not in FACTORY_METHODS:
        raise BadInputError(f"--factory: only {', '.join(FACTORY_METHODS)} starts from it, "
                            f"not {method!r} (use --method refine)")  # fmt: skip
    from service.oak_calibration import OakCalibrationError, factory_for

    try:
        return {"factory": factory_for(read_factory_handler(args.factory), obs, args.factory_prior)}
    except OakCalibrationError as exc:
        raise BadInputError(f"--factory {args.factory}: {exc}") from None


def remote_factory_option(args: argparse.Namespace) -> str | dict[str, Any] | None:
    """``--factory`` for a running service: ``oak://`` as it is (the server's device), a
    file as its depthai document (sent in the request body)."""
    if args.factory_prior and not args.factory:
        raise BadInputError("--factory-prior needs --factory FILE|oak://")
    if not args.factory or args.factory.startswith("oak:"):
        return args.factory
    doc = read_json_file(args.factory)
    if not isinstance(doc, dict):
        raise BadInputError(f"--factory {args.factory}: not a depthai calibration")
    return doc


def factory_document(args: argparse.Namespace) -> dict[str, Any] | None:
    """``calibrate --factory``: the depthai document the job's refinement starts from
    (read now: an ``oak://`` device is read before the routine opens it); ``None``
    without one (``demo`` has no such option)."""
    factory, prior = getattr(args, "factory", None), getattr(args, "factory_prior", None)
    if prior and not factory:
        raise BadInputError("--factory-prior needs --factory FILE|oak://")
    if not factory:
        return None
    if args.method not in ("auto", *FACTORY_METHODS):
        raise BadInputError(f"--factory: only {', '.join(FACTORY_METHODS)} starts from it, "
                            f"not {args.method!r}")  # fmt: skip
    from drivers.oak import calibration_document

    return calibration_document(read_factory_handler(factory))
