"""The operator's page (``GET /``) and the job media it shows: frames and report plots.

The page is static (``service/web/``: HTML, CSS and a little JavaScript, no
build step) and carries no data, so it is served without a token; everything
it shows comes from the ``/v1`` API with the token the operator types in,
which the page keeps for the browser tab's session (``sessionStorage``).

``GET /docs`` serves the API's documentation with no request leaving the
machine (a robot cell's network is usually offline): the page's own reader of
``/openapi.json`` (``service/web/docs.html``; Swagger UI is not used: its CDN is
unreachable offline, and the copy PyPI's ``swagger-ui-bundle`` ships, 4.x, cannot
read FastAPI's OpenAPI 3.1).

``GET /v1/calibrations/{id}/presentation`` gives the job's result as
:mod:`service.presentation` shows it (every estimate with its frame, unit,
1-sigma and status; the warnings; the reasons of a refusal) and its plan in
operator terms, so that the page, the CLI and the report show the same rows.

``GET /v1/calibrations/{id}/frames/{index}`` serves a grabbed frame as PNG
(optionally scaled down for a thumbnail); ``GET /v1/calibrations/{id}/report``
lists the report's plots, made from the job's result when the job finished
and kept in the job's directory (the GET only reads); ``GET /v1/calibrations/{id}/report/{name}``
serves one of its files. The files are found by :mod:`service.media`; no path
comes from the client.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, status
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse, Response

from service.api.deps import JobDep, ServicesDep
from service.auth import READ
from service.media import REPORT_MEDIA, MediaError, frame_png, job_report, report_file
from service.models import ErrorBody
from service.presentation import present, present_plan
from solver.documents.result import ResultError

WEB_DIR = Path(__file__).resolve().parent.parent / "web"
ASSETS = {
    "style.css": "text/css",
    "app.js": "text/javascript",
    "docs.js": "text/javascript",
    "oak.js": "text/javascript",
    "eye_to_hand.js": "text/javascript",  # a fixed camera's result (docs/eye_to_hand.md)
    "review.js": "text/javascript",
    "plan_accuracy.js": "text/javascript",
    "verify.js": "text/javascript",
    "drift.js": "text/javascript",
}

page_router = APIRouter(include_in_schema=False)
media_router = APIRouter(prefix="/v1/calibrations", tags=["calibrations"])


@page_router.get("/", response_class=HTMLResponse)
def operator_page() -> HTMLResponse:
    return HTMLResponse((WEB_DIR / "index.html").read_text(encoding="utf-8"))


@page_router.get("/ui/{name}")
def page_asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no asset {name!r}")
    return FileResponse(WEB_DIR / name, media_type=ASSETS[name])


@page_router.get("/docs", response_class=HTMLResponse)
def api_docs() -> HTMLResponse:
    """The API documentation, every file served from here (no CDN)."""
    return HTMLResponse((WEB_DIR / "docs.html").read_text(encoding="utf-8"))


@media_router.get(
    "/{job_id}/presentation",
    dependencies=READ,
    responses={409: {"model": ErrorBody, "description": "the stored result is malformed"}},
)
def get_presentation(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """The job's result and plan as the operator reads them (:mod:`service.presentation`):
    ``result`` (null until there is one) and ``plan`` (null without one)."""
    result = services.store.get_result(job.id)
    robot = services.settings.robot(job.robot) if job.robot else None
    try:
        shown = None if result is None else present(result, services.store.get_observations(job.id))
    except ResultError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return {
        "result": None if shown is None else shown.as_json(),
        "plan": None if not job.plan else present_plan(job.plan, robot and robot.model),
    }


@media_router.get(
    "/{job_id}/frames/{index}",
    dependencies=READ,
    response_class=Response,
    responses={200: {"content": {"image/png": {}}}, 404: {"model": ErrorBody}},
)
def get_frame(
    job: JobDep,
    services: ServicesDep,
    index: Annotated[int, PathParam(ge=0, le=10_000)],
    side: Literal["left", "right"] = "left",
    max_width: Annotated[int | None, Query(ge=16, le=8192)] = None,
) -> Response:
    """A grabbed frame as PNG, scaled to at most ``max_width`` pixels across. ``index``
    counts from 0, as the events' ``index`` does: frame 0 is view 1 (docs/contracts.md)."""
    try:
        png = frame_png(services.jobs.job_dir(job.id), index, side == "right", max_width)
    except MediaError as exc:
        raise HTTPException(status.HTTP_500_INTERNAL_SERVER_ERROR, detail=str(exc)) from None
    if png is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no frame {index} ({side})"
        )
    return Response(png, media_type="image/png")


@media_router.get(
    "/{job_id}/report",
    dependencies=READ,
    responses={409: {"model": ErrorBody, "description": "the job has no report"}},
)
def get_report(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """The report of the job's result (``motioncal report``): its page and its plots.

    Made when the job finished and kept in the job's directory."""
    report = job_report(services.jobs.job_dir(job.id))
    if report is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail=f"job {job.id} has no report ({job.state})"
        )
    plots, skipped = report
    base = f"/v1/calibrations/{job.id}/report"
    return {
        "html": f"{base}/index.html",
        "plots": [
            {"name": p.name, "title": p.stem.replace("_", " "), "url": f"{base}/{p.name}"}
            for p in plots
        ],
        "skipped": skipped,
    }


@media_router.get(
    "/{job_id}/report/{name}",
    dependencies=READ,
    response_class=FileResponse,
    responses={200: {"content": {"image/png": {}, "text/html": {}}}, 404: {"model": ErrorBody}},
)
def get_report_file(job: JobDep, services: ServicesDep, name: str) -> FileResponse:
    """One file the report wrote (its page or a plot); any other name is a 404."""
    path = report_file(services.jobs.job_dir(job.id), name)
    if path is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no report file {name!r}"
        )
    return FileResponse(path, media_type=REPORT_MEDIA[path.suffix])
