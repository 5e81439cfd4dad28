"""The operator's page (``GET /``) and the job media it shows: frames and report plots.

The page is static (``service/web/``: HTML, CSS and a little JavaScript, no
build step) and carries no data, so it is served without a token; everything
it shows comes from the ``/v1`` API with the token the operator types in,
which the page keeps in the tab's memory only.

``GET /v1/calibrations/{id}/frames/{index}`` serves a grabbed frame as PNG
(optionally scaled down for a thumbnail); ``GET /v1/calibrations/{id}/report``
lists the report's plots, made from the job's result on first request and
kept in the job's directory; ``GET /v1/calibrations/{id}/report/{name}``
serves one of its files. No path comes from the client: frame indices are
integers and report file names are checked against the files the report
wrote.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import cv2
from fastapi import APIRouter, Depends, HTTPException, Query, status
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse, Response

from service.api.deps import JobDep, ServicesDep
from service.auth import require_read
from service.models import ErrorBody
from service.report import ReportError, build_report
from service.routine import frame_path

WEB_DIR = Path(__file__).resolve().parent.parent / "web"
ASSETS = {"style.css": "text/css", "app.js": "text/javascript"}
REPORT_DIR = "report"
REPORT_MEDIA = {".png": "image/png", ".html": "text/html"}

page_router = APIRouter(include_in_schema=False)
media_router = APIRouter(prefix="/v1/calibrations", tags=["calibrations"])
read = [Depends(require_read)]


@page_router.get("/", response_class=HTMLResponse)
def operator_page() -> HTMLResponse:
    return HTMLResponse((WEB_DIR / "index.html").read_text(encoding="utf-8"))


@page_router.get("/ui/{name}")
def page_asset(name: str) -> FileResponse:
    if name not in ASSETS:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no asset {name!r}")
    return FileResponse(WEB_DIR / name, media_type=ASSETS[name])


@media_router.get(
    "/{job_id}/frames/{index}",
    dependencies=read,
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
    """A grabbed frame as PNG, scaled to at most ``max_width`` pixels across."""
    path = services.jobs.job_dir(job.id) / frame_path(index, right=side == "right")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() else None
    if image is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no frame {index} ({side})"
        )
    if max_width is not None and image.shape[1] > max_width:
        height = max(1, round(image.shape[0] * max_width / image.shape[1]))
        image = cv2.resize(image, (max_width, height), interpolation=cv2.INTER_AREA)
    ok, png = cv2.imencode(".png", image)
    if not ok:
        raise HTTPException(
            status.HTTP_500_INTERNAL_SERVER_ERROR, detail="could not encode the frame"
        )
    return Response(png.tobytes(), media_type="image/png")


def _report_dir(services: ServicesDep, job_id: str) -> Path:
    return services.jobs.job_dir(job_id) / REPORT_DIR


@media_router.get(
    "/{job_id}/report",
    dependencies=read,
    responses={409: {"model": ErrorBody, "description": "the job has no result yet"}},
)
def get_report(job: JobDep, services: ServicesDep) -> dict[str, Any]:
    """The report of the job's result (``motioncal report``): its page and its plots.

    Made on the first request and kept in the job's directory."""
    result = services.store.get_result(job.id)
    if result is None:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} has no result")
    out = _report_dir(services, job.id)
    index = out / "index.html"
    skipped: dict[str, str] = {}
    if not index.is_file():
        try:
            skipped = build_report(result, out, title=f"motioncal job {job.id}").skipped
        except ReportError as exc:
            raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    base = f"/v1/calibrations/{job.id}/report"
    plots = [
        {"name": p.name, "title": p.stem.replace("_", " "), "url": f"{base}/{p.name}"}
        for p in sorted(out.glob("*.png"))
    ]
    return {"html": f"{base}/index.html", "plots": plots, "skipped": skipped}


@media_router.get(
    "/{job_id}/report/{name}",
    dependencies=read,
    response_class=FileResponse,
    responses={200: {"content": {"image/png": {}, "text/html": {}}}, 404: {"model": ErrorBody}},
)
def get_report_file(job: JobDep, services: ServicesDep, name: str) -> FileResponse:
    """One file the report wrote (its page or a plot); any other name is a 404."""
    out = _report_dir(services, job.id)
    written = {p.name: p for p in out.glob("*") if p.suffix in REPORT_MEDIA} if out.is_dir() else {}
    if name not in written:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND, detail=f"job {job.id} has no report file {name!r}"
        )
    return FileResponse(written[name], media_type=REPORT_MEDIA[written[name].suffix])
