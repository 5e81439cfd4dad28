"""motioncal serve: run the HTTP service (uvicorn) on the configured address.

Binds 127.0.0.1 unless told otherwise. With no token configured (file or
``MOTIONCAL_TOKEN``) one is generated on first start, saved in the data
directory (mode 0600) and printed once.

One service per data directory: a second ``serve`` on a directory a live service
holds is refused (exit 2) with the holder's pid and host
(:func:`service.store.claim_data_dir`; the app's lifespan holds the claim while
it serves). The store is SQLite in the data directory unless ``database_url``
(``MOTIONCAL_DATABASE_URL``) names a PostgreSQL server that many cells share.
"""

from __future__ import annotations

import argparse
import ipaddress
import sys

from service.commands.common import EXIT_OK, fail
from service.config import (
    TOKEN_FILE,
    ConfigError,
    add_flags,
    ensure_token,
    flag_values,
    load_settings,
)

GRACEFUL_SHUTDOWN_S = 5


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("serve", help="run the HTTP service")
    add_flags(p)  # --host, --port, --data-dir
    p.add_argument("--config", help="TOML configuration file (default $MOTIONCAL_CONFIG)")
    p.add_argument(
        "--log-level",
        default="info",
        choices=["debug", "info", "warning", "error"],
        help="the server's log level (default info)",
    )
    p.set_defaults(func=run)


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def run(args: argparse.Namespace) -> int:
    # deferred: the web stack is for this command only, not for every motioncal call
    import uvicorn

    from service.app import create_app
    from service.store import StoreError, claim_data_dir

    try:
        settings, generated = ensure_token(load_settings(args.config, **flag_values(args)))
    except (ConfigError, OSError) as exc:
        return fail(str(exc))
    try:  # refuse a held data directory here, in one line, before uvicorn starts
        claim_data_dir(settings.data_dir).release()
    except (StoreError, OSError) as exc:
        return fail(str(exc))
    if generated:
        print(
            f"motioncal: no token was configured; generated one and saved it in "
            f"{settings.data_dir / TOKEN_FILE}:\n  {settings.token}",
            file=sys.stderr,
        )
    if not _is_loopback(settings.host):
        print(
            f"motioncal: warning: binding {settings.host}, reachable from other machines",
            file=sys.stderr,
        )
    uvicorn.run(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        log_level=args.log_level,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
    )
    return EXIT_OK
