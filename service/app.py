"""The motioncal HTTP service: ``create_app(settings)`` builds the FastAPI application.

Routers per resource live in :mod:`service.api`; the store, the settings, the
job manager and the solver pool are built by the app's lifespan and injected
into routes (:mod:`service.api.deps`). Domain errors become HTTP answers here,
in one place: a malformed observation document is a 422 naming the field
path, a request for what the configuration does not offer or allow a 422
naming its field, a busy robot a 409, a solve over its timeout a 504, a full
solve queue a 429 with ``Retry-After``; anything else a JSON 500 (never a
traceback, never a dropped connection). Before any of it, every request passes
:class:`service.api.middleware.RequestGuard` (Host, token, body size and the
pre-parse guard). OpenAPI at ``/openapi.json``, its pages at ``/docs``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse

from service.api import calibrations, cells, devices, health, oak, plans, review, solve, verify, web
from service.api.deps import FiniteJSONResponse, Services
from service.api.middleware import RequestGuard
from service.config import RefusedError, Settings
from service.exports import ExportError
from service.input_guard import DocumentRefusedError, field_loc, printable
from service.jobs import JobManager
from service.solve_pool import (
    TASKS,
    SolveFailedError,
    SolvePool,
    SolverBusyError,
    SolveTimeoutError,
)
from service.store import RobotBusyError, Store, StoreFaultError, claim_data_dir, open_store
from solver.documents.observations import ObservationError, ObservationsDocument

API_VERSION = "1"


def _error(code: int, detail: Any, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=code, headers=headers)


log = logging.getLogger("motioncal.service")
QUERY_OPTIONS = ("F", "formula", "eq10", "method", "factory", "factory_prior")
"""The solve's query parameters: a solver's refusal that starts with one's name is its."""


async def _observation_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ObservationError | DocumentRefusedError)
    field, reason = printable(exc.field), printable(exc.reason)
    item = {"loc": field_loc(field), "msg": reason, "type": "observation_error"}
    return _error(422, [{**item, "field": field}])


async def _busy(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, SolverBusyError)
    retry = str(max(1, math.ceil(exc.retry_after_s)))
    return _error(429, str(exc), {"Retry-After": retry})


async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
    """Any other error: logged with its traceback, answered as JSON (the connection kept)."""
    log.exception("%s %s failed", request.method, request.url.path)
    return _error(500, f"internal error: {type(exc).__name__}")


async def _refused(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RefusedError)
    item = {"loc": ["body", *exc.key], "msg": str(exc), "type": "value_error", "field": None}
    return _error(422, [item])


async def _request_invalid(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422, with inputs that are not JSON (NaN) made printable."""
    assert isinstance(exc, RequestValidationError)
    return FiniteJSONResponse({"detail": jsonable_encoder(exc.errors())}, status_code=422)


async def _solve_failed(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, SolveFailedError)
    if exc.kind == "bad_input":
        field = None if exc.field is None else printable(exc.field)
        loc = ["body"] if field is None else field_loc(field)
        option = str(exc).partition(":")[0]
        if field is None and option in QUERY_OPTIONS:  # "F: rank below 2..." names its option
            field, loc = option, ["query", option]
        item = {"loc": loc, "msg": printable(str(exc)), "type": "refused", "field": field}
        return _error(422, [item])
    return _error(500, f"the solver failed: {exc}")


def _status(code: int) -> Callable[[Request, Exception], Any]:
    async def handler(request: Request, exc: Exception) -> JSONResponse:
        return _error(code, str(exc))

    return handler


def _openapi(app: FastAPI) -> Callable[[], dict[str, Any]]:
    """OpenAPI with the observation document's schema (the solve body is read raw)."""

    def build() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title, version=app.version, description=app.description, routes=app.routes
            )
            doc = ObservationsDocument.model_json_schema(
                ref_template="#/components/schemas/{model}"
            )
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            components.update(doc.pop("$defs", {}))
            components["ObservationsDocument"] = doc
            app.openapi_schema = schema
        return app.openapi_schema

    return build


ROUTERS = (
    health.router,
    solve.router,
    plans.router,
    calibrations.router,
    oak.router,
    review.router,
    verify.router,
    devices.router,
    cells.router,
    web.media_router,
    web.page_router,
    cells.page_router,
)
ERROR_STATUS = (
    (RobotBusyError, status.HTTP_409_CONFLICT),
    (ExportError, status.HTTP_409_CONFLICT),
    (SolveTimeoutError, status.HTTP_504_GATEWAY_TIMEOUT),
    (StoreFaultError, status.HTTP_503_SERVICE_UNAVAILABLE),
)
"""Domain errors answered with their message alone, and the status of each."""


def _add_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _request_invalid)
    app.add_exception_handler(ObservationError, _observation_error)
    app.add_exception_handler(DocumentRefusedError, _observation_error)
    app.add_exception_handler(SolverBusyError, _busy)
    app.add_exception_handler(Exception, _unexpected)
    app.add_exception_handler(RefusedError, _refused)
    app.add_exception_handler(SolveFailedError, _solve_failed)
    for exc_type, code in ERROR_STATUS:
        app.add_exception_handler(exc_type, _status(code))


def create_app(
    settings: Settings, store_factory: Callable[[Settings], Store] | None = None
) -> FastAPI:
    """The application for ``settings`` (with its token already resolved), which its
    routes are given as a dependency (:data:`service.api.deps.SettingsDep`).

    ``store_factory`` replaces the configured store (``service.store.open_store``).
    """

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        data_lock = claim_data_dir(settings.data_dir)  # 0700; one service per data directory
        try:
            settings.jobs_dir.mkdir(parents=True, exist_ok=True)
            store = (store_factory or open_store)(settings)
        except BaseException:
            data_lock.release()
            raise
        jobs = JobManager(store, settings)
        jobs.recover()  # registers the cell; interrupts the jobs of dead services
        solver = SolvePool(
            settings.solve_workers, settings.solve_timeout_s,
            {**TASKS, "solve_document": solve.solve_document},
        )  # fmt: skip
        solver.start()
        app.state.services = Services(settings, store, jobs, solver)
        try:
            yield
        finally:
            jobs.shutdown()
            solver.close()
            store.close()
            data_lock.release()

    app = FastAPI(
        title="motioncal",
        version=API_VERSION,
        description="Calibrate a robot-mounted camera from known robot motions: solve "
        "observations, plan views, run and follow calibration routines, export results.",
        lifespan=lifespan,
        docs_url=None,  # served from local files by service.api.web (no CDN)
        redoc_url=None,
    )
    for router in ROUTERS:
        app.include_router(router)
    _add_error_handlers(app)
    app.openapi = _openapi(app)  # type: ignore[method-assign]
    app.add_middleware(RequestGuard, settings=settings)
    return app
