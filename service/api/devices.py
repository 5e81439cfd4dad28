"""``GET /v1/devices``: the configured robots and cameras and whether they answer.

Each free device is opened through ``service.registry`` and closed again,
within ``device_probe_timeout_s``; a device that a job holds is not opened
again (that would fight the job for it) but reported busy.
"""

from __future__ import annotations

import concurrent.futures
from typing import Any

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool

from service.api.deps import Services, ServicesDep
from service.auth import require_read
from service.config import Device
from service.models import Devices, DeviceStatus
from service.registry import open_arm, open_camera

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


def probe(services: Services) -> Devices:
    store, settings = services.store, services.settings
    active = [*store.list_jobs(500, state="running")[0], *store.list_jobs(500, state="queued")[0]]
    busy = {("robot", j.robot): j.id for j in active if j.robot}
    busy.update({("camera", j.camera): j.id for j in active if j.camera})
    entries = [("robot", d) for d in settings.robots] + [("camera", d) for d in settings.cameras]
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
        status = DeviceStatus(name=d.name, kind=kind, url=d.url, model=d.model, answers=True)
        future = futures.get((kind, d.name))
        if future is None:
            status.busy_with = busy[(kind, d.name)]
        elif not future.done():
            status.answers = False
            status.error = f"no answer within {settings.device_probe_timeout_s:g} s"
        elif future.exception() is not None:
            exc = future.exception()
            status.answers = False
            status.error = f"{type(exc).__name__}: {exc}"
        statuses[kind].append(status)
    return Devices(robots=statuses["robot"], cameras=statuses["camera"])


@router.get("/devices", response_model=Devices)
async def list_devices(services: ServicesDep) -> Devices:
    return await run_in_threadpool(probe, services)
