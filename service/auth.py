"""Bearer-token authentication of the HTTP API.

One shared token (``Settings.token``: configuration, env ``MOTIONCAL_TOKEN``, or
the one generated into the data directory on first start). Every endpoint that
moves hardware, writes or computes on the client's behalf (every POST) depends
on :func:`require_token`; read-only endpoints depend on :func:`require_read`,
which lets requests through without a token when ``open_reads`` is configured.
``/healthz`` and ``/readyz`` are open. Tokens are compared in constant time.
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


def check_token(settings: Settings, credentials: HTTPAuthorizationCredentials | None) -> None:
    """Raise 401 unless ``credentials`` carry the configured token."""
    if credentials is None:
        raise _refuse("a bearer token is required (Authorization: Bearer <token>)")
    expected = settings.token
    if not expected or not hmac.compare_digest(
        credentials.credentials.encode("utf-8"), expected.encode("utf-8")
    ):
        raise _refuse("invalid token")


def require_token(settings: SettingsDep, credentials: Credentials) -> None:
    """Dependency of every endpoint that writes or moves hardware."""
    check_token(settings, credentials)


def require_read(settings: SettingsDep, credentials: Credentials) -> None:
    """Dependency of read-only endpoints: the token unless reads are open."""
    if not settings.open_reads:
        check_token(settings, credentials)
