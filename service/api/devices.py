"""``GET /v1/devices``: the configured robots and cameras, which job holds each, and
whether they answer.

Plainly, from what is already known and connected: the configuration, the jobs
the store has active (``busy_with``) and the devices this process has open
(:func:`service.registry.connected`: a running job's arm answers, and its fault
if it has one). Nothing is opened: opening a UR uploads and stops its control
script (on a real controller that replaces the running program) and takes the
robot's lock for about 1.6 s, which a job started meanwhile would fail on. The
page calls this on load, and reads may be open (``open_reads``).

``?probe=true`` asks for the probe, with the token whatever ``open_reads`` says:
each free device is opened through ``service.registry`` and closed again, within
``device_probe_timeout_s``; a device that a job holds is not opened again (that
would fight the job for it) but reported busy.
"""

from __future__ import annotations

import concurrent.futures
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, status
from fastapi.concurrency import run_in_threadpool

from service.api.deps import Services, ServicesDep
from service.auth import bearer_refusal, require_read
from service.config import Device
from service.models import Devices, DeviceStatus
from service.registry import connected, open_arm, open_camera

router = APIRouter(prefix="/v1", tags=["devices"], dependencies=[Depends(require_read)])


def _open_and_close(kind: str, device: Device, settings: Any) -> None:
    if kind == "robot":
        open_arm(device.url, settings.motion).close()
        return
    # a simulated camera renders from an arm: a simulated one stands in for the probe
    arm = open_arm("sim", settings.motion) if device.url.startswith("sim") else None
    try:
        open_camera(device.url, arm).close()
    finally:
        if arm is not None:
            arm.close()


Entry = tuple[str, Device]


def _busy(services: Services) -> dict[tuple[str, str], str]:
    """(kind, device name) -> the active job that holds it."""
    store = services.store
    active = [*store.list_jobs(500, state="running")[0], *store.list_jobs(500, state="queued")[0]]
    busy = {("robot", j.robot): j.id for j in active if j.robot}
    busy.update({("camera", j.camera): j.id for j in active if j.camera})
    return busy


def _entries(services: Services) -> list[Entry]:
    settings = services.settings
    return [("robot", d) for d in settings.robots] + [("camera", d) for d in settings.cameras]


def known_status(services: Services) -> Devices:
    """Every configured device's status from what is known, nothing opened: ``answers``
    is true for a device this process has open without a fault, else unknown."""
    busy = _busy(services)
    statuses: dict[str, list[DeviceStatus]] = {"robot": [], "camera": []}
    for kind, d in _entries(services):
        device = connected(d.url)
        fault = getattr(device, "fault", None) if device is not None else None
        statuses[kind].append(
            DeviceStatus(
                name=d.name,
                kind=kind,
                url=d.url,
                model=d.model,
                answers=None if device is None else fault is None,
                busy_with=busy.get((kind, d.name)),
                error=None if fault is None else str(fault),
            )
        )
    return Devices(robots=statuses["robot"], cameras=statuses["camera"])


def probe(services: Services) -> Devices:
    """Every free device opened and closed again (``?probe=true``)."""
    settings = services.settings
    busy = _busy(services)
    entries = _entries(services)
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(entries)))
    futures = {
        (kind, d.name): pool.submit(_open_and_close, kind, d, settings)
        for kind, d in entries
        if (kind, d.name) not in busy
    }
    concurrent.futures.wait(futures.values(), timeout=settings.device_probe_timeout_s)
    pool.shutdown(wait=False, cancel_futures=True)
    statuses: dict[str, list[DeviceStatus]] = {"robot": [], "camera": []}
    for kind, d in entries:
        entry = DeviceStatus(name=d.name, kind=kind, url=d.url, model=d.model, answers=True)
        future = futures.get((kind, d.name))
        if future is None:
            entry.busy_with = busy[(kind, d.name)]
        elif not future.done():
            entry.answers = False
            entry.error = f"no answer within {settings.device_probe_timeout_s:g} s"
        elif future.exception() is not None:
            exc = future.exception()
            entry.answers = False
            entry.error = f"{type(exc).__name__}: {exc}"
        statuses[kind].append(entry)
    return Devices(robots=statuses["robot"], cameras=statuses["camera"])


@router.get(
    "/devices",
    response_model=Devices,
    responses={401: {"description": "a probe without the token"}},
)
async def list_devices(
    request: Request,
    services: ServicesDep,
    probe_devices: Annotated[
        bool,
        Query(alias="probe", description="open each free device (needs the token)"),
    ] = False,
) -> Devices:
    if not probe_devices:
        return known_status(services)
    why = bearer_refusal(services.settings, request.headers.get("authorization"))
    if why is not None:
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED, detail=why, headers={"WWW-Authenticate": "Bearer"}
        )
    return await run_in_threadpool(probe, services)
