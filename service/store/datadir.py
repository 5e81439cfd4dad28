"""The service's data directory: private (0700) and served by one service at a time.

:func:`claim_data_dir` creates the directory if need be, makes it 0700 (jobs,
frames, the database and the token live there) and takes an exclusive
``flock`` on ``service.lock`` inside it, which the process holds until
:meth:`DataDirLock.release` or its death (the kernel drops the lock however
the process ends, so a killed service never leaves the directory claimed). A
second service on the same directory is refused with
:class:`DataDirBusyError`, which names the holder (its pid, host and start
time, written in the lock file).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import time
from pathlib import Path

from service.store.base import StoreError

DATA_DIR_MODE = 0o700
LOCK_FILE = "service.lock"


class DataDirBusyError(StoreError):
    """Another live service holds the data directory."""


class DataDirLock:
    """The exclusive claim on a data directory (see the module docstring)."""

    def __init__(self, data_dir: Path, fd: int) -> None:
        self.data_dir = data_dir
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DataDirLock:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        info = json.loads(os.pread(fd, 4096, 0) or b"{}")
        since = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(info["started_at"]))
        return f" (pid {info['pid']} on {info['host']}, since {since})"
    return ""


def claim_data_dir(data_dir: Path) -> DataDirLock:
    """Create ``data_dir`` 0700 and lock it for this process; :class:`DataDirBusyError`
    if another service holds it, :class:`OSError` if it cannot be created."""
    data_dir.mkdir(parents=True, exist_ok=True, mode=DATA_DIR_MODE)
    os.chmod(data_dir, DATA_DIR_MODE)
    fd = os.open(data_dir / LOCK_FILE, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise DataDirBusyError(
            f"data directory {data_dir} is in use by another motioncal service{holder}; "
            "run one service per data directory (--data-dir)"
        ) from None
    info = {"pid": os.getpid(), "host": socket.gethostname(), "started_at": time.time()}
    with contextlib.suppress(OSError):  # who holds it, for the next one's message
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
    return DataDirLock(data_dir, fd)
