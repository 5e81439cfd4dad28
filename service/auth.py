"""Bearer-token authentication of the HTTP API.

One shared token (``Settings.token``: configuration, env ``MOTIONCAL_TOKEN``, or
the one generated into the data directory on first start). Every endpoint that
moves hardware, writes or computes on the client's behalf (every POST) depends
on :func:`require_token`; read-only endpoints depend on :func:`require_read`,
which lets requests through without a token when ``open_reads`` is configured.
``/healthz`` and ``/readyz`` are open. Tokens are compared in constant time.

The same rule is applied once more, and first, by :mod:`service.api.middleware`
(:func:`needs_token`, :func:`bearer_matches`) on the raw request, before any body
is read or parsed: an unauthenticated request learns nothing of the parser. The
dependencies stay, so that the OpenAPI document says which operations need the
token.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.api.deps import SettingsDep
from service.config import Settings

bearer = HTTPBearer(
    auto_error=False,
    scheme_name="token",
    description="The service token (configuration, MOTIONCAL_TOKEN, or printed on first start).",
)
Credentials = Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]


def _refuse(message: str) -> HTTPException:
    return HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=message, headers={"WWW-Authenticate": "Bearer"}
    )


TOKEN_REQUIRED = "a bearer token is required (Authorization: Bearer <token>)"
TOKEN_INVALID = "invalid token"
OPEN_PATHS = frozenset({"/", "/fleet", "/healthz", "/readyz", "/openapi.json", "/docs", "/redoc"})
"""Paths answered without a token: the health checks, the static pages (operator,
fleet), the API's docs."""
OPEN_PREFIXES = ("/ui/", "/docs/", "/fleet/")
READ_METHODS = frozenset({"GET", "HEAD"})


FLEET_READ_PREFIX = "/v1/cells"
"""Reads of the fleet view take a registered cell's token as well as this cell's own:
their route checks it (:func:`service.api.cells.require_fleet_read`)."""


def needs_token(method: str, path: str, settings: Settings) -> bool:
    """Whether a request needs this cell's token before it is parsed: every write, and
    every read of ``/v1`` unless reads are open; never the open paths, and not a read of
    the fleet view (its route takes any registered cell's token)."""
    if path in OPEN_PATHS or path.startswith(OPEN_PREFIXES):
        return method not in READ_METHODS
    if method in READ_METHODS and (
        path == FLEET_READ_PREFIX or path.startswith(FLEET_READ_PREFIX + "/")
    ):
        return False
    return method not in READ_METHODS or not settings.open_reads


def token_matches(settings: Settings, token: str) -> bool:
    expected = settings.token
    return bool(expected) and hmac.compare_digest(token.encode("utf-8"), expected.encode("utf-8"))


def bearer_refusal(settings: Settings, authorization: str | None) -> str | None:
    """Why an ``Authorization`` header value does not carry the token, or ``None``."""
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        return TOKEN_REQUIRED
    return None if token_matches(settings, token.strip()) else TOKEN_INVALID


def check_token(settings: Settings, credentials: HTTPAuthorizationCredentials | None) -> None:
    """Raise 401 unless ``credentials`` carry the configured token."""
    if credentials is None:
        raise _refuse(TOKEN_REQUIRED)
    if not token_matches(settings, credentials.credentials):
        raise _refuse(TOKEN_INVALID)


async def require_token(settings: SettingsDep, credentials: Credentials) -> None:
    """Dependency of every endpoint that writes or moves hardware (on the event loop:
    no thread of the pool, which other requests may fill, is needed to refuse)."""
    check_token(settings, credentials)


async def require_read(settings: SettingsDep, credentials: Credentials) -> None:
    """Dependency of read-only endpoints: the token unless reads are open."""
    if not settings.open_reads:
        check_token(settings, credentials)


READ = [Depends(require_read)]
"""A read-only route's dependencies (``dependencies=READ``): one definition for every
router (here, not in :mod:`service.api.deps`, which this module imports)."""
WRITE = [Depends(require_token)]
"""A route's dependencies when it writes, computes or moves hardware."""
