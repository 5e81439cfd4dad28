"""What every request meets before FastAPI reads, parses or routes it (an ASGI middleware).

In this order, each refusal answered at once:

1. the ``Host`` header against the allow-list (``Settings.allowed_hosts`` and the
   bind address; loopback names by default): a page on another site that rebinds
   its DNS name to 127.0.0.1 still sends its own name, and gets a 400 (so
   ``open_reads`` does not open the API to every site the operator visits);
2. the token (:func:`service.auth.needs_token`), a 401 before any byte of the body
   is read;
3. the body: read up to the route's size budget (the solve's
   ``Settings.max_body_bytes``, :data:`SMALL_BODY_BYTES` for every other route; a
   413 beyond), then the one pre-parse guard (:mod:`service.input_guard`): UTF-8
   and nesting depth for every body, and for the small bodies the values (lone
   surrogates, integers over 2**53), a 422 naming the field. The solve's values
   are checked in its worker, where its body is parsed (off the event loop).

Every answer carries ``X-Frame-Options: DENY`` and ``Content-Security-Policy:
frame-ancestors 'none'`` (no site may frame the operator's page and click its
buttons) and ``X-Content-Type-Options: nosniff``.
"""

from __future__ import annotations

from typing import Any

from starlette.datastructures import Headers
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.auth import READ_METHODS, bearer_refusal, needs_token
from service.config import Settings
from service.input_guard import (
    DOCUMENT,
    DocumentRefusedError,
    check_bytes,
    field_loc,
    load_document,
)

SOLVE_PATH = "/v1/solve"
SMALL_BODY_BYTES = 256 * 1024
"""Body budget of every route but the solve. The largest such body is a calibration
or a pose check with ``MAX_POSES`` (200) poses: about 40 KB of JSON."""
SECURITY_HEADERS = [
    (b"x-frame-options", b"DENY"),
    (b"content-security-policy", b"frame-ancestors 'none'"),
    (b"x-content-type-options", b"nosniff"),
]
ANY_HOST = "*"


def host_name(header: str) -> str:
    """The name of a ``Host`` header value, without its port (``[::1]:8321`` -> ``::1``)."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[1:].partition("]")[0]
    name, colon, port = header.rpartition(":")
    return name if colon and port.isdigit() and ":" not in name else header


def allowed_hosts(settings: Settings) -> frozenset[str]:
    """The configured names, and the address the service binds when it is one address."""
    names = {host_name(h) for h in settings.allowed_hosts.split(",") if h.strip()}
    if settings.host not in ("0.0.0.0", "::", ""):
        names.add(host_name(settings.host))
    return frozenset(names)


def field_error(field_path: str, reason: str) -> dict[str, Any]:
    """One item of a 422's ``detail``, as the app's other refusals give it."""
    return {"loc": field_loc(field_path), "msg": reason, "type": "refused", "field": field_path}


class RequestGuard:
    """The checks above, around the FastAPI application ``app``."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.hosts = allowed_hosts(settings)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        send = _with_headers(send)
        refusal = self._refusal(scope)
        if refusal is None and scope["method"] not in READ_METHODS:
            budget = self.settings.max_body_bytes if scope["path"] == SOLVE_PATH else None
            body, refusal = await _read_body(scope, receive, budget or SMALL_BODY_BYTES)
            if refusal is None:
                refusal = _guard(body, small=budget is None)
                receive = _replay(body, receive)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        await self.app(scope, receive, send)

    def _refusal(self, scope: Scope) -> JSONResponse | None:
        headers = Headers(scope=scope)
        host = host_name(headers.get("host", ""))
        if ANY_HOST not in self.hosts and host not in self.hosts:
            shown = host.encode("ascii", "backslashreplace").decode()[:100]
            return JSONResponse(
                {"detail": f"Host {shown!r} is not served here (allowed_hosts)"}, 400
            )
        if needs_token(scope["method"], scope["path"], self.settings):
            why = bearer_refusal(self.settings, headers.get("authorization"))
            if why is not None:
                return JSONResponse({"detail": why}, 401, {"WWW-Authenticate": "Bearer"})
        return None


def _guard(body: bytes, small: bool) -> JSONResponse | None:
    """The pre-parse guard on a body (an empty one is the route's to refuse)."""
    if not body:
        return None
    try:
        if small:
            load_document(body)
        else:
            check_bytes(body)
    except DocumentRefusedError as exc:
        if exc.field == DOCUMENT and exc.reason.startswith("not valid JSON"):
            return None  # FastAPI's own 422 (json_invalid) says where
        return JSONResponse({"detail": [field_error(exc.field, exc.reason)]}, 422)
    return None


async def _read_body(
    scope: Scope, receive: Receive, limit: int
) -> tuple[bytes, JSONResponse | None]:
    """The whole body, or a 413 as soon as it is known to be over ``limit``."""
    too_large = JSONResponse({"detail": f"the request body is over {limit} bytes"}, 413)
    declared = Headers(scope=scope).get("content-length", "")
    if declared.isdigit() and len(declared) < 20 and int(declared) > limit:
        return b"", too_large
    chunks, size = [], 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break  # the client went away: the route finds out from its own receive
        chunk = message.get("body", b"")
        size += len(chunk)
        if size > limit:
            return b"", too_large
        chunks.append(chunk)
        if not message.get("more_body", False):
            break
    return b"".join(chunks), None


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that gives ``body`` once, then what the client sends (a disconnect)."""
    sent = False

    async def replayed() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replayed


def _with_headers(send: Send) -> Send:
    async def sending(message: Message) -> None:
        if message["type"] == "http.response.start":
            message["headers"] = [*message.get("headers", []), *SECURITY_HEADERS]
        await send(message)

    return sending
