"""One owner per robot: an exclusive ``flock`` on a file per UR controller host.

The lock is taken before the driver connects and released after it has
disconnected (the "one owner per robot" rule of :mod:`drivers.ur`); a second
:class:`~drivers.ur.URArm` on the same host, in any process or thread, gets
an :class:`~drivers.ur.codes.ArmBusyError` naming the owner.

The lock files live in a directory of the user's own (issue 12, finding 6: the
shared ``/tmp/motioncal-locks`` let anyone plant a symbolic link that the lock
followed and truncated): ``$XDG_RUNTIME_DIR/motioncal`` when the user has a
runtime directory, else ``locks/`` under the default data directory
(``$XDG_DATA_HOME/motioncal``, ``~/.local/share/motioncal``), or the ``lock_dir``
given. The directory is created 0700 and refused unless it is a real directory
(not a link) owned by this user with no access for anyone else; the file is
opened relative to it with ``O_NOFOLLOW`` and refused unless it is a regular
file of this user with one link, so a planted link is never followed and its
target never truncated.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import stat
import threading
from collections.abc import Mapping
from pathlib import Path

from drivers.interfaces import MotionError
from drivers.ur.codes import ArmBusyError

LOCK_DIR_MODE = 0o700
LOCK_FILE_MODE = 0o600


class LockFileError(MotionError):
    """The lock directory or file is not one this user alone owns (a link, another owner,
    open to others); the message names it and what is wrong."""


def default_lock_dir(env: Mapping[str, str] | None = None) -> Path:
    """``$XDG_RUNTIME_DIR/motioncal``, else ``<default data directory>/locks``."""
    env = os.environ if env is None else env
    runtime = env.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isabs(runtime):
        return Path(runtime) / "motioncal"
    data_home = env.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data_home) / "motioncal" / "locks"


def _private_dir(directory: Path) -> int:
    """An ``O_DIRECTORY`` descriptor of ``directory`` (created 0700), checked to be this
    user's own real directory closed to everyone else."""
    directory.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileExistsError):
        directory.mkdir(mode=LOCK_DIR_MODE)
    try:
        fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.ENOTDIR):
            raise LockFileError(
                f"lock directory {directory} is not a directory (a link?)"
            ) from None
        raise
    st = os.fstat(fd)
    problem = None
    if st.st_uid != os.geteuid():
        problem = f"is owned by uid {st.st_uid}, not this user ({os.geteuid()})"
    elif stat.S_IMODE(st.st_mode) & 0o077:
        problem = f"is open to others (mode {stat.S_IMODE(st.st_mode):o}; expected 700)"
    if problem is not None:
        os.close(fd)
        raise LockFileError(f"lock directory {directory} {problem}")
    return fd


class HostLock:
    """An exclusive ``flock`` on ``<lock_dir>/ur-<host>.lock``: one owner per robot.

    ``flock`` locks belong to an open file, so a second lock on the same
    host from another thread of this process is refused too.
    """

    def __init__(self, host: str, lock_dir: str | Path | None = None) -> None:
        self.directory = Path(lock_dir) if lock_dir else default_lock_dir()
        safe = "".join(c if c.isalnum() or c in ".-" else "_" for c in host)
        self.name = f"ur-{safe}.lock"
        self.path = self.directory / self.name
        self.host = host
        self._fd: int | None = None

    def _open(self) -> int:
        """The lock file, opened without following a link, checked to be this user's own."""
        dir_fd = _private_dir(self.directory)
        try:
            flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC
            fd = os.open(self.name, flags, LOCK_FILE_MODE, dir_fd=dir_fd)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise LockFileError(
                    f"lock file {self.path} is a symbolic link: refused (remove it)"
                ) from None
            raise
        finally:
            os.close(dir_fd)
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_nlink != 1:
            os.close(fd)
            raise LockFileError(
                f"lock file {self.path} is not a regular file of this user with one link: "
                "refused (remove it)"
            )
        return fd

    def acquire(self) -> None:
        fd = self._open()
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 200, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ArmBusyError(
                f"the robot at {self.host} is already in use by another motioncal arm "
                f"({owner}); lock file {self.path}"
            ) from None
        os.ftruncate(fd, 0)  # our own regular file (checked above), never a link's target
        os.pwrite(fd, f"pid {os.getpid()}, thread {threading.current_thread().name}".encode(), 0)
        self._fd = fd

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            os.ftruncate(fd, 0)
            fcntl.flock(fd, fcntl.LOCK_UN)
            os.close(fd)
