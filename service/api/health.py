"""``/healthz`` (the process answers) and ``/readyz`` (it can serve: the store answers and
takes writes, the data directory takes a block, every finished job's outcome is stored;
``service.jobs.JobManager.storage_checks``).

``/healthz`` is a coroutine on the event loop, with no dependency: no load of
solves (they hold no thread, :class:`service.solve_pool.SolvePool`) can delay it.
"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from service.api.deps import ServicesDep
from service.models import Health, Ready

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    return Health(status="ok")


@router.get("/readyz", response_model=Ready, responses={503: {"model": Ready}})
def readyz(services: ServicesDep) -> JSONResponse:
    checks = services.jobs.storage_checks()
    ready = Ready(status="ready" if all(checks.values()) else "not_ready", checks=checks)
    return JSONResponse(ready.model_dump(), status_code=200 if ready.status == "ready" else 503)
