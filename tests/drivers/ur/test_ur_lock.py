"""The UR host lock (``drivers.ur.lock``): one owner per robot, in a directory of the
user's own, never following a planted link (issue 12, finding 6)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from drivers.ur import ArmBusyError, HostLock
from drivers.ur.lock import LockFileError, default_lock_dir


def private(path: Path) -> Path:
    path.mkdir(mode=0o700)
    return path


def test_one_owner_and_the_lock_released(tmp_path: Path) -> None:
    first = HostLock("10.0.0.5", private(tmp_path / "locks"))
    first.acquire()
    with pytest.raises(ArmBusyError, match=f"pid {os.getpid()}"):
        HostLock("10.0.0.5", tmp_path / "locks").acquire()
    first.release()
    again = HostLock("10.0.0.5", tmp_path / "locks")
    again.acquire()
    again.release()


def test_the_directory_and_the_file_are_created_private(tmp_path: Path) -> None:
    lock = HostLock("robot", tmp_path / "new" / "locks")
    lock.acquire()
    try:
        assert stat.S_IMODE(os.stat(lock.directory).st_mode) == 0o700
        assert stat.S_IMODE(os.stat(lock.path).st_mode) == 0o600
    finally:
        lock.release()


def test_a_planted_symlink_is_never_followed_nor_its_target_truncated(tmp_path: Path) -> None:
    """On main the lock opened ``/tmp/motioncal-locks/ur-<host>.lock`` with ``O_CREAT``
    and truncated it: a link planted there emptied its target."""
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    locks = private(tmp_path / "locks")
    (locks / "ur-robot.lock").symlink_to(victim)
    with pytest.raises(LockFileError, match="symbolic link"):
        HostLock("robot", locks).acquire()
    assert victim.read_text() == "precious"
    dangling = private(tmp_path / "locks2")
    (dangling / "ur-robot.lock").symlink_to(tmp_path / "created-by-the-lock")
    with pytest.raises(LockFileError, match="symbolic link"):
        HostLock("robot", dangling).acquire()
    assert not (tmp_path / "created-by-the-lock").exists()


def test_a_planted_hard_link_is_refused(tmp_path: Path) -> None:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    locks = private(tmp_path / "locks")
    os.link(victim, locks / "ur-robot.lock")
    with pytest.raises(LockFileError, match="one link"):
        HostLock("robot", locks).acquire()
    assert victim.read_text() == "precious"


def test_a_lock_directory_that_is_a_link_or_open_to_others_is_refused(tmp_path: Path) -> None:
    real = private(tmp_path / "real")
    (tmp_path / "link").symlink_to(real, target_is_directory=True)
    with pytest.raises(LockFileError, match="not a directory"):
        HostLock("robot", tmp_path / "link").acquire()
    open_dir = tmp_path / "world_writable"
    open_dir.mkdir()
    open_dir.chmod(0o1777)  # what /tmp/motioncal-locks was
    with pytest.raises(LockFileError, match="open to others"):
        HostLock("robot", open_dir).acquire()
    assert not (open_dir / "ur-robot.lock").exists()


def test_the_default_directory_is_the_users_own(tmp_path: Path) -> None:
    runtime = {"XDG_RUNTIME_DIR": str(tmp_path / "run")}
    assert default_lock_dir(runtime) == tmp_path / "run" / "motioncal"
    data = {"XDG_DATA_HOME": str(tmp_path / "data")}
    assert default_lock_dir(data) == tmp_path / "data" / "motioncal" / "locks"
    assert default_lock_dir({}) == Path.home() / ".local" / "share" / "motioncal" / "locks"
    assert "/tmp/motioncal-locks" not in str(HostLock("robot").path)
