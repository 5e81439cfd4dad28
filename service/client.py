"""A small client of the motioncal HTTP service, for the CLI's ``--server URL`` option.

:class:`ServiceClient` wraps the ``/v1`` endpoints; every failure (the service
cannot be reached, or answered 4xx/5xx) is a :class:`ServiceError` whose
message a user can act on (a 422 names the field path). The token comes from
``MOTIONCAL_TOKEN``, else the configuration, else the token file in the data
directory (:func:`client_token`). The token is never sent in the clear off this
machine: a plain ``http://`` URL to a host other than loopback is refused
(:func:`check_transport`) unless the caller says ``insecure_token`` (the CLI's
``--insecure-token``).

Hooks for the CLI commands' ``--server``: :func:`remote_solve`, :func:`remote_plan`,
:func:`remote_check` (``planner.Plan`` in and out, as the local planner),
:func:`remote_calibrate` (a whole calibration job, or the resume of a stopped one,
its events followed) and :func:`remote_track` (a job's saved frames tracked again). The
client knows nothing of the CLI: ``motioncal calibrate --server`` prints and
decides its exit status in :mod:`service.commands.calibrate_remote`.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import os
from collections.abc import Callable, Iterator
from typing import Any
from urllib.parse import urlsplit

from service.config import ConfigError, load_settings, with_saved_token
from solver.documents.observations import Observations, observations_to_document

try:  # a dev dependency today; only --server needs it
    import httpx
except ImportError:  # pragma: no cover - exercised only on installs without httpx
    httpx = None  # type: ignore[assignment]

DEFAULT_TIMEOUT_S = 60.0
EVENT_READ_TIMEOUT_S = 60.0
"""Longest silence on an event stream before the client gives up: the service sends
a keep-alive comment every 15 s (FastAPI's SSE ping), so 60 s means it is gone."""


class ServiceError(RuntimeError):
    """The service could not be reached or refused the request."""

    def __init__(self, message: str, status: int | None = None) -> None:
        super().__init__(message)
        self.status = status


def client_token() -> str | None:
    """``MOTIONCAL_TOKEN``, else the configured token, else the data directory's token file."""
    try:
        return with_saved_token(load_settings()).token
    except ConfigError:
        return os.environ.get("MOTIONCAL_TOKEN") or None


def is_loopback(host: str) -> bool:
    """``localhost`` or a loopback address (127.0.0.0/8, ::1)."""
    if host.lower() in ("localhost", "localhost."):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_transport(base_url: str, insecure_token: bool) -> None:
    """Refuse to send the token over plain http to another machine (anyone on the path
    could read it, then move the robot), unless told to."""
    parts = urlsplit(base_url)
    if parts.scheme not in ("http", "https"):
        raise ServiceError(f"{base_url}: expected an http:// or https:// URL")
    host = parts.hostname or ""
    if parts.scheme == "http" and not is_loopback(host) and not insecure_token:
        raise ServiceError(
            f"{base_url}: the token would cross the network in the clear (plain http to "
            f"{host!r}); use https, a tunnel to localhost, or --insecure-token"
        )


def _describe(response: Any) -> str:
    try:
        detail = response.json().get("detail")
    except (ValueError, AttributeError):
        detail = response.text[:500]
    if isinstance(detail, list):
        parts = []
        for item in detail:
            loc = item.get("field") or ".".join(str(x) for x in item.get("loc", [])[1:])
            parts.append(f"{loc}: {item.get('msg')}" if loc else str(item.get("msg")))
        detail = "; ".join(parts)
    return f"the service answered {response.status_code}: {detail}"


class ServiceClient:
    """The ``/v1`` API of a running service at ``base_url``."""

    def __init__(
        self,
        base_url: str,
        token: str | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        insecure_token: bool = False,
    ) -> None:
        if httpx is None:
            raise ServiceError("--server needs the httpx package (pip install httpx)")
        self.base_url = base_url.rstrip("/")
        token = token if token is not None else client_token()
        if token:
            check_transport(self.base_url, insecure_token)
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        self._http = httpx.Client(base_url=self.base_url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ServiceClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, path: str, **kwargs: Any) -> Any:
        try:
            response = self._http.request(method, path, **kwargs)
        except httpx.HTTPError as exc:
            raise ServiceError(f"cannot reach the service at {self.base_url}: {exc}") from None
        if response.status_code >= 400:
            raise ServiceError(_describe(response), response.status_code)
        return response

    def solve(self, doc: dict[str, Any], method: str = "auto", **options: str) -> dict[str, Any]:
        params = {"method": method, **options}
        return self.request("POST", "/v1/solve", json=doc, params=params).json()

    def plan(self, body: dict[str, Any]) -> dict[str, Any]:
        return self.request("POST", "/v1/plans", json=body).json()

    def check(
        self, poses: list[list[float]], options: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        body = {"poses": poses, "options": options or {}}
        return self.request("POST", "/v1/plans/check", json=body).json()

    def start_calibration(self, body: dict[str, Any]) -> dict[str, Any]:
        return self.request("POST", "/v1/calibrations", json=body).json()

    def calibration(self, job_id: str) -> dict[str, Any]:
        return self.request("GET", f"/v1/calibrations/{job_id}").json()

    def calibrations(self, **params: Any) -> dict[str, Any]:
        return self.request("GET", "/v1/calibrations", params=params).json()

    def cancel(self, job_id: str) -> dict[str, Any]:
        return self.request("POST", f"/v1/calibrations/{job_id}/cancel").json()

    def flash(self, job_id: str) -> dict[str, Any]:
        """Write the job's calibration to its OAK's user area (confirmed: the caller asked)."""
        body = {"confirm": True}
        return self.request("POST", f"/v1/calibrations/{job_id}/flash", json=body).json()

    def resume(self, job_id: str) -> dict[str, Any]:
        """A new job that goes on with the stopped job ``job_id`` (its summary)."""
        return self.request("POST", f"/v1/calibrations/{job_id}/resume").json()

    def track(self, job_id: str) -> int:
        """Track the job's saved frames again; the event id its events follow."""
        return int(self.request("POST", f"/v1/calibrations/{job_id}/track").json()["events_after"])

    def views(self, job_id: str) -> list[dict[str, Any]]:
        """The job's views as reviewed (``GET /v1/calibrations/{id}/views``)."""
        return self.request("GET", f"/v1/calibrations/{job_id}/views").json()["views"]

    def observations(self, job_id: str) -> dict[str, Any]:
        return self.request("GET", f"/v1/calibrations/{job_id}/observations").json()

    def export(self, job_id: str, fmt: str, factory: Any = None, **params: str) -> tuple[str, str]:
        """The export's text and the file name the service suggests; ``factory`` a
        depthai document to export over (``POST``), or ``"device"`` (the job's OAK)."""
        path = f"/v1/calibrations/{job_id}/export"
        if factory is None:
            response = self.request("GET", path, params={"format": fmt, **params})
        elif isinstance(factory, str):
            params = {"format": fmt, "factory": factory, **params}
            response = self.request("POST", path, params=params)
        else:
            response = self.request("POST", path, params={"format": fmt, **params}, json=factory)
        disposition = response.headers.get("content-disposition", "")
        name = disposition.partition('filename="')[2].rstrip('"') or f"{job_id}.{fmt}"
        return response.text, name

    def events(self, job_id: str, after: int = 0) -> Iterator[tuple[str, dict[str, Any]]]:
        """``(event type, data)`` of the job's server-sent events until its ``end`` event."""
        path = f"/v1/calibrations/{job_id}/events"
        try:
            timeout = httpx.Timeout(DEFAULT_TIMEOUT_S, read=EVENT_READ_TIMEOUT_S)
            with self._http.stream("GET", path, params={"after": after}, timeout=timeout) as resp:
                if resp.status_code >= 400:
                    resp.read()
                    raise ServiceError(_describe(resp), resp.status_code)
                yield from parse_sse(resp.iter_lines())
        except httpx.HTTPError as exc:
            raise ServiceError(f"lost the event stream of job {job_id}: {exc}") from None


def parse_sse(lines: Iterator[str]) -> Iterator[tuple[str, dict[str, Any]]]:
    """Server-sent events (``event:`` / ``data:`` lines, blank-line separated)."""
    event, data = "message", []
    for line in lines:
        if not line:
            if data:
                yield event, json.loads("\n".join(data))
            event, data = "message", []
        elif line.startswith("event:"):
            event = line[6:].strip()
        elif line.startswith("data:"):
            data.append(line[5:].lstrip())


# --------------------------------------------------------------------------- CLI hooks


def remote_solve(
    server: str,
    obs: Observations,
    method: str,
    eq10: str,
    formula: str = "auto",
    F: Any = None,
    insecure_token: bool = False,
    factory: str | dict[str, Any] | None = None,
    factory_prior: str | None = None,
) -> dict[str, Any]:
    """``motioncal solve --server URL``: the service's result for ``obs`` (seed 001's
    ``formula`` and a given ``F`` as the CLI takes them; ``factory`` the server's
    ``oak://`` device or a depthai document sent in the body, with ``factory_prior``)."""
    options = {"eq10": eq10, "formula": formula}
    if F is not None:
        options["F"] = json.dumps(F)
    if isinstance(factory, str):
        options["factory"] = factory
    if factory_prior:
        options["factory_prior"] = factory_prior
    doc = observations_to_document(obs)
    if isinstance(factory, dict):
        doc = {"observations": doc, "factory": factory}
    with ServiceClient(server, insecure_token=insecure_token) as client:
        return client.solve(doc, method, **options)


def plan_request_body(request: Any) -> dict[str, Any]:
    """A ``planner.PlanRequest`` as ``POST /v1/plans`` takes it (the field names are the same)."""
    body = dataclasses.asdict(request)
    body["limits"] = {k: list(v) if isinstance(v, tuple) else v for k, v in body["limits"].items()}
    return {k: list(v) if isinstance(v, tuple) else v for k, v in body.items()}


def _plan(doc: dict[str, Any]) -> Any:
    from planner import Plan

    return Plan(doc["poses"], doc["verdict"], doc["reasons"], doc["predicted"])


def remote_plan(server: str, request: Any, insecure_token: bool = False) -> Any:
    """``motioncal plan --server URL``: the service's ``planner.Plan`` for ``request``."""
    with ServiceClient(server, insecure_token=insecure_token) as client:
        return _plan(client.plan(plan_request_body(request)))


def remote_check(
    server: str, poses: list[list[float]], request: Any, insecure_token: bool = False
) -> Any:
    """``motioncal plan --check --server URL``: the service's check of ``poses``."""
    options = plan_request_body(request)
    options.pop("start_pose")
    with ServiceClient(server, insecure_token=insecure_token) as client:
        return _plan(client.check([list(p) for p in poses], options))


def remote_calibrate(
    server: str,
    body: dict[str, Any] | None,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
    insecure_token: bool = False,
    resume_of: str | None = None,
) -> dict[str, Any]:
    """``motioncal calibrate --server URL``: start the job (``resume_of``: a new job that
    goes on with that stopped one, ``body`` unused), follow its events, return the
    finished job (``GET /v1/calibrations/{id}``); Ctrl-C cancels the job."""
    with ServiceClient(server, insecure_token=insecure_token) as client:
        if resume_of is not None:
            job = client.resume(resume_of)
        else:
            job = client.start_calibration(body or {})
        try:
            for event, data in client.events(job["id"]):
                if on_event is not None:
                    on_event(event, data)
        except KeyboardInterrupt:
            try:
                client.cancel(job["id"])  # Ctrl-C stops the robot, as it does locally
            except ServiceError as exc:
                if exc.status != 409:  # 409: finished or finishing, the arm already still
                    raise
            raise
        return client.calibration(job["id"])


TRACK_END_EVENTS = ("tracked", "track_failed")


def remote_track(
    server: str,
    job_id: str,
    on_event: Callable[[str, dict[str, Any]], None] | None = None,
    insecure_token: bool = False,
) -> dict[str, Any]:
    """``motioncal track --server URL ID``: track the job's saved frames again on the
    service; the ``tracked`` event (its report), or :class:`ServiceError` with the
    ``track_failed`` event's reason."""
    with ServiceClient(server, insecure_token=insecure_token) as client:
        after = client.track(job_id)
        for event, data in client.events(job_id, after=after):
            if on_event is not None:
                on_event(event, data)
            if event == "track_failed":
                raise ServiceError(f"job {job_id}: tracking failed: {data.get('error')}")
            if event == "tracked":
                return data
    raise ServiceError(f"job {job_id}: the event stream ended before the tracking did")
