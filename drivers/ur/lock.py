"""One owner per robot: an exclusive ``flock`` on a file per UR controller host.

The lock is taken before the driver connects and released after it has
disconnected (the "one owner per robot" rule of :mod:`drivers.ur`); a second
:class:`~drivers.ur.URArm` on the same host, in any process or thread, gets
an :class:`~drivers.ur.codes.ArmBusyError` naming the owner.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
import threading
from pathlib import Path

from drivers.ur.codes import ArmBusyError


class HostLock:
    """An exclusive ``flock`` on ``<lock_dir>/ur-<host>.lock``: one owner per robot.

    ``flock`` locks belong to an open file, so a second lock on the same
    host from another thread of this process is refused too.
    """

    def __init__(self, host: str, lock_dir: str | Path | None = None) -> None:
        directory = Path(lock_dir) if lock_dir else Path(tempfile.gettempdir()) / "motioncal-locks"
        directory.mkdir(parents=True, exist_ok=True)
        safe = "".join(c if c.isalnum() or c in ".-" else "_" for c in host)
        self.path = directory / f"ur-{safe}.lock"
        self.host = host
        self._fd: int | None = None

    def acquire(self) -> None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ArmBusyError(
                f"the robot at {self.host} is already in use by another motioncal arm "
                f"({owner}); lock file {self.path}"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, thread {threading.current_thread().name}".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
