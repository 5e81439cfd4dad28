"""What routes are given by dependency injection: the services, the settings, the job
named in the path.

Every dependency here is a coroutine: FastAPI would run a plain function in its
thread pool, which a burst of other requests can fill, and a cancel must not wait
for a thread to learn which job it names.

The settings are the ones :func:`service.app.create_app` was built with
(``service.config.load_settings``); a route or dependency that needs one asks for
:data:`SettingsDep` instead of reading the file, the environment or a global.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Any

import anyio
from fastapi import Depends, HTTPException, Path, Request, status
from fastapi.responses import JSONResponse

from service.config import Settings
from service.jobs import JobManager
from service.models import JobId
from service.solve_pool import SolvePool
from service.store import JobRecord, Store
from solver.documents.result import to_jsonable

CONTROL_THREADS = 4
"""Threads of the control paths' own: a cancel needs one for its two store calls."""


@dataclass
class Services:
    """Everything a request may use; one per app, built by its lifespan."""

    settings: Settings
    store: Store
    jobs: JobManager
    solver: SolvePool
    control_threads: anyio.CapacityLimiter = field(
        default_factory=lambda: anyio.CapacityLimiter(CONTROL_THREADS)
    )
    """Threads of the control paths' own (a cancel's store calls): they never wait
    behind the server's shared thread pool, which other routes may fill."""


async def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


async def get_settings(services: ServicesDep) -> Settings:
    return services.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


async def existing_job(services: ServicesDep, job_id: Annotated[JobId, Path()]) -> JobRecord:
    """The job (a primary-key read of the store, on the event loop: no pool thread)."""
    job = services.store.get_job(job_id)
    if job is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no job {job_id}")
    return job


JobDep = Annotated[JobRecord, Depends(existing_job)]


class FiniteJSONResponse(JSONResponse):
    """JSON whose non-finite floats (not JSON) become ``null`` instead of a 500."""

    def render(self, content: Any) -> bytes:
        try:
            return super().render(content)
        except ValueError:
            return super().render(to_jsonable(content))
