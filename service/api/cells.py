"""The fleet view: every cell on the shared database, its last calibration and its history.

``GET /v1/cells`` lists the cells the services on this store registered
(``service.jobs.JobManager.recover``): name, arm, camera, host; the last
successful calibration (its job, verdict, when it finished and its age);
the drift check's state (``"no check"``: no drift check exists yet); and
each parameter's history, oldest first, from the report numbers stored when
each job finished (``service.report.report_numbers``: ``{group, name,
unit}`` rows with their value and 1-sigma). Any service on the database
serves it, for every cell.

Reading the fleet is allowed with this cell's own token, with the token of
any cell registered on the database (the store keeps its SHA-256), or with no
token when ``open_reads`` is configured; it is read-only for all of them: a
token that is not this cell's own is refused by every route that writes or
moves (``service.auth.require_token``). ``GET /fleet`` is the page
(``service/web/fleet.html``), static like the operator page.
"""

from __future__ import annotations

import hmac
import time
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.responses import FileResponse, HTMLResponse
from pydantic import BaseModel

from service.api.deps import ServicesDep
from service.auth import Credentials, check_token
from service.jobs import token_hash
from service.store import CellRecord, JobRecord, Store

HISTORY_LIMIT = 50
"""Calibrations per cell in the parameter history (the newest ones): a year of weekly
checks, and a response that stays small for tens of cells."""
DRIFT_NO_CHECK = "no check"
WEB_DIR = Path(__file__).resolve().parent.parent / "web"

router = APIRouter(prefix="/v1/cells", tags=["cells"])
page_router = APIRouter(include_in_schema=False)


class LastCalibration(BaseModel):
    job_id: str
    verdict: str | None
    finished_at: float | None
    age_s: float | None


class HistoryPoint(BaseModel):
    job_id: str
    finished_at: float | None
    value: float | None
    sigma: float | None


class ParameterHistory(BaseModel):
    group: str
    name: str
    unit: str
    history: list[HistoryPoint]


class Cell(BaseModel):
    name: str
    arm: str | None
    camera: str | None
    host: str
    registered_at: float
    seen_at: float
    this_service: bool
    last_calibration: LastCalibration | None
    drift_check: Literal["no check"]
    parameters: list[ParameterHistory]


class Fleet(BaseModel):
    cells: list[Cell]


def require_fleet_read(services: ServicesDep, credentials: Credentials) -> None:
    """This cell's token, a registered cell's token, or open reads."""
    settings = services.settings
    if settings.open_reads:
        return
    try:
        check_token(settings, credentials)
        return
    except HTTPException:
        if credentials is None:
            raise
    offered = token_hash(credentials.credentials) or ""
    known = [c.token_hash for c in services.store.list_cells() if c.token_hash]
    if not any(hmac.compare_digest(offered, h) for h in known):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="invalid token: neither this cell's nor a registered cell's",
            headers={"WWW-Authenticate": "Bearer"},
        )


def parameter_history(store: Store, jobs: list[JobRecord]) -> list[ParameterHistory]:
    """Each parameter's values over ``jobs`` (oldest first), from their report numbers."""
    series: dict[tuple[str, str], ParameterHistory] = {}
    for job in sorted(jobs, key=lambda j: j.finished_at or j.created_at):
        numbers = store.get_report(job.id) or {}
        for row in numbers.get("parameters") or []:
            key = (row["group"], row["name"])
            if key not in series:
                series[key] = ParameterHistory(
                    group=row["group"], name=row["name"], unit=row.get("unit") or "", history=[]
                )
            point = HistoryPoint(
                job_id=job.id, finished_at=job.finished_at,
                value=row.get("value"), sigma=row.get("sigma"),
            )  # fmt: skip
            series[key].history.append(point)
    return list(series.values())


def cell_view(store: Store, cell: CellRecord, now: float) -> Cell:
    jobs, _ = store.list_jobs(HISTORY_LIMIT, state="succeeded", cell=cell.name)
    last = None
    if jobs:
        newest = max(jobs, key=lambda j: j.finished_at or j.created_at)
        age = None if newest.finished_at is None else max(0.0, now - newest.finished_at)
        last = LastCalibration(
            job_id=newest.id, verdict=newest.verdict, finished_at=newest.finished_at, age_s=age
        )
    return Cell(
        name=cell.name, arm=cell.arm, camera=cell.camera, host=cell.host,
        registered_at=cell.registered_at, seen_at=cell.seen_at,
        this_service=cell.service == store.service_id, last_calibration=last,
        drift_check=DRIFT_NO_CHECK, parameters=parameter_history(store, jobs),
    )  # fmt: skip


@router.get("", response_model=Fleet, dependencies=[Depends(require_fleet_read)])
def list_cells(services: ServicesDep) -> Any:
    store, now = services.store, time.time()
    return Fleet(cells=[cell_view(store, c, now) for c in store.list_cells()])


@page_router.get("/fleet", response_class=HTMLResponse)
def fleet_page() -> HTMLResponse:
    return HTMLResponse((WEB_DIR / "fleet.html").read_text(encoding="utf-8"))


@page_router.get("/fleet/fleet.js")
def fleet_script() -> FileResponse:
    return FileResponse(WEB_DIR / "fleet.js", media_type="text/javascript")
