"""The factory calibration of an HTTP solve (``POST /v1/solve``): where it comes from
(the body or the server's device) and the refinement option it becomes. depthai is
imported (through :mod:`service.oak_calibration`) only when a solve carries one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from solver.documents.observations import Observations
from solver.methods import resolve_method

FACTORY_FILE = "factory_calibration.json"
"""A job's factory calibration (depthai JSON) the refinement starts from (job directory)."""


class FactoryRequestError(ValueError):
    """The factory part of a solve request is unusable; the message starts with the
    query option it concerns (``factory``, ``factory_prior``)."""


FACTORY_BODY_KEYS = {"observations", "factory"}
"""A solve body that carries a factory calibration: ``{"observations": {...motioncal.
observations/1}, "factory": {...depthai JSON}}`` (the HTTP solve, and the CLI's
``solve --server URL --factory FILE``)."""


def split_factory_body(doc: Any) -> tuple[Any, Any]:
    """``(observations document, depthai document or None)`` of a solve body."""
    if isinstance(doc, dict) and set(doc) == FACTORY_BODY_KEYS:
        return doc["observations"], doc["factory"]
    return doc, None


def factory_request(
    obs: Observations, method: str, document: Any, source: str | None, prior: str | None
) -> dict[str, Any]:
    """The refinement's ``factory`` option of an HTTP solve: from the body's depthai
    ``document`` or the server's device ``source`` (``oak://``), ``prior`` as
    :func:`service.oak_calibration.parse_prior`; ``{}`` when neither is given."""
    if document is None and source is None:
        if prior:
            raise FactoryRequestError("factory_prior: needs a factory calibration")
        return {}
    if method != "refine":
        raise FactoryRequestError(f"factory: only the refine method starts from it, not {method!r}")
    if document is not None and source is not None:
        raise FactoryRequestError("factory: give the calibration in the body or oak://, not both")
    if source is not None and not source.startswith("oak:"):
        raise FactoryRequestError("factory: the query takes oak://[MXID]; a file goes in the body")
    from service.oak_calibration import (  # depthai, only now
        OakCalibrationError,
        factory_for,
        handler_from_json,
        read_factory,
    )

    try:
        handler = read_factory(source) if source else handler_from_json(document, "factory")
        return {"factory": factory_for(handler, obs, prior)}
    except OakCalibrationError as exc:
        why = str(exc)
        raise FactoryRequestError(why if why.startswith("factory") else f"factory: {why}") from None
    except RuntimeError as exc:  # OakError: the device did not answer
        raise FactoryRequestError(f"factory: {exc}") from None


def routine_solve_options(
    method: str, document: dict[str, Any] | None, prior: str | None
) -> Callable[[Observations], dict[str, Any]] | None:
    """The routine's solver options (:func:`service.routine.run_routine`'s
    ``solve_options``) for a calibration that starts from a factory calibration
    ``document`` (depthai JSON), ``None`` without one."""
    if document is None:
        return None

    def options(obs: Observations) -> dict[str, Any]:
        return factory_request(obs, resolve_method(obs, method), document, None, prior)

    return options


def check_factory_document(
    method: str, document: dict[str, Any] | None, prior: str | None
) -> dict[str, Any] | None:
    """A calibration request's factory document, checked before the routine moves:
    depthai loads it, the method starts from it, the prior parses."""
    if document is None:
        if prior:
            raise FactoryRequestError("factory_prior: needs a factory calibration")
        return None
    if method not in ("auto", "refine"):
        raise FactoryRequestError(f"factory: only the refine method starts from it, not {method!r}")
    from service.oak_calibration import OakCalibrationError, handler_from_json, parse_prior

    try:
        handler_from_json(document, "factory")
        parse_prior(prior, stereo=True)
    except OakCalibrationError as exc:
        raise FactoryRequestError(str(exc)) from None
    return document
