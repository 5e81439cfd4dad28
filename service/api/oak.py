"""A job's calibration over an OAK's own: the depthai export over a factory calibration
(``POST /v1/calibrations/{id}/export``) and the write to the device
(``POST /v1/calibrations/{id}/flash``), as the CLI's ``export --factory`` and
``--flash`` (:mod:`service.oak_calibration`).

The export's base is a depthai JSON body (what ``eepromToJson`` gives, the user's
file) or, with ``factory=device``, the job's camera's own calibration (when this
server has the device); the device's identity and factory data are kept and the
response's ``X-Motioncal-Significant`` header lists the parameters that differ from
the factory's beyond :data:`solver.factory_prior.SIGNIFICANT_SIGMAS`.

The write takes ``{"confirm": true}`` (and, optionally, ``camera``: a configured
camera's name; default the job's): the device's calibration is read and saved to
the job's directory first, the new one is refused (409, with its reasons) unless its
epipolar RMS and baseline pass, and only the user area is written. depthai is
imported only when one of these routes is called.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, Depends, HTTPException, Query, Request, Response, status
from pydantic import BaseModel, ConfigDict, Field

from service import exports
from service.api.deps import JobDep, Services, ServicesDep
from service.auth import WRITE
from service.input_guard import DocumentRefusedError, load_document
from service.models import ErrorBody
from service.registry import DeviceError, device_errors
from service.store import JobRecord

router = APIRouter(prefix="/v1/calibrations", tags=["calibrations"])

FACTORY_FROM_DEVICE = "device"
"""``factory=device``: the job's camera's calibration is the export's base."""


class FlashRequest(BaseModel):
    """``POST .../flash``: the operator's confirmation, and which OAK (default the job's)."""

    model_config = ConfigDict(extra="forbid")
    confirm: bool = Field(description="must be true: the device's user calibration is replaced")
    camera: str | None = Field(None, description="a configured camera (default: the job's)")


async def raw_body(request: Request) -> bytes:
    """The request's body as it came (the export's optional depthai document)."""
    return await request.body()


def _job_result(services: Services, job: JobRecord) -> tuple[dict[str, Any], dict[str, Any]]:
    result = services.store.get_result(job.id)
    observations = services.store.get_observations(job.id)
    if result is None or observations is None:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"job {job.id} has no result")
    return result, observations


def _camera_url(services: Services, job: JobRecord, name: str | None) -> str:
    """The URL of the OAK a request names (a configured camera), else the job's."""
    device = services.settings.device("camera", name or job.camera)
    if not device.url.startswith("oak:"):
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail=f"camera {device.name!r} is not an OAK ({device.url})"
        )
    return device.url


def _unprocessable(field: str, message: str) -> HTTPException:
    item = {"loc": ["body" if field == "body" else "query", field], "msg": message,
            "type": "refused", "field": field}  # fmt: skip
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=[item])


def _device_unavailable(exc: DeviceError) -> HTTPException:
    return HTTPException(status.HTTP_503_SERVICE_UNAVAILABLE, detail=str(exc))


@router.post(
    "/{job_id}/export",
    dependencies=WRITE,
    response_class=Response,
    openapi_extra={
        "requestBody": {
            "required": False,
            "content": {"application/json": {"schema": {"type": "object"}}},
        }
    },
    responses={
        200: {"content": {"application/json": {}}},
        409: {"model": ErrorBody, "description": "the job has no result, or no stereo one"},
        422: {"model": ErrorBody, "description": "the body is not a depthai calibration"},
        503: {"model": ErrorBody, "description": "the OAK did not answer"},
    },
)
def export_over_factory(
    job: JobDep,
    services: ServicesDep,
    body: Annotated[bytes, Depends(raw_body)],
    format: Annotated[Literal["depthai"], Query()] = "depthai",
    socket: Literal[exports.DEPTHAI_SOCKETS] | None = None,  # type: ignore[valid-type]
    factory: Annotated[str | None, Query(description="'device': the job's OAK")] = None,
) -> Response:
    """The depthai export of the job's result over a factory calibration (module text)."""
    from drivers.oak import calibration_document
    from service.oak_calibration import (
        OakCalibrationError,
        factory_comparison,
        handler_from_json,
        read_factory,
    )

    result, observations = _job_result(services, job)
    size = (int(observations["image_size"][0]), int(observations["image_size"][1]))
    try:
        if factory == FACTORY_FROM_DEVICE:
            url = _camera_url(services, job, None)
            with device_errors("camera", url):
                handler = read_factory(url)
        elif factory is not None:
            raise _unprocessable("factory", f"expected {FACTORY_FROM_DEVICE!r} or a JSON body")
        elif body:
            handler = handler_from_json(load_document(body), "body")
        else:
            raise _unprocessable("body", "a depthai calibration (JSON), or factory=device")
        rows = factory_comparison(result, handler, size, socket or "CAM_A")
        meta = observations.get("meta") if isinstance(observations.get("meta"), dict) else {}
        out = exports.export(
            format, result, size, socket=socket, stem=f"motioncal_{job.id[:8]}",
            base=calibration_document(handler), devices=(meta or {}).get("devices"),
        )  # fmt: skip
    except DocumentRefusedError as exc:
        raise _unprocessable("body", exc.reason) from None
    except OakCalibrationError as exc:
        raise _unprocessable("body" if factory is None else "factory", str(exc)) from None
    except DeviceError as exc:
        raise _device_unavailable(exc) from None
    significant = ",".join(r.name for r in rows if r.significant)
    headers = {
        "Content-Disposition": f'attachment; filename="{out.filename}"',
        "X-Motioncal-Significant": significant or "none",
    }
    return Response(out.content, media_type=out.media_type, headers=headers)


@router.post(
    "/{job_id}/flash",
    dependencies=WRITE,
    responses={
        409: {"model": ErrorBody, "description": "refused: the checks failed, or no result"},
        422: {"model": ErrorBody, "description": "not confirmed"},
        503: {"model": ErrorBody, "description": "the OAK did not answer"},
    },
)
def flash_calibration(
    job: JobDep, services: ServicesDep, body: Annotated[FlashRequest, Body()]
) -> dict[str, Any]:
    """Write the job's calibration to the OAK's user area (module text)."""
    from drivers.oak import OakError
    from service.oak_calibration import (
        OakCalibrationError,
        WriteRefusedError,
        flash_device,
        open_calibration_device,
    )
    from solver.documents.observations import parse_observations

    if not body.confirm:
        raise _unprocessable("confirm", "the write replaces the device's calibration: confirm it")
    result, observations = _job_result(services, job)
    url = _camera_url(services, job, body.camera)
    job_dir = Path(services.jobs.job_dir(job.id))
    job_dir.mkdir(parents=True, exist_ok=True)
    try:
        with device_errors("camera", url):
            device = open_calibration_device(url)
        out = flash_device(device, result, parse_observations(observations), job_dir)
    except WriteRefusedError as exc:
        detail = {"message": str(exc), "reasons": exc.reasons}
        raise HTTPException(status.HTTP_409_CONFLICT, detail=detail) from None
    except DeviceError as exc:
        raise _device_unavailable(exc) from None
    except (OakCalibrationError, OakError) as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return json.loads(json.dumps(out))
